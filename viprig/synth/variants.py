"""Rig variants: several valid skeletons for one anatomy, all with joints on the chain polylines.

Variants differ in joint density along chains (compact vs detailed), in which optional chains get
joints (fingers, toes, ears, jaw, fangs), whether clavicle/hip knots and tips get joints, in how a
branch picks its parent joint (the joint whose bone contains the attachment, or the nearest), and
in the root (pelvis, chest or a joint at the body's centroid).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from ..skeleton import Skeleton
from .anatomy import Anatomy

TWIST_KINDS = ("arm", "leg")


@dataclass(frozen=True)
class VariantSpec:
    """How to place joints on an anatomy. ``level`` is compact | medium | detailed."""

    name: str
    level: str
    tips: bool
    optional: bool
    drop_first: bool
    twist: bool
    branch: str  # "contain" | "nearest"
    root: str  # "first" | "front" | "centroid"


@dataclass
class RigVariant:
    """A skeleton in the building frame plus, per joint, its chain, arc-length parameter and tip flag."""

    name: str
    skeleton: Skeleton
    chain: np.ndarray
    t: np.ndarray
    tip: np.ndarray


ROOT_LABELS = {"first": "pelvis", "front": "chest", "centroid": "centroid"}


def sample_specs(rng: np.random.Generator, family: str) -> list[VariantSpec]:
    """The variant recipes of one character: compact and detailed, plus two of the three alternatives."""
    labels = dict(ROOT_LABELS)
    if family in ("snake", "fish"):
        labels.update(first="tail", front="head")
    elif family == "octopus":
        labels.update(first="base", front="mantle")
    med = {"tips": bool(rng.random() < 0.5), "optional": bool(rng.random() < 0.5), "twist": False}
    alts = [
        VariantSpec(
            f"{labels['front']}_root",
            "medium",
            drop_first=bool(rng.random() < 0.5),
            branch="contain",
            root="front",
            **med,
        ),
        VariantSpec(f"{labels['centroid']}_root", "medium", drop_first=True, branch="contain", root="centroid", **med),
        VariantSpec("alt_branch", "medium", drop_first=False, branch="nearest", root="first", **med),
    ]
    keep = sorted(rng.choice(3, size=2, replace=False).tolist())
    # compact and detailed are the two extremes: every optional joint off, or every one on
    extremes = [
        VariantSpec(lv, lv, tips=rich, optional=rich, drop_first=not rich, twist=rich, branch="contain", root="first")
        for lv, rich in (("compact", False), ("detailed", True))
    ]
    return extremes + [alts[k] for k in keep]


def _smooth_count(segs: tuple[int, int], level: str, rng: np.random.Generator) -> int:
    lo, hi = segs
    mid = (lo + hi) // 2
    if level == "compact":
        return int(rng.integers(lo, max(mid, lo) + 1))
    if level == "detailed":
        return int(rng.integers(min(mid + 1, hi), hi + 1))
    return int(rng.integers(lo, hi + 1))


def _chain_params(anat: Anatomy, ci: int, spec: VariantSpec, rng: np.random.Generator, extra: float | None):
    """Sorted (t, is_tip) joint parameters of one chain for a variant."""
    ch = anat.chains[ci]
    ends_in_child = any(c.parent == ci and c.attach > 0.999 for c in anat.chains)
    if ch.smooth:
        n = _smooth_count(ch.segs, spec.level, rng)
        ts = [k / n for k in range(n)]
    else:
        ts = []
        for k in range(len(ch.points) - 1):
            if k == 0 and ch.drop_first and spec.drop_first:
                continue
            if k in ch.optional_knots and not spec.optional:
                continue
            ts.append(float(ch.knot_t[k]))
        if spec.twist and ch.kind in TWIST_KINDS:
            for k in range(1, len(ch.points) - 2):
                if rng.random() < 0.5:
                    ts.append(float(0.5 * (ch.knot_t[k] + ch.knot_t[k + 1])))
    if extra is not None and min(abs(t - extra) for t in ts) > 1e-3:
        ts.append(extra)
    out = [(t, False) for t in sorted(ts)]
    if spec.tips and not ends_in_child:
        out.append((1.0, True))
    return out


def centroid_param(anat: Anatomy, centroid: np.ndarray) -> float:
    """Arc-length parameter of the spine point nearest the body centroid."""
    ts = np.linspace(0.0, 1.0, 201)
    pts = anat.chains[0].point_at(ts)
    return float(ts[np.argmin(((pts - centroid) ** 2).sum(1))])


def build_variant(anat: Anatomy, spec: VariantSpec, rng: np.random.Generator, centroid: np.ndarray) -> RigVariant:
    """Place the joints of one variant and return its skeleton (joints in DFS order from the root)."""
    extra = centroid_param(anat, centroid) if spec.root == "centroid" else None
    pos, par, chain_of, t_of, tip_of, names = [], [], [], [], [], []
    chain_joints: dict[int, list[int]] = {}
    for ci, ch in enumerate(anat.chains):
        if ch.optional and not spec.optional:
            continue
        if ch.parent >= 0 and ch.parent not in chain_joints:
            continue  # the parent chain has no joints in this variant: skip its children too
        params = _chain_params(anat, ci, spec, rng, extra if ci == 0 else None)
        prev = -1
        if ch.parent >= 0:
            prev = _branch_parent(anat, ch.parent, ch.attach, chain_joints[ch.parent], t_of, tip_of, spec.branch)
            p0 = ch.point_at(0.0)[0]
            # a child starting exactly on its parent joint (legs on the pelvis) would duplicate it
            if params and params[0][0] == 0.0 and np.linalg.norm(p0 - pos[prev]) < 0.5 * ch.radius_at(0.0):
                params = params[1:]
        if not [p for p in params if not p[1]]:
            continue
        ids = []
        for k, (t, tip) in enumerate(params):
            pos.append(ch.point_at(t)[0])
            par.append(prev)
            chain_of.append(ci)
            t_of.append(t)
            tip_of.append(tip)
            names.append(f"{ch.name}_end" if tip else f"{ch.name}_{k}")
            prev = len(pos) - 1
            ids.append(prev)
        chain_joints[ci] = ids
    root = _pick_root(anat, spec, chain_joints[0], t_of, tip_of, extra)
    parents = _reroot(np.asarray(par), root)
    skel = Skeleton(np.asarray(pos, np.float32), parents, names)
    order = skel.depth_first_order()
    skel = skel.reindexed(order)
    return RigVariant(
        spec.name, skel, np.asarray(chain_of)[order], np.asarray(t_of)[order], np.asarray(tip_of, bool)[order]
    )


def _branch_parent(anat, parent_chain, attach, joints, t_of, tip_of, rule) -> int:
    cand = [j for j in joints if not tip_of[j]]
    ts = np.asarray([t_of[j] for j in cand])
    if rule == "nearest":
        return cand[int(np.argmin(np.abs(ts - attach)))]
    below = np.flatnonzero(ts <= attach + 1e-6)
    return cand[int(below[-1])] if len(below) else cand[0]


def _pick_root(anat, spec, spine, t_of, tip_of, extra) -> int:
    body = [j for j in spine if not tip_of[j]]
    if spec.root == "first":
        return body[0]
    target = anat.front_attach if spec.root == "front" else extra
    ts = np.asarray([t_of[j] for j in body])
    j = body[int(np.argmin(np.abs(ts - target)))]
    if j == body[0] and len(body) > 1 and spec.root == "front":
        j = body[-1]  # keep the chest root distinct from the pelvis root
    return j


def _reroot(parents: np.ndarray, root: int) -> np.ndarray:
    """Parents of the same undirected tree hung from a new root."""
    adj: list[list[int]] = [[] for _ in parents]
    for c, p in enumerate(parents):
        if p >= 0:
            adj[p].append(c)
            adj[c].append(p)
    out = np.full(len(parents), -1, np.int64)
    seen = np.zeros(len(parents), bool)
    seen[root] = True
    queue = deque([root])
    while queue:
        u = queue.popleft()
        for v in sorted(adj[u]):
            if not seen[v]:
                seen[v] = True
                out[v] = u
                queue.append(v)
    return out


def same_rig(a: Skeleton, b: Skeleton) -> bool:
    """True when two skeletons have identical joints and parents (so a variant adds nothing new)."""
    return (
        a.num_joints == b.num_joints
        and np.array_equal(a.parents, b.parents)
        and np.allclose(a.joints, b.joints, atol=1e-6)
    )


def build_variants(anat: Anatomy, rng: np.random.Generator, centroid: np.ndarray) -> list[RigVariant]:
    """All distinct variants of one anatomy (at least compact and detailed)."""
    out: list[RigVariant] = []
    for spec in sample_specs(rng, anat.family):
        var = build_variant(anat, spec, rng, centroid)
        if not any(same_rig(var.skeleton, o.skeleton) for o in out):
            out.append(var)
    return out
