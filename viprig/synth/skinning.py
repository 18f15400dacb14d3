"""Ground-truth skinning with a hidden rigidity style.

Convention (glTF / Blender, DESIGN §3): joint j owns the bones from j to each of its children; the
last joint of a chain also owns the rest of its chain up to the chain's end (so a leaf owns the tip
beyond it); a tip joint placed at the very end of a chain owns nothing (zero weight, as the
``*_end`` joints of artist rigs). A vertex's distance to joint j is its distance to j's owned segments.

Weights: ``w_ij ∝ exp(-(e_ij² - e_ia²) / σ_i²)`` over joints within two hops of the vertex's anchor
joint ``a`` (the joint minimising ``e``), where ``e_ij = d_ij + λ·gap_i(chain(j))`` adds a penalty
for how far the vertex lies outside the body part (chain) of joint j; this keeps a torso vertex
beside an arm from binding to the arm. ``σ_i`` is a per-region blend width from the style times the
region's mean bone length. Regions the style marks rigid, and all accessories, are one-hot. Rows
keep their four largest influences (as glTF exports do) and are renormalized.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .anatomy import Anatomy
from .variants import RigVariant

GAP_PENALTY = 4.0
HOPS = 2
TOP_K = 4
NUM_STYLES = 4


@dataclass
class VariantGeometry:
    """Per-variant data for skinning: owned segments, hop neighbourhoods, present chains."""

    seg_a: np.ndarray  # (S, 3)
    seg_b: np.ndarray  # (S, 3)
    owner: np.ndarray  # (S,) joint owning each segment, sorted
    has_seg: np.ndarray  # (J,) bool
    related: np.ndarray  # (J, J) bool: within HOPS of each other in the tree
    effective_chain: np.ndarray  # (C,) nearest chain with joints (itself, or an ancestor chain)
    bone_length: np.ndarray  # (C,) mean joint spacing of each effective chain


def variant_geometry(anat: Anatomy, var: RigVariant) -> VariantGeometry:
    """Owned segments and neighbourhoods of one rig variant (building frame)."""
    sk = var.skeleton
    J = sk.num_joints
    kids = sk.children()
    seg_a, seg_b, owner = [], [], []
    last_of_chain = {}
    for j in range(J):
        if not var.tip[j]:
            c = int(var.chain[j])
            if c not in last_of_chain or var.t[j] > var.t[last_of_chain[c]]:
                last_of_chain[c] = j
    for j in range(J):
        if var.tip[j]:
            continue
        segs = [sk.joints[c] for c in kids[j]]
        ch = anat.chains[int(var.chain[j])]
        if last_of_chain[int(var.chain[j])] == j and var.t[j] < 0.999:
            segs.append(ch.point_at(1.0)[0])
        if not segs:
            segs.append(sk.joints[j])  # nothing owned beyond it: the joint point itself
        for b in segs:
            seg_a.append(sk.joints[j])
            seg_b.append(b)
            owner.append(j)
    has_seg = np.zeros(J, bool)
    has_seg[np.asarray(owner)] = True
    adj = np.zeros((J, J), np.int32)
    for p, c in sk.bones:
        adj[p, c] = adj[c, p] = 1
    reach = np.eye(J, dtype=np.int32)
    for _ in range(HOPS):
        reach = reach + reach @ adj
    C = len(anat.chains)
    present = np.zeros(C, bool)
    present[np.unique(var.chain[~var.tip])] = True
    eff = np.arange(C)
    for c in range(C):
        e = c
        while not present[e] and anat.chains[e].parent >= 0:
            e = anat.chains[e].parent
        eff[c] = e
    counts = np.bincount(var.chain[~var.tip], minlength=C)
    lengths = np.array([ch.length for ch in anat.chains], np.float32)
    bone = lengths[eff] / np.maximum(counts[eff], 1)
    return VariantGeometry(
        np.asarray(seg_a, np.float32),
        np.asarray(seg_b, np.float32),
        np.asarray(owner),
        has_seg,
        reach > 0,
        eff,
        np.maximum(bone, anat.min_radius).astype(np.float32),
    )


def joint_distances(points: np.ndarray, g: VariantGeometry) -> np.ndarray:
    """(N, J) distance of each point to each joint's owned segments (inf for joints owning nothing)."""
    # expanded form: every term is an (N, S) matrix product, no (N, S, 3) temporaries
    p = points.astype(np.float64)
    a = g.seg_a.astype(np.float64)
    ab = g.seg_b.astype(np.float64) - a
    den = np.maximum((ab * ab).sum(1), 1e-12)
    pa = p @ a.T  # (N, S)
    ap_ab = p @ ab.T - (a * ab).sum(1)
    ap2 = (p * p).sum(1)[:, None] - 2.0 * pa + (a * a).sum(1)
    t = np.clip(ap_ab / den, 0.0, 1.0)
    dist = np.sqrt(np.maximum(ap2 - 2.0 * t * ap_ab + t * t * den, 0.0)).astype(np.float32)  # (N, S)
    J = len(g.has_seg)
    out = np.full((len(points), J), np.inf, np.float32)
    starts = np.flatnonzero(np.r_[True, g.owner[1:] != g.owner[:-1]])
    out[:, g.owner[starts]] = np.minimum.reduceat(dist, starts, axis=1)
    return out


