"""Partial drawings (issue 18, item 5): the skeletal prompt drawn from part of the rig, scored against all of it.

A person draws part of a rig — a spine without fingers, one leg of a pair, a rough half — and expects what
the drawing leaves out to be completed. Three seeded drop modes make the drawn part from the ground truth:

- ``chains``: 1–2 whole leaf chains (a leaf up to, not including, its nearest branching joint), never all of
  them (a rig that is one chain loses the tip half of it);
- ``side``: one limb of a symmetric pair (`viprig.bone_names.lateral_limbs`); ``chains`` when nothing pairs;
- ``fraction``: whole subtrees, drawn at random by size, until 30–50 % of the joints are gone.

What is drawn is always a connected subtree holding the root. Its prompt is made as the full-drawing cases
make theirs (`Case.prepare`: the view selected for the drawn skeleton, the same prompt renderer), and every
method is scored against the full rig: the lift can only place what is drawn, a learned model may complete it.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Callable, Sequence

import numpy as np

from ..skeleton import Skeleton
from .cases import Case

SECTION = "skeleton, partial drawings"
FRACTION = (0.3, 0.5)  # share of the joints mode ``fraction`` leaves out
MODE_HELP = {
    "chains": "1–2 whole leaf chains left out",
    "side": "one limb of a symmetric pair left out",
    "fraction": "30–50 % of the joints left out (whole subtrees)",
}


def _subtree_sizes(parents: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """(J,) joints in each kept joint's subtree among the kept ones (0 for dropped joints)."""
    size = keep.astype(np.int64)
    depth = np.zeros(len(parents), np.int64)
    for j in range(len(parents)):  # depth by walking up: children are always deeper than their parents
        q = parents[j]
        while q >= 0:
            depth[j] += 1
            q = parents[q]
    for j in np.argsort(-depth, kind="stable"):  # deepest first, so a child's size is final before its parent's
        if parents[j] >= 0 and keep[j]:
            size[parents[j]] += size[j]
    return size


def _subtree(skeleton: Skeleton, j: int) -> list[int]:
    """``j`` and every joint below it."""
    kids, out, stack = skeleton.children(), [], [j]
    while stack:
        u = stack.pop()
        out.append(u)
        stack.extend(kids[u])
    return out


def leaf_chains(skeleton: Skeleton) -> list[list[int]]:
    """Every leaf's chain: the leaf and its ancestors up to, not including, the nearest branching joint or the root.

    Args:
        skeleton: any skeleton.

    Returns:
        One list per leaf, leaf first (empty for a skeleton of one joint).
    """
    kids = skeleton.children()
    chains = []
    for leaf in (j for j in range(skeleton.num_joints) if not kids[j] and skeleton.parents[j] >= 0):
        chain = [leaf]
        q = int(skeleton.parents[leaf])
        while skeleton.parents[q] >= 0 and len(kids[q]) == 1:
            chain.append(q)
            q = int(skeleton.parents[q])
        chains.append(chain)
    return chains


def drop_chains(skeleton: Skeleton, rng: np.random.Generator) -> np.ndarray:
    """Mode ``chains``: leave out one or two whole leaf chains (`leaf_chains`), keeping at least one.

    Args:
        skeleton: the full rig; a single chain from the root loses its tip half instead.
        rng: draws how many chains go (1 or 2) and which.

    Returns:
        (J,) bool mask of the drawn joints.
    """
    keep = np.ones(skeleton.num_joints, bool)
    chains = leaf_chains(skeleton)
    if len(chains) == 1:  # one chain from the root: leaving it out would leave the root alone, so its tip half goes
        keep[chains[0][: math.ceil(len(chains[0]) / 2)]] = False
    elif chains:
        k = min(int(rng.integers(1, 3)), len(chains) - 1)
        for i in rng.choice(len(chains), size=k, replace=False):
            keep[chains[i]] = False
    return keep


