"""Training prompts of the skinning adapters: perturbed ground-truth rigidity maps and local rigid repaints.

A repaint is what a user's "make this rigid" edit asks for: one region of the visible surface painted
rigid, with the target rows of that region made one-hot (`sharpen_rows`); training on them teaches the
adapters that a local edit has a local effect (beyond the paper, issue #6).
"""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image

from .common import image_tensor


def default_rigidity_prompts(
    sample, view, seeds: list[int], repaint_seeds: list[int]
) -> tuple[torch.Tensor, np.ndarray]:
    """The training prompts of one sample over ``view``.

    One perturbed GT rigidity map per ``seeds`` entry, then one local rigid repaint per ``repaint_seeds``
    entry (`local_rigid_repaint`).

    Returns:
        ``(images (P + R, 3, S, S) in [0, 1], regions (R, V) bool)``.
    """
    from ..prompts import rigidity_prompt
    from ..prompts.rigidity import paint_levels, pixel_levels_from_vertices, rigidity_levels
    from ..render import render_buffers

    buf = render_buffers(sample.mesh, view)
    images = [image_tensor(rigidity_prompt(sample.mesh, sample.weights, view, perturb=s, buffers=buf)) for s in seeds]
    levels = rigidity_levels(sample.weights)
    regions = []
    for s in repaint_seeds:
        region = local_rigid_repaint(sample.mesh, sample.weights, levels, buf, np.random.default_rng(s))
        new = levels.copy()
        new[region] = 0
        pix = pixel_levels_from_vertices(new, sample.mesh, view, buf)
        images.append(image_tensor(Image.fromarray(paint_levels(buf.color, pix))))
        regions.append(region)
    V = len(sample.mesh.vertices)
    return torch.stack(images), (np.stack(regions) if regions else np.zeros((0, V), bool))


def local_rigid_repaint(mesh, weights: np.ndarray, levels: np.ndarray, buffers, rng: np.random.Generator) -> np.ndarray:
    """A random region of visible, non-rigid vertices to repaint rigid: (V,) bool (may be empty).

    Around a random visible non-rigid vertex c: half the time every visible non-rigid vertex whose strongest
    joint is c's (the benchmark's edit), otherwise those within a random radius (0.1–0.5) of c whatever
    their joint.
    """
    verts = np.asarray(mesh.vertices)
    seen = buffers.visible_vertices(mesh.faces, len(verts))
    soft = seen & (levels > 0)
    if not soft.any():
        return soft
    c = int(rng.choice(np.nonzero(soft)[0]))
    w = np.asarray(weights)
    if rng.random() < 0.5:
        return soft & (w.argmax(1) == w[c].argmax())
    return soft & (np.linalg.norm(verts - verts[c], axis=1) < rng.uniform(0.1, 0.5))


def sharpen_rows(target: torch.Tensor, rows: torch.Tensor, at: torch.Tensor | None = None) -> torch.Tensor:
    """The target of a rigid repaint: ``rows`` (N,) bool of ``target`` (N, J) become one-hot.

    Args:
        target: (N, J) weights; rows: (N,) bool, the repainted points.
        at: (N,) joint index each row becomes one-hot at (default: the row's own argmax).

    Returns:
        (N, J) target (a copy when anything changes).
    """
    if not bool(rows.any()):
        return target
    out = target.clone()
    idx = (out[rows].argmax(1) if at is None else at[rows].to(torch.long))[:, None]
    hot = torch.zeros_like(out[rows]).scatter_(1, idx, 1.0)
    out[rows] = hot
    return out
