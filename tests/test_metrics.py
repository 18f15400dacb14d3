import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from viprig import metrics
from viprig.errors import RigError
from viprig.skeleton import Skeleton


def one_bone(offset=(0.0, 0.0, 0.0)) -> Skeleton:
    j = np.array([[0.0, -0.5, 0.0], [0.0, 0.5, 0.0]]) + np.asarray(offset)
    return Skeleton(j, [-1, 0])


def test_translated_bone_gives_five_percent():
    # 0.1 apart in the [-1, 1] frame = 0.05 in the unit cube = 5 %, for every metric.
    r = metrics.skeleton_cd(one_bone((0.1, 0, 0)), one_bone())
    assert r == pytest.approx({"j2j": 5.0, "j2b": 5.0, "b2b": 5.0}, abs=1e-4)


def test_identical_is_zero_and_symmetric():
    rng = np.random.default_rng(0)
    sk = Skeleton(rng.uniform(-1, 1, (12, 3)), [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 9, 10])
    assert metrics.skeleton_cd(sk, sk) == pytest.approx({"j2j": 0.0, "j2b": 0.0, "b2b": 0.0}, abs=1e-9)
    other = Skeleton(rng.uniform(-1, 1, (5, 3)), [-1, 0, 1, 1, 0])
    a, b = metrics.skeleton_cd(sk, other), metrics.skeleton_cd(other, sk)
    assert a == pytest.approx(b)


def test_mesh_bounds_normalization():
    # A mesh AABB twice as large as the [-1, 1] cube halves the percentages.
    bounds = np.array([[-2.0, -2.0, -2.0], [2.0, 2.0, 2.0]])
    r = metrics.skeleton_cd(one_bone((0.1, 0, 0)), one_bone(), mesh_bounds=bounds)
    assert r["j2j"] == pytest.approx(2.5, abs=1e-4)
    # Translating everything together with the bounds changes nothing.
    t = np.array([3.0, -1.0, 0.5])
    r2 = metrics.skeleton_cd(one_bone(t + (0.1, 0, 0)), one_bone(t), mesh_bounds=bounds + t)
    assert r2 == pytest.approx(r, abs=1e-4)
    with pytest.raises(RigError):
        metrics.skeleton_cd(one_bone(), one_bone(), mesh_bounds=np.zeros((2, 3)))


def test_hand_computed_j2b_differs_from_j2j():
    # gt: one bone (0,-0.5,0)-(0,0.5,0); pred: a single joint at its middle.
    pred = Skeleton(np.zeros((1, 3)), [-1])
    r = metrics.skeleton_cd(pred, one_bone())
    # J2J: pred->gt 0.25 (unit cube), gt->pred 0.25 each -> 25 %.
    assert r["j2j"] == pytest.approx(25.0, abs=1e-6)
    # J2B: pred joint lies on the gt bone (0); gt joints to pred "bone" (the joint) 0.25 -> mean 12.5 %.
    assert r["j2b"] == pytest.approx(12.5, abs=1e-6)
    # B2B: 101 gt samples y = -0.25 + 0.005 k to the point: mean |y| = 0.005 * 2550 / 101; point to samples 0.
    assert r["b2b"] == pytest.approx(100 * 0.5 * 0.005 * 2550 / 101, abs=1e-6)


def test_sample_bones_spacing_and_ends():
    j = np.array([[0.0, 0, 0], [0.0, 0.0123, 0], [0.0, 0.0123, 0.001]])
    s = metrics.sample_bones(j, np.array([[0, 1], [1, 2]]))
    # 0.0123 / 0.005 = 2.46 -> 2 segments, 3 points incl. both ends; 0.001 -> n = 0 -> parent only
    assert len(s) == 4
    np.testing.assert_allclose(s[:3, 1], [0, 0.00615, 0.0123])
    np.testing.assert_allclose(s[3], j[1])


