"""Choosing the view a person draws in: `select_view` scores the canonical views, `choose_view` names one.

This sits above rendering (it renders each candidate's depth) and below the app and the command line,
which both call `choose_view`, so a view name alone reproduces the canvas a drawing was made on.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import trimesh

from .render import render_buffers
from .skeleton import Skeleton
from .view import View

# People draw on a larger canvas than the models' prompts (224 px); the same camera at 512 px keeps
# strokes precise and the rendering sharp in the browser, and the drawing readers scale back down.
CANVAS_SIZE = 512
# Small tie-breaking preference of `select_view` for the views a person expects (front first).
VIEW_PRIOR: dict[str, float] = {
    "front": 0.05,
    "front_left": 0.04,
    "front_right": 0.04,
    "left": 0.03,
    "right": 0.03,
    "back": 0.01,
    "back_left": 0.01,
    "back_right": 0.01,
    "top": 0.0,
}


def select_view(
    mesh, skeleton=None, *, size: int = 224, score_size: int = 128, fit: bool = True
) -> tuple[View, dict[str, dict[str, float]]]:
    """Pick the canonical view that shows the rig most clearly (the paper uses a VLM; this is a heuristic).

    Every candidate is scored on an unfitted view (fixed extent, so spreads compare in mesh units)::

        score = 1.0 * visible + 1.0 * spread + 0.5 * separation + 0.5 * (1 - occlusion) + prior

    - ``visible``: fraction of joints visible by the interior depth rule of `View.project`.
    - ``spread``: ``sqrt(l1 * l2)`` of the 2-D covariance of the projected joints (of the silhouette's pixels
      when there is no skeleton), divided by the largest over candidates (so 1 for the widest view).
    - ``separation``: fraction of joints whose nearest other projected joint is at least 3 % of the image
      away (bones that collapse onto each other, like both arms in a side view, score low).
    - ``occlusion``: fraction of the camera-facing surface hidden by other parts: ``1 - silhouette pixels /
      projected pixel area of all camera-facing faces`` (0 for a convex shape; deterministic, no sampling).
    - ``prior``: `VIEW_PRIOR`, a small tie-break towards front, 3/4 and side views.

    Without a skeleton the joint terms are left out.

    Args:
        mesh: a trimesh in the model frame.
        skeleton: optional `viprig.Skeleton`.
        size: image size of the returned view.
        score_size: resolution of the depth buffers used for scoring.
        fit: zoom the returned view onto the mesh (and joints).

    Returns:
        The best `View` and ``{name: {term: value, ..., "score": total}}`` for every candidate.
    """
    V, F = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces)
    joints = None if skeleton is None else np.asarray(skeleton.joints, np.float64)
    raw: dict[str, dict[str, float]] = {}
    spreads: dict[str, float] = {}
    for name in View.CANONICAL:
        view = View.canonical(name, size=score_size)
        buf = render_buffers(mesh, view, color=False)
        tri = view.project_pixels(V)[0][F]
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # < 0 for camera-facing faces (image v points down)
        facing_px = float(-area[area < 0].sum() / 2)
        occl = float(np.clip(1.0 - buf.mask.sum() / max(facing_px, 1e-9), 0.0, 1.0))
        terms = {"occlusion": occl}
        if joints is not None:
            uv, _, vis_j = view.project(joints, buf)
            terms["visible"] = float(vis_j.mean())
            terms["separation"] = _separation(uv, 0.03 * score_size)
            spreads[name] = _spread(uv)
        else:
            rows, cols = np.nonzero(buf.mask)  # the silhouette: deterministic, and in comparable pixel units
            spreads[name] = _spread(np.stack([cols, rows], 1).astype(np.float64))
        raw[name] = terms
    top = max(max(spreads.values()), 1e-12)
    for name, terms in raw.items():
        terms["spread"] = spreads[name] / top
        s = terms["spread"] + 0.5 * (1 - terms["occlusion"]) + VIEW_PRIOR[name]
        if joints is not None:
            s += terms["visible"] + 0.5 * terms["separation"]
        terms["score"] = float(s)
    best = max(raw, key=lambda n: raw[n]["score"])
    view = View.canonical(best, size=size)
    if fit:
        keep = np.asarray(mesh.vertices) if joints is None else np.concatenate([mesh.vertices, joints])
        view = view.fitted(keep)
    return view, raw


def _spread(uv: np.ndarray) -> float:
    """Geometric mean of the principal variances of 2-D points (an area-like size, 0 for < 3 points)."""
    if len(uv) < 3:
        return 0.0
    ev = np.linalg.eigvalsh(np.cov(uv.T))
    return float(np.sqrt(max(ev[0], 0.0) * max(ev[1], 0.0)))


def _separation(uv: np.ndarray, min_px: float) -> float:
    """Fraction of points whose nearest other point is at least ``min_px`` away."""
    if len(uv) < 2:
        return 1.0
    d = np.linalg.norm(uv[:, None] - uv[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return float((d.min(1) >= min_px).mean())


def choose_view(
    mesh: trimesh.Trimesh,
    name: str | None = None,
    *,
    rigger=None,
    skeleton: Skeleton | None = None,
    size: int | None = None,
):
    """The drawing view: a canonical one by name, or the automatic choice, framed on the mesh.

    The app and the command line both call this, so a view name alone reproduces the canvas a
    drawing was made on.

    Args:
        mesh: the normalized mesh.
        name: one of ``View.CANONICAL``, or None / "auto" for the automatic view.
        rigger: a `viprig.Rigger` whose ``select_view`` makes the automatic choice (else the heuristic).
        skeleton: a skeleton the automatic choice scores views by (and keeps in frame).
        size: image size in pixels; default: the models' prompt size (what `View` and the rigger give).

    Returns:
        A `viprig.View`.
    """
    if name and name != "auto":
        # Framed on the mesh alone, so the name reproduces the canvas whatever the skeleton (CLI prompts).
        view = View.canonical(name).fitted(np.asarray(mesh.vertices))
    elif rigger is not None:
        view = rigger.select_view(mesh, skeleton)
    else:
        view = select_view(mesh, skeleton)[0]
    return view if size is None else replace(view, size=size)
