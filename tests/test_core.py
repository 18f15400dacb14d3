"""Skeleton, Rig and load_mesh: validation, invariants and error messages."""

import numpy as np
import pytest
import trimesh

import viprig
from viprig import Rig, RigError, Skeleton
from viprig.mesh import Normalization, normalization_of


def chain(n: int) -> Skeleton:
    return Skeleton(np.stack([np.zeros(n), np.linspace(0, 1, n), np.zeros(n)], 1), np.arange(n) - 1)


def test_skeleton_casts_and_names():
    s = Skeleton([[0, 0, 0], [0, 1, 0]], [-1, 0])
    assert s.joints.dtype == np.float32 and s.parents.dtype == np.int64
    assert s.names == ["joint_0", "joint_1"]
    assert s.root == 0 and s.bones.tolist() == [[0, 1]]


@pytest.mark.parametrize(
    "joints, parents, message",
    [
        (np.zeros((0, 3)), [], "at least one joint"),
        (np.zeros((3, 2)), [-1, 0, 1], "shape (J, 3)"),
        ([[0, 0, np.nan], [0, 1, 0]], [-1, 0], "NaN"),
        (np.zeros((3, 3)), [-1, -1, 0], "exactly one root"),
        (np.zeros((3, 3)), [1, 2, 0], "exactly one root"),
        (np.zeros((4, 3)), [-1, 2, 3, 1], "cycle"),
        (np.zeros((2, 3)), [-1, 5], "lie in"),
        (np.zeros((2, 3)), [-1], "shape (2,)"),
        (np.zeros((300, 3)), np.arange(300) - 1, "at most"),
    ],
)
def test_skeleton_rejects_bad_input(joints, parents, message):
    with pytest.raises(RigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        Skeleton(joints, parents)


def test_skeleton_names_length_checked():
    with pytest.raises(RigError, match="names"):
        Skeleton(np.zeros((2, 3)), [-1, 0], names=["a"])


def test_depth_first_order_and_reindex_preserve_tree():
    # root 0 with children 1 and 3; 2 is child of 1
    s = Skeleton(np.arange(12, dtype=float).reshape(4, 3), [-1, 0, 1, 0], names=list("abcd"))
    assert s.depth_first_order() == [0, 1, 2, 3]
    order = [0, 3, 1, 2]
    r = s.reindexed(order)
    assert r.names == ["a", "d", "b", "c"]
    # parent relations by name are unchanged
    by_name = {r.names[i]: (r.names[p] if p >= 0 else None) for i, p in enumerate(r.parents)}
    assert by_name == {"a": None, "b": "a", "c": "b", "d": "a"}
    np.testing.assert_array_equal(r.joints, s.joints[order])


def test_hop_distances_on_a_chain():
    d = chain(5).hop_distances()
    np.testing.assert_array_equal(d, np.abs(np.arange(5)[:, None] - np.arange(5)[None]))


def test_rig_validates_weights():
    mesh = trimesh.creation.box()
    s = chain(2)
    w = np.zeros((len(mesh.vertices), 2))
    w[:, 0] = 1
    rig = Rig(mesh, s, w)
    assert rig.weights.dtype == np.float32
    with pytest.raises(RigError, match="sum to 1"):
        Rig(mesh, s, w * 0.5)
    with pytest.raises(RigError, match="shape"):
        Rig(mesh, s, w[:, :1])
    bad = w.copy()
    bad[0, 0] = np.inf
    with pytest.raises(RigError, match="NaN or infinite"):
        Rig(mesh, s, bad)
    neg = w.copy()
    neg[0] = [1.5, -0.5]
    with pytest.raises(RigError, match="non-negative"):
        Rig(mesh, s, neg)


def test_load_mesh_normalizes_and_keeps_order(tmp_path):
    box = trimesh.creation.box(extents=(4.0, 2.0, 1.0))
    box.apply_translation([10, -3, 2])
    # duplicate a vertex so a merging loader would change the count
    verts = np.concatenate([box.vertices, box.vertices[:1]])
    mesh = trimesh.Trimesh(verts, box.faces, process=False)
    for ext in [".obj", ".ply", ".stl", ".off", ".glb"]:
        path = tmp_path / f"box{ext}"
        mesh.export(path)
        m = viprig.load_mesh(path)
        lo, hi = m.bounds
        np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-6)
        assert np.isclose((hi - lo).max(), 2.0)
        norm = normalization_of(m)
        if ext in (".obj", ".ply", ".off"):  # these formats keep vertices exactly as written
            assert len(m.vertices) == len(verts)
            np.testing.assert_allclose(norm.to_user(m.vertices), verts, atol=1e-5)


def test_load_mesh_flattens_scene_transforms(tmp_path):
    scene = trimesh.Scene()
    a = trimesh.creation.box()
    scene.add_geometry(a, transform=trimesh.transformations.translation_matrix([5, 0, 0]))
    scene.add_geometry(a.copy(), transform=trimesh.transformations.translation_matrix([-5, 0, 0]))
    path = tmp_path / "two.glb"
    scene.export(path)
    m = viprig.load_mesh(path, normalize=False)
    assert len(m.vertices) == 16
    assert np.isclose(m.bounds[1][0], 5.5) and np.isclose(m.bounds[0][0], -5.5)


def test_normalization_round_trip():
    pts = np.random.default_rng(0).normal(size=(50, 3)) * 7 + 3
    n = Normalization.fit(pts)
    np.testing.assert_allclose(n.to_user(n.to_model(pts)), pts, atol=1e-4)
    assert np.isclose(np.ptp(n.to_model(pts), axis=0).max(), 2.0, atol=1e-5)


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("empty.obj", b"", "empty"),
        ("garbage.glb", b"glTF\x02\x00\x00\x00garbage", "Could not read"),
        ("points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no triangle"),
        ("flat.obj", b"v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", "zero"),
        ("nan.obj", b"v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN"),
        ("mesh.fbx", b"whatever", "Unsupported"),
    ],
)
def test_load_mesh_errors(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(RigError, match=message):
        viprig.load_mesh(path)


def test_load_mesh_missing_file():
    with pytest.raises(RigError, match="No mesh file"):
        viprig.load_mesh("/nonexistent/mesh.obj")


def test_load_mesh_face_limit(tmp_path):
    path = tmp_path / "s.ply"
    trimesh.creation.icosphere(subdivisions=3).export(path)
    with pytest.raises(RigError, match="over the limit"):
        viprig.load_mesh(path, max_faces=100)