def test_merge_duplicate_joints():
    j = np.array([[0, 0, 0], [0.001, 0, 0], [0.1, 0, 0], [0.1, 0.002, 0]], float)
    bones = np.array([[0, 1], [1, 2], [2, 3]])
    mj, mb = metrics.merge_duplicate_joints(j, bones)
    assert len(mj) == 2 and mb.tolist() == [[0, 1]]
    np.testing.assert_allclose(mj, j[[0, 2]])
    # Near-duplicate joints do not change the metric.
    base = Skeleton(np.array([[0, 0, 0], [0.2, 0, 0]]), [-1, 0])
    dup = Skeleton(np.array([[0, 0, 0], [0.2, 0, 0], [0.2 + 0.002, 0, 0]]), [-1, 0, 1])
    assert metrics.skeleton_cd(dup, base) == pytest.approx({"j2j": 0, "j2b": 0, "b2b": 0}, abs=1e-9)
    single = metrics.merge_duplicate_joints(np.zeros((3, 3)), np.array([[0, 1], [1, 2]]))
    assert len(single[0]) == 1 and len(single[1]) == 0


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 30), st.integers(1, 30))
def test_cd_properties(seed, jp, jg):
    rng = np.random.default_rng(seed)

    def rand(J):
        par = np.array([-1] + [int(rng.integers(0, k)) for k in range(1, J)])
        return Skeleton(rng.uniform(-1, 1, (J, 3)), par)

    a, b = rand(jp), rand(jg)
    r = metrics.skeleton_cd(a, b)
    assert all(0 <= v <= 100 * math.sqrt(3) for v in r.values())
    assert r == pytest.approx(metrics.skeleton_cd(b, a))


def test_skinning_prl_hand_computed():
    gt = np.array([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.0, 0.2, 0.8]])
    pred = np.array([[0.9, 0.1, 0.0], [0.5, 0.5, 0.0], [0.0, 0.0, 1.0]])
    r = metrics.skinning_prl(pred, gt)
    # pred active: 2+2+1 = 5, gt active: 1+2+2 = 5, both: 1+2+1 = 4
    assert r["precision"] == pytest.approx(4 / 5)
    assert r["recall"] == pytest.approx(4 / 5)
    # L1 rows: 0.2, 0, 0.4 -> 0.6 / 3
    assert r["l1"] == pytest.approx(0.2)
    assert metrics.skinning_prl(gt, gt) == pytest.approx({"precision": 1, "recall": 1, "l1": 0})


def test_skinning_prl_threshold_and_invalid_rows():
    gt = np.array([[1.0, 0.0], [0.3, 0.3], [0.5, 0.5]])  # row 1 sums to 0.6: not scored
    pred = np.array([[0.99995, 0.00005], [0.0, 1.0], [1.0, 0.0]])
    r = metrics.skinning_prl(pred, gt)
    # 0.00005 is below 1e-4: inactive. Scored rows 0 and 2: pred active 2, gt active 3, hit 2.
    assert r["precision"] == pytest.approx(1.0)
    assert r["recall"] == pytest.approx(2 / 3)
    assert r["l1"] == pytest.approx((0.0001 + 1.0) / 2)
    assert metrics.skinning_prl(pred, gt, threshold=1e-5)["precision"] == pytest.approx(2 / 3)


def test_strongest_joint_agreement_hand_computed():
    gt = np.array([[1.0, 0.0, 0.0], [0.3, 0.3, 0.0], [0.0, 0.4, 0.6], [0.6, 0.4, 0.0]])  # row 1 sums to 0.6: not scored
    pred = np.array([[0.9, 0.1, 0.0], [0.0, 0.0, 1.0], [0.0, 0.7, 0.3], [0.51, 0.49, 0.0]])
    # scored rows 0, 2, 3: strongest joints 0 / 1 / 0 against 0 / 2 / 0 -> 2 of 3
    assert metrics.strongest_joint_agreement(pred, gt) == pytest.approx(2 / 3)
    sharper = pred**4 / (pred**4).sum(1, keepdims=True)  # a temperature keeps every row's strongest joint
    assert metrics.strongest_joint_agreement(sharper, gt) == pytest.approx(2 / 3)
    assert metrics.strongest_joint_agreement(gt, gt) == 1.0
    with pytest.raises(RigError, match="same shape"):
        metrics.strongest_joint_agreement(pred[:, :2], gt)