def drop_side(skeleton: Skeleton, rng: np.random.Generator) -> np.ndarray:
    """Mode ``side``: leave out one limb of a symmetric pair, all of its subtree; its mirror stays drawn.

    Args:
        skeleton: the full rig, y up (its mirror plane is searched by `viprig.bone_names.lateral_limbs`).
        rng: picks the limb; with no limb that pairs, mode ``chains`` draws from it instead.

    Returns:
        (J,) bool mask of the drawn joints.
    """
    from ..bone_names import lateral_limbs

    limbs = lateral_limbs(skeleton)
    if not limbs:
        return drop_chains(skeleton, rng)
    keep = np.ones(skeleton.num_joints, bool)
    keep[_subtree(skeleton, limbs[int(rng.integers(len(limbs)))][0])] = False
    return keep


def drop_fraction(skeleton: Skeleton, rng: np.random.Generator, share: tuple[float, float] = FRACTION) -> np.ndarray:
    """Mode ``fraction``: leave out whole subtrees until a share in ``share`` of the joints is gone.

    The count is drawn in ``[ceil(lo·J), floor(hi·J)]``; subtrees that fit what is still to go are drawn with
    probability by size (whole limbs go, not only tips), and a leaf always fits, so the count is met exactly.

    Args:
        skeleton: the full rig.
        rng: the case's generator.
        share: the lowest and highest share left out.

    Returns:
        (J,) bool, True for the joints that are drawn (all of them when ``J`` is too small for the share).
    """
    J = skeleton.num_joints
    keep = np.ones(J, bool)
    lo, hi = math.ceil(share[0] * J), math.floor(share[1] * J)
    if J < 2 or lo > hi:
        return keep
    target = int(rng.integers(lo, hi + 1))
    while (~keep).sum() < target:
        size = _subtree_sizes(skeleton.parents, keep)
        fits = np.flatnonzero(keep & (skeleton.parents >= 0) & (size <= target - (~keep).sum()))
        j = int(rng.choice(fits, p=size[fits] / size[fits].sum()))
        keep[[i for i in _subtree(skeleton, j) if keep[i]]] = False
    return keep


MODES: dict[str, Callable[[Skeleton, np.random.Generator], np.ndarray]] = {
    "chains": drop_chains,
    "side": drop_side,
    "fraction": drop_fraction,
}


def drawn_joints(skeleton: Skeleton, mode: str, seed: int | Sequence[int]) -> np.ndarray:
    """Which joints a partial drawing of ``skeleton`` holds: deterministic for a mode and seed.

    Args:
        skeleton: the full rig.
        mode: one of `MODES`.
        seed: a seed, or a sequence of them (`numpy.random.default_rng`).

    Returns:
        (J,) bool, True for the drawn joints; they form a connected subtree holding the root.
    """
    return MODES[mode](skeleton, np.random.default_rng(seed))


def drawn_part(skeleton: Skeleton, keep: np.ndarray) -> Skeleton:
    """The kept joints as a skeleton of their own (same order, names kept); ``keep`` must be closed upwards."""
    kept = np.flatnonzero(keep)
    new = np.full(skeleton.num_joints, -1, np.int64)
    new[kept] = np.arange(len(kept))
    parents = skeleton.parents[kept]
    return Skeleton(skeleton.joints[kept], np.where(parents >= 0, new[np.maximum(parents, 0)], -1),
                    [skeleton.names[i] for i in kept])  # fmt: skip


def partial_cases(cases: list[Case], mode: str, seed: int = 0) -> tuple[list[Case], list[float]]:
    """The cases with prompts drawn from a part of their rig; each still scores against the full rig.

    Args:
        cases: benchmark cases (prepared or not).
        mode: one of `MODES`.
        seed: the run's seed; each case's drop draws from ``(seed, mode, its name)``.

    Returns:
        Prepared cases (``skeleton`` the full rig, prompt and view from the drawn part) and each one's share
        of the joints drawn.
    """
    out, shares = [], []
    for case in cases:
        keep = drawn_joints(case.skeleton, mode, [seed, list(MODES).index(mode), zlib.crc32(case.name.encode())])
        drawn = dataclasses.replace(case, skeleton=drawn_part(case.skeleton, keep)).prepare()  # as full drawings are
        out.append(dataclasses.replace(drawn, name=f"{case.name} [{mode}]", skeleton=case.skeleton))
        shares.append(float(keep.mean()))
    return out, shares


