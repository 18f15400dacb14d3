"""Bone heat and GVB on a hand-checkable two-bone tube, plus timing on a 5k-vertex mesh."""

from __future__ import annotations

import time

import numpy as np
import pytest
from _toy import tube

from viprig.baselines import bone_heat_weights, gvb_weights
from viprig.baselines.bone_heat import joint_distances, joint_segments, owned_distances, segment_projection
from viprig.skeleton import Skeleton

BASELINES = [bone_heat_weights, gvb_weights]


TWO_BONES = Skeleton(np.array([[0, -0.8, 0], [0, 0, 0], [0, 0.8, 0]]), np.array([-1, 0, 1]))


@pytest.mark.parametrize("fn", BASELINES, ids=lambda f: f.__name__)
def test_two_bone_tube_is_smooth_and_in_the_convention(fn):
    V, F = tube()
    t = time.perf_counter()
    W = fn(V, F, TWO_BONES)
    print(f"{fn.__name__}: {len(V)} vertices, {time.perf_counter() - t:.3f} s")
    assert W.shape == (len(V), 3) and W.dtype == np.float32 and (W >= 0).all()
    np.testing.assert_allclose(W.sum(1), 1, atol=1e-5)
    side = np.abs(V[:, 1]) < 1 - 1e-9  # ring vertices (the caps' centres sit at |y| = 1)
    ys = np.unique(np.round(V[side, 1], 6))
    prof = np.array([W[side & np.isclose(V[:, 1], y)].mean(0) for y in ys])  # (rings, 3)
    span = (ys >= -0.8 - 1e-6) & (ys <= 0.8 + 1e-6)
    # root joint 0 owns the lower bone, joint 1 the upper one, the leaf its tip
    assert (np.diff(prof[span, 0]) <= 1e-3).all(), "joint 0 must fade monotonically along the tube"
    assert (np.diff(prof[ys >= 0, 2]) >= -1e-3).all(), "the leaf must grow monotonically towards the tip"
    assert prof[0, 0] > 0.95 and prof[np.isclose(ys, -0.8), 0] > 0.95  # near one-hot at the lower end
    assert prof[-1].argmax() == 2 and prof[-1, 0] < 0.05  # the tip belongs to the leaf
    diff = prof[:, 0] - prof[:, 1]
    cross = ys[np.flatnonzero(np.diff(np.sign(diff)) != 0)]
    assert len(cross) >= 1 and np.abs(cross).min() <= 0.1, f"0/1 crossing at {cross}, expected near y = 0"
    mid = np.isclose(ys, 0.0)
    assert abs(diff[mid][0]) < 0.1


@pytest.mark.parametrize("fn", BASELINES, ids=lambda f: f.__name__)
def test_one_joint_and_branching_skeleton(fn):
    V, F = tube(n_rings=21, n_sides=12)
    np.testing.assert_array_equal(fn(V, F, Skeleton(np.zeros((1, 3)), np.array([-1]))), 1.0)
    # a root with two children: the root owns both segments, the leaves their tips
    sk = Skeleton(np.array([[0, 0, 0], [0, 0.7, 0], [0, -0.7, 0]]), np.array([-1, 0, 0]))
    W = fn(V, F, sk)
    np.testing.assert_allclose(W.sum(1), 1, atol=1e-5)
    near_root = np.abs(V[:, 1]) < 0.2
    assert (W[near_root].argmax(1) == 0).all()
    assert (W[V[:, 1] > 0.95].argmax(1) == 1).all() and (W[V[:, 1] < -0.95].argmax(1) == 2).all()


def test_joint_segments_follow_the_convention():
    a, b, owner = joint_segments(TWO_BONES, leaf_tip=0.25)
    assert owner.tolist() == [0, 1, 2]
    np.testing.assert_allclose(a[0], [0, -0.8, 0])
    np.testing.assert_allclose(b[0], [0, 0, 0])  # joint 0 owns 0 → 1
    np.testing.assert_allclose(b[2], [0, 1.0, 0])  # the leaf's tip: a quarter of its parent bone beyond it


def test_owned_distances_are_joint_distances_without_the_index():
    """The per-coordinate segment distances: exact point-to-segment distances, and per joint the minimum over its
    own segments, the same bits `joint_distances` (which also finds which segment) gives."""
    rng = np.random.default_rng(0)
    sk = Skeleton(np.array([[0, 0, 0], [0, 0.5, 0], [0.3, 0.8, 0], [-0.3, 0.8, 0.1]]), np.array([-1, 0, 1, 1]))
    pts = rng.normal(size=(200, 3))
    a, b, _ = joint_segments(sk)
    d, t = segment_projection(pts, a, b)
    ref_t = np.clip(((pts[:, None] - a) * (b - a)).sum(-1) / ((b - a) ** 2).sum(-1), 0, 1)
    np.testing.assert_allclose(t, ref_t, atol=1e-12)
    np.testing.assert_allclose(d, np.linalg.norm(pts[:, None] - (a + ref_t[..., None] * (b - a)), axis=-1), atol=1e-12)
    dist, seg = joint_distances(pts, sk)
    assert np.array_equal(owned_distances(pts, sk), dist)
    assert np.array_equal(np.take_along_axis(d, seg, axis=1), dist)


