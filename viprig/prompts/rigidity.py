"""Rigidity prompts: normalized weight entropy in three levels, painted red / yellow / blue on the surface.

The same mapping serves ground-truth weights (training and benchmark prompts) and predicted weights (the
map a user edits in the next round), so both directions speak one language.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

from ..errors import RigError
from ..render import RenderBuffers, render_buffers
from ..view import View

RIGID, TRANSITIONAL, FLEXIBLE = 0, 1, 2
RIGIDITY_COLORS = {RIGID: (255, 0, 0), TRANSITIONAL: (255, 210, 0), FLEXIBLE: (0, 0, 255)}  # the app's brushes
RIGIDITY_NAMES = {RIGID: "rigid", TRANSITIONAL: "transitional", FLEXIBLE: "flexible"}
# Normalized-entropy cut points. One-hot rows give 0; with J = 20 joints a 95/5 split gives 0.07 and an even
# two-joint blend 0.23, so: below 0.05 ~ one joint owns the point, above 0.20 ~ a real blend.
DEFAULT_THRESHOLDS = (0.05, 0.20)
EPS = 1e-8
SHADE_FLOOR = 0.25  # painted colour = palette * (SHADE_FLOOR + (1 - SHADE_FLOOR) * grey): the shape still reads


def rigidity_entropy(weights: np.ndarray, eps: float = EPS) -> np.ndarray:
    """Normalized Shannon entropy per vertex, ``H_i = -1/log J * sum_j q_ij log(q_ij + eps)`` (paper eq. 13).

    Args:
        weights: (V, J) non-negative weights; rows are renormalized to sum to 1.

    Returns:
        (V,) float32 in [0, 1]; all zeros when J = 1.

    Raises:
        RigError: for a wrong shape, negative or non-finite weights, or an all-zero row.
    """
    q = np.asarray(weights, np.float64)
    if q.ndim != 2 or q.shape[1] < 1 or q.shape[0] < 1:
        raise RigError(f"Weights must have shape (V, J); got {q.shape}.")
    if not np.isfinite(q).all() or (q < 0).any():
        raise RigError("Weights must be finite and non-negative.")
    s = q.sum(1, keepdims=True)
    if (s <= 0).any():
        raise RigError("Every vertex needs some weight; found rows that sum to 0.")
    J = q.shape[1]
    if J == 1:
        return np.zeros(len(q), np.float32)
    q = q / s
    h = -(q * np.log(q + eps)).sum(1) / np.log(J)
    return np.clip(h, 0.0, 1.0).astype(np.float32)


def rigidity_levels(weights: np.ndarray, thresholds: tuple[float, float] = DEFAULT_THRESHOLDS) -> np.ndarray:
    """Three rigidity levels from the normalized entropy.

    Args:
        weights: (V, J) skinning weights.
        thresholds: ``(t1, t2)``: ``H < t1`` rigid, ``t1 <= H < t2`` transitional, ``H >= t2`` flexible.

    Returns:
        (V,) int8 in {0 rigid, 1 transitional, 2 flexible}.
    """
    t1, t2 = (float(t) for t in thresholds)
    if not 0.0 <= t1 <= t2 <= 1.0:
        raise RigError(f"Rigidity thresholds must satisfy 0 <= t1 <= t2 <= 1; got {thresholds}.")
    h = rigidity_entropy(weights)
    return np.where(h < t1, RIGID, np.where(h < t2, TRANSITIONAL, FLEXIBLE)).astype(np.int8)


@dataclass(frozen=True)
class RigidityPerturbation:
    """Conservative changes that keep point-to-level correspondence (the paper's wording), per ``seed``.

    Args:
        seed: seed of the ``np.random.default_rng``.
        threshold_jitter: uniform change of each threshold (then re-ordered).
        boundary_px: region boundaries move by up to this many pixels (one level grows into its neighbours).
        color_jitter: per-channel change of each palette colour.
    """

    seed: int = 0
    threshold_jitter: float = 0.02
    boundary_px: int = 1
    color_jitter: int = 12


def rigidity_prompt(
    mesh,
    weights: np.ndarray,
    view: View,
    perturb: None | int | RigidityPerturbation = None,
    *,
    thresholds: tuple[float, float] = DEFAULT_THRESHOLDS,
    buffers: RenderBuffers | None = None,
) -> Image.Image:
    """The rendering with its visible surface painted by rigidity level (red / yellow / blue).

    Args:
        mesh: the trimesh the weights belong to (one row per vertex).
        weights: (V, J) ground-truth or predicted weights.
        view: the camera.
        perturb: None, an int seed or a `RigidityPerturbation`.
        thresholds: entropy cut points (`rigidity_levels`).
        buffers: `render_buffers(mesh, view)` if the caller has them.

    Returns:
        ``PIL.Image`` RGB of ``view.size``.
    """
    w = np.asarray(weights)
    if w.ndim != 2 or w.shape[0] != len(mesh.vertices):
        raise RigError(f"Weights have shape {w.shape}; expected ({len(mesh.vertices)}, J), one row per vertex.")
    p = RigidityPerturbation(seed=int(perturb)) if isinstance(perturb, (int, np.integer)) else perturb
    rng = None if p is None else np.random.default_rng(p.seed)
    if rng is not None:
        t = np.sort(np.clip(np.asarray(thresholds) + rng.uniform(-1, 1, 2) * p.threshold_jitter, 0, 1))
        thresholds = (float(t[0]), float(t[1]))
    levels = rigidity_levels(w, thresholds)
    if buffers is None or buffers.color is None:
        buffers = render_buffers(mesh, view)
    pix = pixel_levels_from_vertices(levels, mesh, view, buffers)
    colors = RIGIDITY_COLORS
    if rng is not None:
        pix = _shift_boundaries(pix, int(rng.integers(0, p.boundary_px + 1)), rng)
        colors = {
            k: tuple(np.clip(np.asarray(c) + rng.integers(-p.color_jitter, p.color_jitter + 1, 3), 0, 255))
            for k, c in RIGIDITY_COLORS.items()
        }
    return Image.fromarray(paint_levels(buffers.color, pix, colors))


def pixel_levels_from_vertices(levels: np.ndarray, mesh, view: View, buffers: RenderBuffers) -> np.ndarray:
    """(H, W) int8 level per pixel (-1 background): the level of the visible face's nearest vertex.

    Nearest-vertex (not per-face majority) keeps region boundaries where the vertices put them, and makes
    `viprig.prompts.lift_rigidity` its exact inverse on well-resolved vertices.
    """
    fid = buffers.face_id
    out = np.full(fid.shape, -1, np.int8)
    rows, cols = np.nonzero(fid >= 0)
    if len(rows) == 0:
        return out
    out[rows, cols] = np.asarray(levels, np.int8)[nearest_vertex(rows, cols, fid, mesh, view)]
    return out


def nearest_vertex(rows: np.ndarray, cols: np.ndarray, fid: np.ndarray, mesh, view: View) -> np.ndarray:
    """Index of the projected vertex of each pixel's face closest to the pixel centre."""
    faces = np.asarray(mesh.faces)[fid[rows, cols]]  # (P, 3)
    uv, _ = view.project_pixels(np.asarray(mesh.vertices))
    centre = np.stack([cols + 0.5, rows + 0.5], axis=1)
    d = ((uv[faces] - centre[:, None]) ** 2).sum(-1)
    return faces[np.arange(len(faces)), d.argmin(1)]


def paint_levels(color: np.ndarray, pix: np.ndarray, colors: dict | None = None) -> np.ndarray:
    """Paint levels over a rendering, modulated by its grey shading; pixels with level -1 stay as they are.

    Args:
        color: (H, W, 3) uint8 rendering.
        pix: (H, W) int levels, -1 = leave.
        colors: level -> RGB (default `RIGIDITY_COLORS`).

    Returns:
        (H, W, 3) uint8.
    """
    colors = colors or RIGIDITY_COLORS
    out = np.array(color, np.uint8, copy=True)
    grey = np.asarray(color, np.float32).mean(-1, keepdims=True) / 255.0
    shade = SHADE_FLOOR + (1.0 - SHADE_FLOOR) * grey
    for level, rgb in colors.items():
        m = pix == level
        out[m] = np.clip(np.asarray(rgb, np.float32) * shade[m], 0, 255).astype(np.uint8)
    return out


def _shift_boundaries(pix: np.ndarray, px: int, rng: np.random.Generator) -> np.ndarray:
    """Grow one randomly chosen level by ``px`` pixels into neighbouring painted pixels."""
    if px <= 0:
        return pix
    level = int(rng.integers(0, 3))
    grown = pix == level
    for _ in range(px):
        g = grown.copy()
        g[1:] |= grown[:-1]
        g[:-1] |= grown[1:]
        g[:, 1:] |= grown[:, :-1]
        g[:, :-1] |= grown[:, 1:]
        grown = g
    out = pix.copy()
    out[grown & (pix >= 0)] = level
    return out