def partial_tables(methods: dict, splits: dict[str, list[Case]], *, seed: int = 0, modes=tuple(MODES)) -> dict:
    """Every method on every split under every drop mode: one table per split, rows per (mode, method).

    Args:
        methods: ``{row name: method}`` (`viprig.bench.skeleton.evaluate`'s); the lift's row, when present,
            is the reference of the ``/ lift`` column.
        splits: ``{split name: cases}``.
        seed: seed of the drop modes.
        modes: the drop modes to run.

    Returns:
        ``{split name: {"columns", "rows"}}``.
    """
    from . import skeleton as sk

    tables = {}
    for name, cases in splits.items():
        rows = []
        for mode in modes:
            drawn, shares = partial_cases(cases, mode, seed)
            results = sk.evaluate(methods, drawn, f"{name} [{mode}]")
            lift = results.get(sk.LIFT, {}).get("j2j")
            for row in sk.table(results)["rows"]:
                j2j = row[1]
                ratio = j2j / lift if j2j is not None and lift else None
                rows.append([mode, 100.0 * float(np.mean(shares)), row[0], *row[1:4], ratio, *row[4:]])
        cols = sk.table({})["columns"]
        tables[name] = {"columns": ["drop mode", "joints drawn %", cols[0], *cols[1:4], "CD-J2J / lift", *cols[4:]],
                        "rows": rows}  # fmt: skip
    return tables


def run_partial(args, splits: dict[str, list[Case]]) -> None:
    """``python -m viprig.bench skeleton --partial``: the lift, the guide alone, the shipped generator with and
    without the guide, on partial drawings of every split; recorded as the section `SECTION`.

    Args:
        args: the bench's arguments (``weights``, ``seed``, ``note``, ``n_test``, ``n_zeroshot``, ``record_as``).
        splits: ``{split name: cases}``, the real rigs evaluation only.
    """
    from .. import load
    from . import skeleton as sk
    from .report import record

    base = load(args.weights)
    if base.skeleton_model is None:
        raise SystemExit("no skeleton weights to benchmark")
    methods = {k: m for k, m in sk.reference_methods(base).items() if k != sk.BACKBONE}  # it never sees the drawing
    methods.update(sk.shipped_methods(base))
    from ..bone_names import lateral_limbs

    tables = partial_tables(methods, splits, seed=args.seed)
    counts = ", ".join(f"{name} {len(cases)}" for name, cases in splits.items())
    unpaired = ", ".join(
        f"{name} {sum(not lateral_limbs(c.skeleton) for c in cases)}" for name, cases in splits.items()
    )
    notes = [
        f"Prompts drawn from part of the rig, scored against the full rig (CD in percent); n: {counts}; seed "
        f"{args.seed}. Drop modes: " + "; ".join(f"`{m}` {h}" for m, h in MODE_HELP.items()) + ". `side` falls "
        f"back to `chains` where no limb pairs ({unpaired} cases). The view is selected for the drawn part and "
        "the prompt rendered as in the section `skeleton` (full drawings); the lift places only what is drawn. "
        f"'{sk.SHIPPED}' decodes as shipped ({'under' if base.config.sketch_guidance else 'without'} the sketch "
        "guide); 'CD-J2J / lift' is a row's CD-J2J over the "
        "lift's in the same mode (below 1: closer to the full rig than the drawing alone).",
        *args.note,
    ]
    record(args.record_as or SECTION, tables, notes=notes)
