"""The volumetric geodesic skinning prior (`viprig.baselines.geodesic_prior`) on hand-made shapes."""

import numpy as np
import pytest
import trimesh

from viprig.baselines import geodesic_prior, prior_weights
from viprig.skeleton import Skeleton


@pytest.fixture(scope="module")
def legs():
    """Two parallel capsule legs (x = ±0.3, radius 0.2, a 0.2 gap between them) joined by a hip block at the top."""
    parts = []
    for x in (-0.3, 0.3):
        c = trimesh.creation.capsule(height=2.0, radius=0.2, count=[16, 16])  # along z, centred
        c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # along y
        c.apply_translation([x, 0.0, 0.0])
        parts.append(c)
    parts.append(
        trimesh.creation.box(extents=(1.0, 0.4, 0.4), transform=trimesh.transformations.translation_matrix([0, 1.1, 0]))
    )
    mesh = trimesh.util.concatenate(parts)
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=0.1)  # vertices along the shins
    joints = [
        [0, 1.1, 0],
        [-0.3, 1.0, 0],
        [-0.3, 0.0, 0],
        [-0.3, -1.0, 0],
        [0.3, 1.0, 0],
        [0.3, 0.0, 0],
        [0.3, -1.0, 0],
    ]
    skeleton = Skeleton(np.array(joints), np.array([-1, 0, 1, 2, 0, 4, 5]))
    return np.asarray(v), np.asarray(f), skeleton


def test_no_shortcut_through_air(legs):
    V, F, sk = legs
    d = geodesic_prior(V, F, sk, limit=10.0)
    diag = np.linalg.norm(V.max(0) - V.min(0))
    # vertices on leg A's inner side, mid-shin: 0.2 of air from leg B's surface, 0.4 from B's bone
    inner = np.flatnonzero((np.abs(V[:, 0] + 0.1) < 0.02) & (V[:, 1] > -0.8) & (V[:, 1] < -0.2))
    assert len(inner) > 0
    euclid_b = np.abs(V[inner, 0] - 0.3) / diag  # distance to leg B's shin bone (joint 5 owns x = 0.3, y in [-1, 0])
    assert (d[inner, 5] > 3.0 * euclid_b).all()  # the path goes up through the hips and down again
    assert (d[inner, 2] < 1.5 * 0.2 / diag).all()  # its own shin bone is one radius away
    assert (d[inner].argmin(1) == 2).all()
    w = prior_weights(geodesic_prior(V, F, sk))
    assert (w[inner, 5] < 1e-6).all()


def test_monotone_along_a_limb(legs):
    V, F, sk = legs
    d = geodesic_prior(V, F, sk, leaf_tip=0.0, limit=10.0)
    outer = np.flatnonzero((np.abs(V[:, 0] + 0.5) < 0.02) & (np.abs(V[:, 2]) < 0.05) & (np.abs(V[:, 1]) < 0.95))
    order = outer[np.argsort(-V[outer, 1])]  # from the hip down to the foot
    to_foot = d[order, 3]
    h = 2.4 / 40 / np.linalg.norm(V.max(0) - V.min(0))  # one voxel, in diagonal units
    assert (np.diff(to_foot) <= h).all()  # never farther by more than a voxel's quantization
    assert to_foot[0] - to_foot[-1] > 0.5


def test_deterministic_and_typed(legs):
    V, F, sk = legs
    a = geodesic_prior(V, F, sk)
    b = geodesic_prior(V.copy(), F.copy(), sk)
    assert a.dtype == np.float32 and a.shape == (len(V), sk.num_joints)
    np.testing.assert_array_equal(a, b)
    assert (a >= 0).all() and np.isfinite(a).all()
    assert a.max() <= 0.3 + 1e-6  # clamped at the default limit
    w = prior_weights(a)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-5)


def test_boneless_part_falls_back_to_straight_lines(legs):
    V, F, sk = legs
    far = trimesh.creation.icosphere(subdivisions=1, radius=0.1)
    far.apply_translation([1.5, -1.0, 0.0])  # a separate part no bone touches
    V2 = np.vstack([V, far.vertices])
    F2 = np.vstack([F, far.faces + len(V)])
    d = geodesic_prior(V2, F2, sk)
    lone = np.arange(len(V), len(V2))
    assert np.isfinite(d[lone]).all()
    assert np.isin(d[lone].argmin(1), [5, 6]).all()  # nearest in a straight line: leg B's shin or foot