@pytest.mark.parametrize("fn", BASELINES, ids=lambda f: f.__name__)
def test_time_on_a_5k_vertex_mesh(fn):
    V, F = tube(n_rings=201, n_sides=25, radius=0.1)
    J = 20
    sk = Skeleton(np.stack([np.zeros(J), np.linspace(-0.95, 0.95, J), np.zeros(J)], 1), np.arange(J) - 1)
    t = time.perf_counter()
    W = fn(V, F, sk)
    dt = time.perf_counter() - t
    print(f"{fn.__name__}: {len(V)} vertices x {J} joints in {dt:.2f} s")
    np.testing.assert_allclose(W.sum(1), 1, atol=1e-5)
    assert dt < 30


@pytest.mark.parametrize("fn", BASELINES, ids=lambda f: f.__name__)
def test_inside_out_winding_gives_the_same_weights(fn):
    V, F = tube(n_rings=21, n_sides=12)
    np.testing.assert_allclose(fn(V, F[:, ::-1], TWO_BONES), fn(V, F, TWO_BONES), atol=1e-4)


def test_visibility_is_blocked_by_a_wall_but_not_by_the_vertex_own_faces():
    from viprig.baselines.bone_heat import _visibility

    # vertex 0 at x = 1 in a small triangle of its own; a large wall at x = 0.5 between it and the bone on x = 0
    V = np.array([[1, 0, 0], [1, 0.1, 0], [1, 0, 0.1],
                  [0.5, -1, -1], [0.5, 1, -1], [0.5, 0, 1]], dtype=np.float64)  # fmt: skip
    own, wall = np.array([[0, 1, 2]]), np.array([[3, 4, 5]])
    origin, rows = np.zeros((1, 3)), np.array([0])
    assert _visibility(V, own, origin, rows).tolist() == [True]  # its own face at t = 1 never blocks
    assert _visibility(V, np.concatenate([own, wall]), origin, rows).tolist() == [False]
    behind = np.array([[1.5, 0, 0]])  # the bone on the far side: the wall is no longer in between
    assert _visibility(V, np.concatenate([own, wall]), behind, rows).tolist() == [True]


def test_bone_heat_welds_a_seam_split_mesh_back_to_the_modelled_surface():
    V, F = tube()
    # split every vertex of the faces on one side (x > 0), as an exporter does along a UV seam or hard edge
    side = V[F].mean(1)[:, 0] > 0
    copies = np.unique(F[side])
    twin_of = {int(v): len(V) + k for k, v in enumerate(copies)}
    V2 = np.concatenate([V, V[copies]])
    F2 = F.copy()
    F2[side] = np.vectorize(twin_of.get)(F[side])
    W, W2 = bone_heat_weights(V, F, TWO_BONES), bone_heat_weights(V2, F2, TWO_BONES)
    np.testing.assert_allclose(W2[: len(V)], W, atol=1e-6)
    np.testing.assert_allclose(W2[len(V) :], W[copies], atol=1e-6)  # each twin gets its original's weights


def test_bone_heat_of_a_large_mesh_is_solved_on_clusters_and_stays_close(monkeypatch):
    import viprig.baselines.bone_heat as bh

    V, F = tube()
    full = bone_heat_weights(V, F, TWO_BONES)
    monkeypatch.setattr(bh, "MAX_SOLVE_VERTICES", len(V) // 3)
    coarse = bone_heat_weights(V, F, TWO_BONES)
    np.testing.assert_allclose(coarse.sum(1), 1, atol=1e-5)
    assert len(np.unique(coarse, axis=0)) <= len(V) // 3 + 1  # one weight row per cluster
    assert np.abs(coarse - full).sum(1).mean() < 0.06  # a smooth field, sampled a third as densely (0.024)


def test_nearest_owned_segment_is_the_first_of_tied_minima():
    from viprig.baselines.bone_heat import _nearest_owned

    owner = np.array([0, 1, 1, 1, 2, 3, 3])  # joint 1 branches into three segments, joint 3 into two
    d = np.array([[5.0, 2, 1, 1, 7, 3, 3], [1, 0.5, 4, 0.5, 2, 9, 8]])
    dist, seg = _nearest_owned(d, owner, 4)
    np.testing.assert_array_equal(dist, [[5, 1, 7, 3], [1, 0.5, 2, 8]])
    np.testing.assert_array_equal(seg, [[0, 2, 4, 5], [0, 1, 4, 6]])  # ties go to the first segment


def test_bone_heat_solve_split_over_two_threads_is_the_same_to_the_bit(monkeypatch):
    import viprig.baselines.bone_heat as bh

    V, F = tube()
    branching = Skeleton(np.array([[0, -0.8, 0], [0, 0, 0], [0, 0.8, 0], [0.2, 0.4, 0]]), np.array([-1, 0, 1, 1]))
    monkeypatch.setattr(bh, "SPLIT_SOLVE_ENTRIES", (10**12, 10**12))
    whole = bone_heat_weights(V, F, branching)
    monkeypatch.setattr(bh, "SPLIT_SOLVE_ENTRIES", (0, 10**12))
    np.testing.assert_array_equal(bone_heat_weights(V, F, branching), whole)
