"""Partial drawings for the skeleton bench: the three drop modes on a toy creature, and a tiny run of the tables."""

import numpy as np
import pytest

from viprig import Skeleton
from viprig.bench import partial
from viprig.bench.cases import synth_cases
from viprig.sketch import parse_sketch, sketch_skeleton


def creature() -> Skeleton:
    """A symmetric 32-joint creature: spine and head, a tail, two arms with two fingers each, two legs."""
    joints, parents = [[0.0, 0.0, 0.0]], [-1]

    def chain(start: int, points: list[list[float]]) -> int:
        for p in points:
            joints.append(p)
            parents.append(start)
            start = len(joints) - 1
        return start

    chest = chain(0, [[0, 0.2, 0], [0, 0.4, 0], [0, 0.6, 0]])
    chain(chest, [[0, 0.75, 0], [0, 0.9, 0]])  # neck, head
    chain(0, [[0, -0.05, -0.2], [0, -0.1, -0.4], [0, -0.15, -0.6]])  # tail
    for s in (1, -1):
        hand = chain(chest, [[0.15 * s, 0.6, 0], [0.35 * s, 0.6, 0], [0.55 * s, 0.6, 0], [0.7 * s, 0.6, 0]])
        chain(hand, [[0.8 * s, 0.62, 0.02], [0.9 * s, 0.64, 0.02]])
        chain(hand, [[0.8 * s, 0.58, -0.02], [0.9 * s, 0.56, -0.02]])
        chain(0, [[0.15 * s, -0.1, 0], [0.15 * s, -0.5, 0], [0.15 * s, -0.9, 0], [0.15 * s, -0.95, 0.15]])
    return Skeleton(np.array(joints), parents)


def _drawn_is_rooted_subtree(sk: Skeleton, keep: np.ndarray) -> bool:
    kept = np.flatnonzero(keep)
    return bool(keep[sk.root] and all(keep[sk.parents[j]] for j in kept if sk.parents[j] >= 0))


@pytest.mark.parametrize("mode", list(partial.MODES))
def test_drop_modes_are_deterministic_rooted_and_partial(mode):
    sk = creature()
    masks = [partial.drawn_joints(sk, mode, seed) for seed in range(12)]
    for seed, keep in enumerate(masks):
        assert np.array_equal(keep, partial.drawn_joints(sk, mode, seed))  # same seed, same drawing
        assert _drawn_is_rooted_subtree(sk, keep) and 0 < keep.sum() < sk.num_joints
        drawn = partial.drawn_part(sk, keep)  # a valid skeleton of its own (one root, a tree)
        assert drawn.num_joints == keep.sum() and np.allclose(drawn.joints, sk.joints[keep])
    assert len({m.tobytes() for m in masks}) > 1  # the seed matters


def test_chains_mode_drops_one_or_two_whole_leaf_chains():
    sk = creature()
    chains = partial.leaf_chains(sk)
    assert sorted(len(c) for c in chains) == [2, 2, 2, 2, 2, 3, 4, 4]  # 4 fingers, neck + head, tail, 2 legs
    for seed in range(12):
        dropped = set(np.flatnonzero(~partial.drawn_joints(sk, "chains", seed)))
        gone = [c for c in chains if set(c) <= dropped]
        assert 1 <= len(gone) <= 2 and dropped == set().union(*map(set, gone))
    line = Skeleton(np.c_[np.zeros(5), np.arange(5), np.zeros(5)], [-1, 0, 1, 2, 3])  # one chain: its tip half goes
    assert partial.drawn_joints(line, "chains", 0).tolist() == [True, True, True, False, False]


def test_side_mode_drops_one_limb_and_keeps_its_mirror():
    sk = creature()
    x = sk.joints[:, 0]
    for seed in range(12):
        keep = partial.drawn_joints(sk, "side", seed)
        gone = np.flatnonzero(~keep)
        assert len(gone) and (np.abs(x[gone]) > 0.1).all() and len(set(np.sign(x[gone]))) == 1  # one side only
        for j in gone:  # its mirror image is still drawn
            mirror = np.linalg.norm(sk.joints - sk.joints[j] * [-1, 1, 1], axis=1).argmin()
            assert keep[mirror]
    spine = Skeleton([[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 1, 1], [0, 1, 2]], [-1, 0, 1, 1, 3])  # nothing pairs
    for seed in range(4):
        assert np.array_equal(partial.drawn_joints(spine, "side", seed), partial.drop_chains(spine, _rng(seed)))


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def test_fraction_mode_leaves_out_30_to_50_percent():
    for sk in (creature(), *(c.skeleton for c in synth_cases("test", 4))):
        for seed in range(12):
            share = 1 - partial.drawn_joints(sk, "fraction", seed).mean()
            assert 0.3 <= share <= 0.5


def test_partial_tables_score_the_drawn_part_against_the_full_rig():
    cases = synth_cases("test", 1)
    full = cases[0].skeleton
    drawn, shares = partial.partial_cases(cases, "fraction", seed=0)
    assert drawn[0].skeleton is full and cases[0].view is None  # scored against the full rig; the input untouched
    uv, _ = parse_sketch(drawn[0].skeleton_prompt)  # the prompt shows the drawn joints only
    assert len(uv) <= round(shares[0] * full.num_joints) < full.num_joints
    lift = {"lift": lambda c: sketch_skeleton(c.mesh, c.skeleton_prompt, c.view)}
    tables = partial.partial_tables(lift, {"t": cases}, modes=("chains", "fraction"))
    t = tables["t"]
    assert t["columns"][:3] == ["drop mode", "joints drawn %", "method"] and len(t["rows"]) == 2
    assert all(len(r) == len(t["columns"]) for r in t["rows"])
    assert t["rows"][1][:3] == ["fraction", pytest.approx(100 * shares[0]), "lift"] and t["rows"][1][-4:-2] == [0, 1]
