"""The real-rigs-train loader (`viprig.real_rigs`): model frame as `load_rig`, seeded augmentations, test-set guard."""

import json

import numpy as np
import pytest
import trimesh

from viprig.errors import RigError
from viprig.mesh import Normalization
from viprig.real_rigs import (
    PUBLIC_TEST,
    REAL_TRAIN,
    augment,
    decimate,
    load_real_rig,
    load_real_rigs,
    pose_jitter,
    read_manifest,
    rotate_up,
    stretch,
)
from viprig.rig import Rig
from viprig.rig_io import load_rig
from viprig.skeleton import Skeleton


def _toy_arrays():
    """A bent, subdivided box (file units: off-centre, 30 units tall) with a 4-joint chain and blended weights."""
    box = trimesh.creation.box(extents=(4.0, 30.0, 6.0))
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=3.0)
    v = v + np.array([100.0, 15.0, -7.0])
    joints = np.array([[100.0, 1.0, -7.0], [100.0, 10.0, -7.0], [100.0, 20.0, -7.0], [100.0, 29.0, -7.0]])
    parents = np.array([-1, 0, 1, 2])
    d = np.abs(v[:, 1:2] - joints[None, :, 1]) + 1e-3
    w = np.exp(-d / 4.0)
    w /= w.sum(1, keepdims=True)
    return v.astype(np.float32), f.astype(np.int32), joints.astype(np.float32), parents, w.astype(np.float32)


def _write_set(root, entries=None):
    """A one-model real-rigs-train folder in the shared format; returns its npz path."""
    v, f, j, p, w = _toy_arrays()
    (root / "data").mkdir(parents=True)
    path = root / "data" / "Toy.npz"
    names = np.array(["hips", "spine", "chest", "head"])
    np.savez(path, vertices=v, faces=f, joints=j, parents=p.astype(np.int32), joint_names=names, weights=w,
             source=np.array(json.dumps({"name": "Toy"})), meta=np.array("{}"))  # fmt: skip
    entries = entries or [{"name": "Toy", "file": "data/Toy.npz", "kind": "creature", "split": "val",
                           "rigid": False, "licence": "CC0-1.0"}]  # fmt: skip
    (root / "manifest.json").write_text(json.dumps(entries))
    return path


def test_loader_matches_load_rig(tmp_path):
    path = _write_set(tmp_path / "set")
    v, f, j, p, w = _toy_arrays()
    # the same rig through load_rig (RigNet rig.txt + obj written in file units)
    raw = Rig(mesh=trimesh.Trimesh(v, f, process=False), skeleton=Skeleton(j, p, ["hips", "spine", "chest", "head"]),
              weights=w)  # fmt: skip
    raw.mesh.metadata["normalization"] = Normalization.identity()
    rig_txt, _ = raw.save_rignet(tmp_path / "rignet", name="toy")
    ref = load_rig(rig_txt)
    (rig,) = load_real_rigs(tmp_path / "set", split="val")
    assert rig.name == "Toy" and rig.kind == "creature" and rig.split == "val"
    assert rig.mesh.vertices.shape == v.shape and rig.weights.shape == (len(v), 4)
    np.testing.assert_allclose(rig.mesh.vertices, ref.mesh.vertices, atol=1e-4)
    np.testing.assert_allclose(rig.skeleton.joints, ref.skeleton.joints, atol=1e-4)
    assert np.isclose(np.ptp(rig.mesh.vertices, axis=0).max(), 2.0)
    np.testing.assert_allclose(rig.weights.sum(1), 1.0, atol=1e-5)
    np.testing.assert_allclose(rig.weights, w, atol=1e-6)
    assert load_real_rig(path).mesh.vertices.shape == v.shape
    s = rig.sample()  # the training jobs' sample type, weights exact
    np.testing.assert_allclose(s.weights, rig.weights, atol=1e-6)
    assert s.family == "creature" and s.skeleton.num_joints == 4


def test_joints_depth_first(tmp_path):
    v, f, j, p, w = _toy_arrays()
    (tmp_path / "data").mkdir()
    order = [2, 0, 3, 1]  # store the chain shuffled: file joint i is chain joint order[i]
    inv = np.argsort(order)
    par = np.array([inv[p[o]] if p[o] >= 0 else -1 for o in order])
    np.savez(tmp_path / "data" / "S.npz", vertices=v, faces=f, joints=j[order], parents=par.astype(np.int32),
             joint_names=np.array(["a", "b", "c", "d"]), weights=w[:, order])  # fmt: skip
    rig = load_real_rig(tmp_path / "data" / "S.npz")
    assert (rig.skeleton.parents == [-1, 0, 1, 2]).all()
    np.testing.assert_allclose(rig.weights, w, atol=1e-6)  # columns follow the joints


def test_refuses_public_test_set(tmp_path):
    with pytest.raises(RigError, match="public test set"):
        load_real_rig(PUBLIC_TEST / "data" / "CesiumMan.npz")
    with pytest.raises(RigError, match="public test set"):
        read_manifest(PUBLIC_TEST)
    with pytest.raises(RigError, match="public test set"):
        load_real_rigs(PUBLIC_TEST, split=None)
    # a copy of a set whose manifest has no train/val split (as the test set's) is refused too
    _write_set(tmp_path / "copy", [{"name": "Toy", "file": "data/Toy.npz", "kind": "humanoid"}])
    with pytest.raises(RigError, match="split"):
        load_real_rigs(tmp_path / "copy", split=None)