def test_skinning_prune_option():
    gt = np.array([[1.0, 0.0, 0.0]])
    pred = np.array([[0.8, 0.1, 0.1]])
    raw = metrics.skinning_prl(pred, gt)
    assert raw["precision"] == pytest.approx(1 / 3) and raw["l1"] == pytest.approx(0.4)
    pruned = metrics.skinning_prl(pred, gt, prune=0.15)  # 0.1 < 0.15 * 0.8 -> 0, renormalize
    assert pruned["precision"] == pytest.approx(1.0) and pruned["l1"] == pytest.approx(0.0, abs=1e-8)


def test_skinning_errors():
    with pytest.raises(RigError, match="same shape"):
        metrics.skinning_prl(np.ones((3, 2)) / 2, np.ones((3, 3)) / 3)
    with pytest.raises(RigError, match="summing to 1"):
        metrics.skinning_prl(np.ones((2, 2)), np.zeros((2, 2)))
    with pytest.raises(RigError, match="NaN"):
        metrics.skinning_prl(np.full((1, 2), np.nan), np.array([[1.0, 0.0]]))


def test_aggregate_counts_failures():
    res = [{"j2j": 1.0, "b2b": 2.0}, None, {"j2j": 3.0, "b2b": 4.0}, {"j2j": float("nan"), "b2b": 1.0}]
    out = metrics.aggregate(res)
    assert out == {"j2j": 2.0, "b2b": 3.0, "n": 2, "failures": 2}
    empty = metrics.aggregate([None, None])
    assert empty == {"n": 0, "failures": 2}


def test_normalized_entropy():
    w = np.array([[1.0, 0, 0, 0], [0.25, 0.25, 0.25, 0.25], [0.5, 0.5, 0, 0]])
    h = metrics.normalized_entropy(w)
    np.testing.assert_allclose(h, [0.0, 1.0, 0.5], atol=1e-9)
    np.testing.assert_array_equal(metrics.normalized_entropy(np.ones((3, 1))), np.zeros(3))


def test_prompt_following():
    variants = [one_bone(), one_bone((0.5, 0, 0)), one_bone((0, 0, 0.8))]
    pred = one_bone((0.45, 0, 0))
    assert metrics.prompt_following(pred, variants, 1)
    assert not metrics.prompt_following(pred, variants, 0)
    assert not metrics.prompt_following(one_bone(), [one_bone(), one_bone()], 0)  # tie is not following
    with pytest.raises(RigError):
        metrics.prompt_following(pred, variants[:1], 0)
    with pytest.raises(RigError):
        metrics.prompt_following(pred, variants, 3)


def test_edit_locality():
    before = np.array([[0.5, 0.5], [0.5, 0.5], [1.0, 0.0], [0.0, 1.0]])
    after = np.array([[1.0, 0.0], [0.5, 0.5], [0.9, 0.1], [0.0, 1.0]])
    region = np.array([True, True, False, False])
    r = metrics.edit_locality(before, after, region)
    assert r["entropy_before"] == pytest.approx(1.0)
    assert r["entropy_after"] == pytest.approx(0.5, abs=1e-9)
    assert r["entropy_drop"] == pytest.approx(0.5, abs=1e-9)
    assert r["l1_inside"] == pytest.approx(0.5)  # (1.0 + 0) / 2
    assert r["l1_outside"] == pytest.approx(0.1)  # (0.2 + 0) / 2
    assert r["outside_inside_ratio"] == pytest.approx(0.2)
    whole = metrics.edit_locality(before, before, np.ones(4, bool))
    assert whole["l1_outside"] == 0.0 and whole["outside_inside_ratio"] == 0.0
    with pytest.raises(RigError, match="no vertex"):
        metrics.edit_locality(before, after, np.zeros(4, bool))
    with pytest.raises(RigError, match="bool"):
        metrics.edit_locality(before, after, np.ones(3, bool))
