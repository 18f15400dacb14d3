"""Level matching: make each painted point's weights as blended as its rigidity level says (issue #6).

A rigidity prompt paints every visible point with a level of its weights' normalized entropy
(`viprig.prompts.rigidity_levels`: rigid, transitional, flexible). A learned explicit head only
approaches that level; level matching then enforces it. Each point whose entropy lies outside its
level's band gets its own temperature, found by bisection, that puts the entropy on the band's nearest
edge: ``w_i ∝ w_i^{s_i}`` (the paper's explicit variant rescales γ per point, and ``s_i`` is exactly such
a rescale, solved rather than predicted). A temperature keeps the order of a point's joints, so the
strongest joint never changes, and it keeps pruned (zero) weights at zero; points inside their band,
unpainted points and one-joint rigs are left exactly as they were, so a repaint changes the points under
it and no others. A blend painted over a point that pruning left with a single joint is matched over its
few strongest unpruned joints instead.

The painting only covers the visible side. `spread_levels` gives each hidden point the level of the
nearest visible point, and none (-1) when that point is visible but unpainted, so a partial painting
stays partial.

The bands are wider than the prompt's cut points where that helped on the validation split: rigid
points are sharpened to ``H ≤ 0.005`` (the prompt says ``H < 0.05``, and the rigid ground truth is
nearly one-hot) and flexible ones softened to ``H ≥ 0.3`` (``H ≥ 0.2``); see the skinning model card.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

# (low, high) normalized-entropy band of each level: rigid, transitional, flexible
LEVEL_BANDS: tuple[tuple[float, float], ...] = ((0.0, 0.005), (0.05, 0.20), (0.30, 1.0))
LOG_SCALE_LIMIT = 9.0  # temperatures between e^-9 and e^9
FALLBACK_JOINTS = 4  # a blend painted over a single pruned joint spreads over the row's 4 strongest (glTF's 4 too)


def normalized_entropy(log_w: np.ndarray) -> np.ndarray:
    """``-Σ_j p_j log p_j / log J`` of ``p = softmax(log_w)`` per row: (N, J) -> (N,); 0 when J = 1.

    ``log_w`` may hold ``-inf`` (a zero weight), but each row needs one finite entry.
    """
    J = log_w.shape[1]
    if J < 2:
        return np.zeros(len(log_w))
    z = log_w - log_w.max(1, keepdims=True)
    p = np.exp(z)
    s = p.sum(1)
    # Σ p log p with p = e^z / s, in terms of z; zero weights (z = -inf) add nothing
    pz = (p * np.where(p > 0, z, 0.0)).sum(1)
    return -(pz / s - np.log(s)) / np.log(J)


def match_levels(
    weights: np.ndarray,
    levels: np.ndarray,
    bands: tuple[tuple[float, float], ...] = LEVEL_BANDS,
    *,
    unpruned_log: np.ndarray | None = None,
    iters: int = 24,
) -> np.ndarray:
    """Per-point temperatures that put each painted point's entropy in its level's band.

    Args:
        weights: (N, J) rows of non-negative weights summing to 1.
        levels: (N,) int level per point (0 rigid, 1 transitional, 2 flexible; -1 = no paint, left as is).
        bands: ``(low, high)`` normalized-entropy band per level.
        unpruned_log: (N, J) log-weights before pruning, if ``weights`` were pruned. A row whose pruned support is
            too small for its band (one joint left where a blend is painted) is matched on these instead, over
            its `FALLBACK_JOINTS` strongest joints (log space: a confident row's small weights underflow to zero).
        iters: bisection steps on ``log s`` (24 resolve it to about 1e-6).

    Returns:
        (N, J) float32 weights; rows in their band (or at the temperature limit) and every other row unchanged.
    """
    w = np.asarray(weights, np.float64)
    levels = np.asarray(levels)
    if w.ndim != 2 or levels.shape != (len(w),):
        raise ValueError(f"weights (N, J) and levels (N,) expected; got {w.shape} and {levels.shape}")
    out = np.array(weights, np.float32, copy=True)
    if w.shape[1] < 2:
        return out
    with np.errstate(divide="ignore"):
        log_w = np.log(w)  # zeros stay zero at every temperature: a pruned joint is never brought back
    rows, p, short = _match_log(log_w, levels, bands, iters)
    out[rows] = p
    if unpruned_log is not None:
        short = rows[short & ((w[rows] > 0).sum(1) < 2)]  # to be blended, but a single joint is left
        if len(short):
            lw = np.asarray(unpruned_log, np.float64)[short]
            # the row's strongest few joints only: a blend among the nearest bones, not a haze over all of them
            keep = np.argsort(-lw, axis=1)[:, : min(FALLBACK_JOINTS, lw.shape[1])]
            top = np.full_like(lw, -np.inf)
            np.put_along_axis(top, keep, np.take_along_axis(lw, keep, 1), 1)
            rows, p, _ = _match_log(top, levels[short], bands, iters)
            e = np.exp(top - top.max(1, keepdims=True))
            out[short] = e / e.sum(1, keepdims=True)
            out[short[rows]] = p
    return out


def _match_log(
    log_w: np.ndarray, levels: np.ndarray, bands: tuple[tuple[float, float], ...], iters: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows outside their band, their matched weights (n, J) float32, and which of them were to be blended more."""
    h = normalized_entropy(log_w)
    target = np.full(len(log_w), np.nan)
    for level, (low, high) in enumerate(bands):
        sel = levels == level
        target[sel & (h > high)] = high
        target[sel & (h < low)] = low
    rows = np.nonzero(~np.isnan(target))[0]
    lw, t = log_w[rows], target[rows]
    lo, hi = np.full(len(rows), -LOG_SCALE_LIMIT), np.full(len(rows), LOG_SCALE_LIMIT)
    for _ in range(iters):  # entropy falls as the scale grows
        mid = 0.5 * (lo + hi)
        too_blended = normalized_entropy(lw * np.exp(mid)[:, None]) > t
        lo, hi = np.where(too_blended, mid, lo), np.where(too_blended, hi, mid)
    z = lw * np.exp(0.5 * (lo + hi))[:, None]
    p = np.exp(z - z.max(1, keepdims=True))
    return rows, (p / p.sum(1, keepdims=True)).astype(np.float32), t > h[rows]


def spread_levels(points: np.ndarray, levels: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Give each hidden point the level of the nearest visible point (which may be unpainted, -1).

    Args:
        points: (N, 3) positions; levels: (N,) painted levels, -1 where nothing is painted.
        visible: (N,) bool, the points the painting's view sees (painted ones among them).

    Returns:
        (N,) int8 levels: painted and visible points as given, hidden ones as their nearest visible point.
    """
    levels = np.asarray(levels, np.int8)
    visible = np.asarray(visible, bool) | (levels >= 0)
    out = levels.copy()
    if visible.any() and not visible.all():
        _, nearest = cKDTree(np.asarray(points)[visible]).query(np.asarray(points)[~visible])
        out[~visible] = levels[visible][nearest]
    return out
