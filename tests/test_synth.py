"""SynthRig: determinism, valid rig variants inside the mesh, styled weights, splits and shards."""

from __future__ import annotations

import numpy as np
import pytest

from viprig.rig import check_weights
from viprig.synth import FAMILIES, ZERO_SHOT_FAMILIES, family_for_seed, generate_character, split_seeds
from viprig.synth.dataset import load_samples, write_shards

ALL = FAMILIES + ZERO_SHOT_FAMILIES


def _winding_number(mesh, points: np.ndarray) -> np.ndarray:
    """Generalized winding number (1 inside a closed outward-oriented surface, 0 outside)."""
    tri = np.asarray(mesh.vertices, np.float64)[np.asarray(mesh.faces)]
    out = []
    for p in np.asarray(points, np.float64):
        a, b, c = (tri[:, k] - p for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = la * lb * lc + (a * b).sum(1) * lc + (b * c).sum(1) * la + (c * a).sum(1) * lb
        out.append(np.arctan2(num, den).sum() / (2 * np.pi))
    return np.asarray(out)


@pytest.fixture(scope="module")
def chars():
    return {fam: generate_character(3, fam) for fam in ALL}


def test_determinism():
    a, b = generate_character(5), generate_character(5)
    assert a.family == b.family
    assert np.asarray(a.mesh.vertices).tobytes() == np.asarray(b.mesh.vertices).tobytes()
    assert np.asarray(a.mesh.faces).tobytes() == np.asarray(b.mesh.faces).tobytes()
    for k in range(len(a.variants)):
        assert a.variants[k].joints.tobytes() == b.variants[k].joints.tobytes()
    assert a.skin(1, 2).tobytes() == b.skin(1, 2).tobytes()


@pytest.mark.parametrize("fam", ALL)
def test_mesh_frame_and_faces(chars, fam):
    ch = chars[fam]
    v = np.asarray(ch.mesh.vertices)
    lo, hi = v.min(0), v.max(0)
    assert np.allclose((lo + hi) / 2, 0, atol=1e-5) and np.isclose((hi - lo).max(), 2, atol=1e-5)
    assert 5000 <= len(ch.mesh.faces) <= 30000
    assert ch.rigid_mask.shape == (len(v),) and ch.rigid_mask.dtype == bool
    assert ch.family == fam and ch.num_styles >= 3


@pytest.mark.parametrize("fam", ALL)
def test_variants_are_trees_inside_the_mesh(chars, fam):
    ch = chars[fam]
    assert len(ch.variants) >= 3 and len(ch.variant_names) == len(ch.variants)
    body = ch.mesh.submesh([np.arange(ch.num_body_faces)], append=True)
    assert body.is_watertight and body.volume > 0  # closed and outward-oriented
    for sk in ch.variants:
        assert (sk.parents == -1).sum() == 1  # Skeleton validated the tree; one root
        assert (ch.body_sdf(sk.joints) < 0).all()
        assert (_winding_number(body, sk.joints) > 0.5).all()
        assert len(set(sk.names)) == sk.num_joints
    sigs = {(sk.num_joints, sk.root, sk.joints.round(4).tobytes()) for sk in ch.variants}
    assert len(sigs) == len(ch.variants)  # variants of one mesh differ


@pytest.mark.parametrize("fam", ["biped", "robot", "octopus"])
def test_weights_normalized_and_styled(chars, fam):
    ch = chars[fam]
    V = len(ch.mesh.vertices)
    for k, sk in enumerate(ch.variants):
        ws = [ch.skin(k, s) for s in range(ch.num_styles)]
        for w in ws:
            assert w.shape == (V, sk.num_joints) and w.dtype == np.float32
            check_weights(w, V, sk.num_joints)
            assert ((w > 0).sum(1) <= 4).all()
        assert not np.allclose(ws[0], ws[1], atol=1e-3)  # flexible vs stiff style


def test_accessories_are_one_hot(chars):
    with_acc = [ch for ch in chars.values() if ch.rigid_mask.any()]
    assert with_acc, "no accessory in the sampled characters"
    for ch in with_acc:
        for s in range(ch.num_styles):
            w = ch.skin(0, s)[ch.rigid_mask]
            assert np.allclose(w.max(1), 1.0)


def test_zero_shot_families_are_held_out():
    for split in ("train", "val", "test"):
        fams = {family_for_seed(s) for s in split_seeds(split, 2000)}
        assert fams <= set(FAMILIES) and not fams & set(ZERO_SHOT_FAMILIES)
    assert {family_for_seed(s) for s in split_seeds("zeroshot", 200)} == set(ZERO_SHOT_FAMILIES)
    ranges = [set(split_seeds(s, 1000)) for s in ("train", "val", "test", "zeroshot")]
    assert all(not (a & b) for i, a in enumerate(ranges) for b in ranges[i + 1 :])


def test_shards_round_trip(tmp_path):
    seeds = split_seeds("val", 3)
    meta = write_shards(tmp_path, seeds, workers=1, shard_size=2, progress=False)
    assert len(meta["shards"]) == 2 and (tmp_path / "meta.json").is_file()
    samples = load_samples(tmp_path)
    assert {s.character for s in samples} == set(seeds)
    for s in samples[::3]:
        ch = generate_character(s.character)
        assert np.array_equal(s.vertices, np.asarray(ch.mesh.vertices, np.float32))
        assert np.array_equal(s.skeleton.joints, ch.variants[s.variant].joints)
        assert s.variant_name == ch.variant_names[s.variant] and s.family == ch.family
        assert np.abs(s.weights - ch.skin(s.variant, s.style)).max() < 1e-4
        assert np.array_equal(s.rigid_mask, ch.rigid_mask)
        assert s.normals.shape == s.vertices.shape and s.mesh.faces.shape == s.faces.shape
