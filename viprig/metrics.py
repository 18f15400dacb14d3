"""Evaluation metrics (DESIGN §7): skeleton chamfer distances, skinning precision/recall/L1, controllability.

Skeleton CDs follow MagicArticulate/Puppeteer ``eval_utils`` (adapted from RigNet): unit-cube
coordinates (longest side 1), L2 distances, bones sampled at a fixed 0.005 step, duplicate joints
merged within 0.0025 on both sides first, results ×100 (percent of the longest side).

Skinning follows Puppeteer's ``evaluate``: counts pooled over all (vertex, joint) pairs of a mesh,
influence active above a threshold (1e-4, the paper's wording), ``L1 = Σ|w − q| / V``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from .errors import RigError
from .skeleton import Skeleton

BONE_STEP = 0.005
MERGE_TOLERANCE = 0.0025
GT_ROW_SUM_TOLERANCE = 1e-2
ENTROPY_EPS = 1e-12


# ----------------------------------------------------------------------------- skeleton


def _to_unit_cube(points: np.ndarray, mesh_bounds: np.ndarray | None) -> np.ndarray:
    """Map [-1, 1]-frame points to the unit cube: AABB centre to 0, longest side to 1."""
    pts = np.asarray(points, dtype=np.float64)
    if mesh_bounds is None:
        return pts / 2.0  # the load_mesh frame already has centre 0 and longest side 2
    b = np.asarray(mesh_bounds, dtype=np.float64)
    if b.shape != (2, 3) or not np.isfinite(b).all():
        raise RigError(f"mesh_bounds must be a finite (2, 3) array [min, max]; got shape {b.shape}.")
    extent = float((b[1] - b[0]).max())
    if extent <= 1e-12:
        raise RigError("mesh_bounds have zero extent; pass the mesh's AABB [min, max].")
    return (pts - (b[0] + b[1]) / 2.0) / extent


def merge_duplicate_joints(
    joints: np.ndarray, bones: np.ndarray, tolerance: float = MERGE_TOLERANCE
) -> tuple[np.ndarray, np.ndarray]:
    """Merge joints closer than ``tolerance`` and fix the bones (MagicArticulate's rule).

    Greedy in index order: each not-yet-merged joint ``i`` absorbs every later unmerged joint
    within ``tolerance`` of it (not transitively) and represents them. Bones are remapped, then
    self-loops and repeated (parent, child) pairs are dropped and joints left in no bone removed
    (unless no bone is left at all, then the representatives are kept).

    Args:
        joints: (J, 3) positions in unit-cube units.
        bones: (B, 2) (parent, child) indices.
        tolerance: merge distance.

    Returns:
        ``(joints, bones)`` after merging, bones re-indexed into the returned joints.
    """
    J = len(joints)
    rep = np.full(J, -1, dtype=np.int64)
    tree = cKDTree(joints)
    for i in range(J):
        if rep[i] >= 0:
            continue
        rep[i] = i
        for j in tree.query_ball_point(joints[i], tolerance):
            # query_ball_point is inclusive; the reference merges on strict "<".
            if j > i and rep[j] < 0 and np.linalg.norm(joints[j] - joints[i]) < tolerance:
                rep[j] = i
    seen: set[tuple[int, int]] = set()
    kept: list[tuple[int, int]] = []
    for p, c in np.asarray(bones, dtype=np.int64).reshape(-1, 2):
        key = (int(rep[p]), int(rep[c]))
        if key[0] != key[1] and key not in seen:
            seen.add(key)
            kept.append(key)
    used = sorted({k for b in kept for k in b}) if kept else sorted(set(rep.tolist()))
    new_index = {old: new for new, old in enumerate(used)}
    new_bones = np.array([[new_index[p], new_index[c]] for p, c in kept], dtype=np.int64).reshape(-1, 2)
    return np.asarray(joints)[used], new_bones


def sample_bones(joints: np.ndarray, bones: np.ndarray, step: float = BONE_STEP) -> np.ndarray:
    """Points along every bone every ``step``, both ends included.

    A bone of length L gets ``n = round(L / step)`` segments (n + 1 points); ``n = 0`` gives just
    the parent joint. With no bones the joints themselves are returned.

    Args:
        joints: (J, 3) positions.
        bones: (B, 2) (parent, child) indices.
        step: sampling step in the units of ``joints``.

    Returns:
        (S, 3) float64 samples.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if len(bones) == 0:
        return joints.copy()
    out = []
    for p, c in bones:
        a, b = joints[p], joints[c]
        n = int(np.rint(np.linalg.norm(b - a) / step))
        if n == 0:
            out.append(a[None])
        else:
            out.append(a + (b - a) * (np.arange(n + 1)[:, None] / n))
    return np.concatenate(out, axis=0)


def _oneway(src: np.ndarray, dst: np.ndarray) -> float:
    """Mean over ``src`` of the L2 distance to the nearest point of ``dst``."""
    d, _ = cKDTree(dst).query(src, k=1)
    return float(np.mean(d))


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    return 0.5 * (_oneway(a, b) + _oneway(b, a))


def skeleton_cd(pred: Skeleton, gt: Skeleton, *, mesh_bounds: np.ndarray | None = None) -> dict[str, float]:
    """CD-J2J, CD-J2B and CD-B2B between two skeletons, in percent of the mesh's longest side.

    Args:
        pred: predicted skeleton, in the `load_mesh` frame ([-1, 1], longest side 2).
        gt: ground-truth skeleton, same frame.
        mesh_bounds: optional (2, 3) mesh AABB ``[min, max]`` in that frame; its centre and longest
            side define the unit cube. Without it the frame is assumed exact (coordinates / 2).

    Returns:
        ``{"j2j", "j2b", "b2b"}`` as floats, ×100.
    """
    sides = []
    for sk in (pred, gt):
        if not isinstance(sk, Skeleton):
            raise RigError(f"skeleton_cd expects viprig.Skeleton inputs; got {type(sk).__name__}.")
        j = _to_unit_cube(sk.joints, mesh_bounds)
        j, b = merge_duplicate_joints(j, sk.bones)
        sides.append((j, sample_bones(j, b)))
    (jp, sp), (jg, sg) = sides
    return {
        "j2j": 100.0 * _chamfer(jp, jg),
        "j2b": 100.0 * 0.5 * (_oneway(jp, sg) + _oneway(jg, sp)),
        "b2b": 100.0 * _chamfer(sp, sg),
    }


# ----------------------------------------------------------------------------- skinning


def _weights(w: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(w, dtype=np.float64)
    if a.ndim != 2:
        raise RigError(f"{name} must be a (vertices, joints) matrix; got shape {a.shape}.")
    if not np.isfinite(a).all():
        raise RigError(f"{name} contains NaN or infinite values.")
    return a


def _scored_rows(pred_w: np.ndarray, gt_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a prediction and its ground truth that skinning metrics score: those whose ground-truth row sums
    to 1 (within `GT_ROW_SUM_TOLERANCE`), after checking both matrices."""
    w, q = _weights(pred_w, "pred_w"), _weights(gt_w, "gt_w")
    if w.shape != q.shape:
        raise RigError(f"pred_w and gt_w must have the same shape; got {w.shape} and {q.shape}.")
    keep = np.abs(q.sum(axis=1) - 1.0) < GT_ROW_SUM_TOLERANCE
    if not keep.any():
        raise RigError("No ground-truth vertex has weights summing to 1; normalize gt_w rows first.")
    return w[keep], q[keep]


def skinning_prl(
    pred_w: np.ndarray, gt_w: np.ndarray, threshold: float = 1e-4, *, prune: float | None = None
) -> dict[str, float]:
    """Skinning precision, recall and L1 of one mesh (Puppeteer's pooled counts).

    An influence is active where its weight exceeds ``threshold``. Precision is
    |pred ∧ gt| / |pred| and recall |pred ∧ gt| / |gt|, counted over all (vertex, joint) pairs;
    ``L1 = Σ_v Σ_j |w − q| / V``. Only vertices whose ground-truth row sums to 1 (within 1e-2) are
    scored, as in Puppeteer (rows of unskinned or broken vertices would distort every number).
    Precision is 0 when nothing is predicted active.

    Args:
        pred_w: (V, J) predicted weights.
        gt_w: (V, J) ground-truth weights.
        threshold: activity threshold.
        prune: optional Puppeteer post-filter: predicted weights below ``prune · rowmax`` are zeroed,
            then rows renormalized (Puppeteer uses 0.15). ``None`` scores the raw prediction.

    Returns:
        ``{"precision", "recall", "l1"}`` as floats.

    Raises:
        RigError: for mismatched shapes, non-finite values, or no valid ground-truth row.
    """
    w, q = _scored_rows(pred_w, gt_w)
    if prune is not None:  # per row, so pruning before or after picking the scored rows is the same
        w = np.where(w < prune * w.max(axis=1, keepdims=True), 0.0, w)
        w = w / (w.sum(axis=1, keepdims=True) + 1e-10)
    pa, ga = w > threshold, q > threshold
    hit = float(np.count_nonzero(pa & ga))
    n_pred, n_gt = int(np.count_nonzero(pa)), int(np.count_nonzero(ga))
    return {
        "precision": hit / n_pred if n_pred else 0.0,
        "recall": hit / n_gt if n_gt else 0.0,
        "l1": float(np.abs(w - q).sum() / len(w)),
    }


def strongest_joint_agreement(pred_w: np.ndarray, gt_w: np.ndarray) -> float:
    """Share of a mesh's vertices whose strongest predicted joint is the ground truth's (the rows `skinning_prl`
    scores). A temperature or level matching never changes it; only a prediction that moves a boundary does.

    Args:
        pred_w: (V, J) predicted weights.
        gt_w: (V, J) ground-truth weights.

    Returns:
        A fraction in [0, 1] (ties go to the lower joint index, as ``argmax``).

    Raises:
        RigError: for mismatched shapes, non-finite values, or no valid ground-truth row.
    """
    w, q = _scored_rows(pred_w, gt_w)
    return float((w.argmax(1) == q.argmax(1)).mean())


# ----------------------------------------------------------------------------- aggregation


def aggregate(results: Sequence[dict[str, float] | None]) -> dict[str, float]:
    """Mean of per-mesh metric dicts, with failures counted rather than dropped.

    A ``None`` entry (the method produced nothing) or a dict with a non-finite value is a failure;
    it is left out of the means and counted in ``"failures"``.

    Args:
        results: one dict (or None) per mesh, all dicts with the same keys.

    Returns:
        ``{key: mean, …, "n": valid meshes, "failures": failed meshes}``; the means are NaN when no
        mesh is valid (keys taken from any dict present).
    """
    valid: list[dict[str, float]] = []
    failures = 0
    keys: list[str] = []
    for r in results:
        if r is None:
            failures += 1
            continue
        for k in r:
            if k not in keys:
                keys.append(k)
        if all(math.isfinite(float(v)) for v in r.values()):
            valid.append(r)
        else:
            failures += 1
    out: dict[str, float] = {}
    for k in keys:
        vals = [float(r[k]) for r in valid if k in r]
        out[k] = float(np.mean(vals)) if vals else float("nan")
    out["n"] = len(valid)
    out["failures"] = failures
    return out


# ----------------------------------------------------------------------------- controllability


def normalized_entropy(weights: np.ndarray) -> np.ndarray:
    """Per-vertex entropy of skinning weights, normalized to [0, 1].

    ``H_v = −Σ_j q_vj log(q_vj + 1e-12) / log J``; rows are expected to sum to 1 (negatives are
    clipped to 0). With a single joint the entropy is 0.

    Args:
        weights: (V, J) weights.

    Returns:
        (V,) float64 entropies.
    """
    q = np.clip(np.asarray(weights, dtype=np.float64), 0.0, None)
    if q.ndim != 2:
        raise RigError(f"weights must be a (vertices, joints) matrix; got shape {q.shape}.")
    J = q.shape[1]
    if J <= 1:
        return np.zeros(q.shape[0])
    return -(q * np.log(q + ENTROPY_EPS)).sum(axis=1) / math.log(J)


def prompt_following(
    pred: Skeleton,
    variants: Sequence[Skeleton],
    target: int,
    *,
    mesh_bounds: np.ndarray | None = None,
) -> bool:
    """Whether a prediction is nearer (CD-J2J) the prompted skeleton variant than every other one.

    Args:
        pred: skeleton generated with the prompt of ``variants[target]``.
        variants: the ground-truth skeleton variants of one mesh (at least 2).
        target: index of the prompted variant.
        mesh_bounds: passed to `skeleton_cd`.

    Returns:
        True when CD-J2J to the target is strictly below CD-J2J to each other variant.
    """
    if len(variants) < 2:
        raise RigError(f"prompt_following needs at least 2 skeleton variants; got {len(variants)}.")
    if not 0 <= target < len(variants):
        raise RigError(f"target must index the variants (0..{len(variants) - 1}); got {target}.")
    d = [skeleton_cd(pred, v, mesh_bounds=mesh_bounds)["j2j"] for v in variants]
    return all(d[target] < d[i] for i in range(len(d)) if i != target)


def edit_locality(w_before: np.ndarray, w_after: np.ndarray, region_mask: np.ndarray) -> dict[str, float]:
    """How much a rigidity edit changes the weights inside the repainted region versus outside it.

    Args:
        w_before: (V, J) weights before the edit.
        w_after: (V, J) weights after the edit.
        region_mask: (V,) bool, True for the repainted vertices (must not be empty).

    Returns:
        ``entropy_before`` / ``entropy_after`` (mean normalized entropy inside the region),
        ``entropy_drop`` ((before − after) / before, 0 when before is 0), ``l1_inside`` /
        ``l1_outside`` (mean per-vertex Σ_j |after − before|; outside is 0 when the region is the
        whole mesh) and ``outside_inside_ratio`` (l1_outside / l1_inside, guarded by 1e-12; low
        means local).
    """
    a, b = _weights(w_before, "w_before"), _weights(w_after, "w_after")
    if a.shape != b.shape:
        raise RigError(f"w_before and w_after must have the same shape; got {a.shape} and {b.shape}.")
    m = np.asarray(region_mask)
    if m.shape != (a.shape[0],) or m.dtype != bool:
        raise RigError(f"region_mask must be a bool array of shape ({a.shape[0]},); got {m.dtype} {m.shape}.")
    if not m.any():
        raise RigError("region_mask selects no vertex; edit locality needs a non-empty repainted region.")
    h0 = float(normalized_entropy(a[m]).mean())
    h1 = float(normalized_entropy(b[m]).mean())
    change = np.abs(b - a).sum(axis=1)
    inside = float(change[m].mean())
    outside = float(change[~m].mean()) if (~m).any() else 0.0
    return {
        "entropy_before": h0,
        "entropy_after": h1,
        "entropy_drop": (h0 - h1) / h0 if h0 > 0 else 0.0,
        "l1_inside": inside,
        "l1_outside": outside,
        "outside_inside_ratio": outside / max(inside, 1e-12),
    }