@pytest.mark.parametrize("fn", [rotate_up, stretch, pose_jitter, decimate, augment])
def test_augmentations_valid_and_seeded(tmp_path, fn):
    _write_set(tmp_path)
    (rig,) = load_real_rigs(tmp_path, split=None)
    a, b, c = fn(rig, 1), fn(rig, 1), fn(rig, 2)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    assert len(a.mesh.vertices) != len(c.mesh.vertices) or not np.allclose(a.mesh.vertices, c.mesh.vertices)
    for x in (a, c):
        assert x.weights.shape == (len(x.mesh.vertices), rig.skeleton.num_joints)
        np.testing.assert_allclose(x.weights.sum(1), 1.0, atol=1e-5)
        assert (x.weights >= 0).all()
        assert np.isclose(np.ptp(x.mesh.vertices, axis=0).max(), 2.0, atol=1e-5)  # back in the model frame
        assert x.mesh.faces.max() < len(x.mesh.vertices)
    assert rig.mesh.vertices.shape == (len(rig.weights), 3)  # the input is left alone


def test_pose_jitter_is_lbs(tmp_path):
    _write_set(tmp_path)
    (rig,) = load_real_rigs(tmp_path, split=None)
    still = pose_jitter(rig, 0, max_degrees=0.0)
    np.testing.assert_allclose(still.mesh.vertices, rig.mesh.vertices, atol=1e-5)
    moved = pose_jitter(rig, 0, max_degrees=10.0)
    bone = np.linalg.norm(np.diff(rig.skeleton.joints, axis=0), axis=1)
    bone2 = np.linalg.norm(np.diff(moved.skeleton.joints, axis=0), axis=1)
    np.testing.assert_allclose(bone2 / bone2.sum(), bone / bone.sum(), atol=1e-4)  # rigid bones, only turned
    assert np.abs(moved.mesh.vertices - rig.mesh.vertices).max() > 1e-3


def test_decimate_keeps_original_rows(tmp_path):
    _write_set(tmp_path)
    (rig,) = load_real_rigs(tmp_path, split=None)
    d = decimate(rig, 0, keep=0.5)
    assert 0.3 * len(rig.weights) < len(d.weights) < 0.8 * len(rig.weights)
    rows = {tuple(r) for r in np.round(rig.weights, 6)}
    assert all(tuple(r) in rows for r in np.round(d.weights, 6))


@pytest.mark.skipif(not (REAL_TRAIN / "manifest.json").is_file(), reason="../shared/real-rigs-train is not here")
def test_shared_val_split_loads():
    rigs = load_real_rigs(split="val", limit=3)
    assert len(rigs) == 3 and all(r.split == "val" for r in rigs)
    for r in rigs:
        assert np.isclose(np.ptp(r.mesh.vertices, axis=0).max(), 2.0, atol=1e-5)
        np.testing.assert_allclose(r.weights.sum(1), 1.0, atol=1e-4)
        assert (r.skeleton.parents[1:] < np.arange(1, r.skeleton.num_joints)).all()  # parents come first


def test_bench_reports_per_kind(tmp_path):
    from viprig.bench import skeleton as bench_skeleton
    from viprig.bench import skinning as bench_skinning
    from viprig.bench.cases import Case, test_rig_kind

    assert [test_rig_kind(k) for k in ("robot (humanoid, rigid parts)", "marine (manta ray)", "toy (2-bone)")] == [
        "robot",
        "fish",
        "other",
    ]
    _write_set(tmp_path)
    (rig,) = load_real_rigs(tmp_path, split=None)
    cases = [
        Case(n, rig.mesh, rig.skeleton, rig.weights, [rig.skeleton], 0, kind=k)
        for n, k in (("a", "fish"), ("b", "robot"))
    ]
    uniform = np.full_like(rig.weights, 1.0 / rig.weights.shape[1])
    res = bench_skinning.evaluate({"oracle": lambda c: c.weights, "uniform": lambda c: uniform}, cases, "t")
    rows = bench_skinning.kind_table(res)["rows"]
    assert [(r[0], r[1]) for r in rows] == [
        ("fish", "oracle"),
        ("fish", "uniform"),
        ("robot", "oracle"),
        ("robot", "uniform"),
    ]
    assert rows[0][4] == 0.0 and rows[1][4] > 0.1 and rows[0][7] == 1  # L1, and n
    # strongest joint = GT: the oracle always; uniform rows tie, so argmax says joint 0 and only joint-0 rows agree
    assert rows[0][5] == 1.0 and rows[1][5] == pytest.approx((rig.weights.argmax(1) == 0).mean())
    res = bench_skeleton.evaluate({"gt": lambda c: c.skeleton}, cases, "t")
    assert [r[:3] for r in bench_skeleton.kind_table(res)["rows"]] == [["fish", "gt", 0.0], ["robot", "gt", 0.0]]