def chain_sdf(anat: Anatomy, points: np.ndarray) -> np.ndarray:
    """(N, C) SDF of each chain's own primitives (its body part) at the points."""
    out = np.full((len(points), len(anat.chains)), 10.0, np.float32)
    for prim in anat.prims:
        out[:, prim.chain] = np.minimum(out[:, prim.chain], prim.sdf(points))
    return out


@dataclass
class Style:
    """A rigidity style: per-chain blend factor (× bone length = σ) and per-chain rigid flags."""

    blend: np.ndarray  # (C,)
    rigid: np.ndarray  # (C,) bool


def sample_style(seed: int, style: int, anat: Anatomy) -> Style:
    """Style ``style`` of character ``seed``: 0 flexible, 1 stiff, 2 and 3 mixed (per-region)."""
    rng = np.random.default_rng([seed, 0x5717, style])
    kinds = sorted({c.kind for c in anat.chains})
    arche = min(style, 2)
    if arche == 0:
        base = {k: rng.uniform(0.35, 0.7) for k in kinds}
    elif arche == 1:
        base = {k: rng.uniform(0.04, 0.12) for k in kinds}
    else:
        base = {k: float(np.exp(rng.uniform(np.log(0.04), np.log(0.8)))) for k in kinds}
    p_rigid = (0.3, 0.85, 0.7)[arche] if anat.family == "robot" else (0.0, 0.15, 0.35)[arche]
    blend = np.array([base[c.kind] * np.exp(rng.normal(0, 0.15)) for c in anat.chains], np.float32)
    rigid = rng.random(len(anat.chains)) < p_rigid
    return Style(blend, rigid)


def skin_weights(
    d: np.ndarray, gap: np.ndarray, region: np.ndarray, var: RigVariant, g: VariantGeometry, style: Style
) -> np.ndarray:
    """Dense (N, J) float32 weights for body points.

    Args:
        d: (N, J) distances to owned segments (`joint_distances`).
        gap: (N, C) how far each point lies outside each chain's volume (≥ 0, 0 for its own region).
        region: (N,) the chain each point belongs to.
        var, g: the rig variant and its `VariantGeometry`.
        style: the rigidity style.
    """
    N, J = d.shape
    e = d + GAP_PENALTY * gap[:, var.chain]
    anchor = np.argmin(e, 1)
    rows = np.arange(N)
    e_a = e[rows, anchor]
    sigma = style.blend[region] * g.bone_length[g.effective_chain[region]]
    logit = -(e * e - (e_a * e_a)[:, None]) / (sigma * sigma)[:, None]
    allowed = g.related[anchor] & np.isfinite(e)
    w = np.where(allowed, np.exp(np.minimum(logit, 0.0)), 0.0).astype(np.float32)
    w[style.rigid[region]] = 0.0
    w[rows, anchor] = np.where(style.rigid[region], 1.0, w[rows, anchor])
    return _top_k(w)


def one_hot(anchor: np.ndarray, J: int) -> np.ndarray:
    w = np.zeros((len(anchor), J), np.float32)
    w[np.arange(len(anchor)), anchor] = 1.0
    return w


def _top_k(w: np.ndarray) -> np.ndarray:
    if w.shape[1] > TOP_K:
        keep = np.argpartition(-w, TOP_K - 1, axis=1)[:, :TOP_K]
        mask = np.zeros(w.shape, bool)
        mask[np.arange(len(w))[:, None], keep] = True
        w = np.where(mask, w, 0.0)
    return (w / w.sum(1, keepdims=True)).astype(np.float32)
