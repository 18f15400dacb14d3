"""Where the points and joints of a rig sit in a prompt's view: the positions a ``spatial`` skinning model reads.

The rigidity prompt is a painting over one view; a spatial model (`viprig.models.adapters`) needs each
vertex's and joint's ``(u, v, visible)`` in that view to tell which paint belongs to whom.
"""

from __future__ import annotations

import numpy as np

from ..render import render_buffers


def prompt_positions(mesh, skeleton, view, buffers=None) -> tuple[np.ndarray, np.ndarray]:
    """Where each vertex and joint sits in the prompt view: ``(u, v, visible)`` rows for a ``spatial`` model.

    ``u, v`` are the projected pixel coordinates scaled to [-1, 1] (x right, y down, the image's
    row-major order). A vertex is visible when it is a corner of a face that covers some pixel (the
    vertices a rigidity painting can reach, as in `viprig.prompts.lift_rigidity`); a joint by the
    interior depth rule of `View.project`.

    Args:
        mesh: the trimesh; skeleton: a `viprig.Skeleton` (or None for no joints); view: the `View`.
        buffers: `render_buffers(mesh, view)` when the caller has them (only depth and face ids are read).

    Returns:
        ``(vertex_pos (V, 3), joint_pos (J, 3))`` float32.
    """
    if buffers is None:
        buffers = render_buffers(mesh, view, color=False)
    verts = np.asarray(mesh.vertices, np.float64)
    uv, _ = view.project_pixels(verts)
    seen = buffers.visible_vertices(mesh.faces, len(verts))
    vpos = _rows(uv, seen, view.size)
    if skeleton is None:
        return vpos, np.zeros((0, 3), np.float32)
    juv, _, jvis = view.project(np.asarray(skeleton.joints, np.float64), buffers)
    jpos = _rows(juv, jvis, view.size)
    return vpos, jpos


def view_positions(view, points: np.ndarray) -> np.ndarray:
    """``(u, v, visible)`` rows of arbitrary points (joints being generated) in a view, as a spatial model reads them.

    ``u, v`` as in `prompt_positions`; visible means in front of the camera and inside the image (a sketch
    shows joints whether or not the surface hides them, so there is no depth test).

    Args:
        view: the `View`; points: (N, 3) in the model frame.

    Returns:
        (N, 3) float32.
    """
    uv, _, vis = view.project(np.asarray(points, np.float64).reshape(-1, 3))
    return _rows(uv, vis, view.size)


def anchor_positions(view, tokens) -> np.ndarray:
    """``(u, v, visible)`` of each token's anchor (`viprig.tokenizer.AnchorTracker`) in a view; zeros before any.

    The teacher-forcing counterpart of what a spatial skeleton generator computes while it decodes.

    Args:
        view: the prompt's `View`; tokens: a token sequence ``[BOS, …]``.

    Returns:
        (T, 3) float32.
    """
    from ..tokenizer import anchor_points

    points, known = anchor_points(tokens)
    pos = view_positions(view, points)
    pos[~known] = 0.0
    return pos


def with_pixels(pos: np.ndarray, image) -> np.ndarray:
    """``(u, v, visible)`` rows extended with the prompt's colour under each visible one: ``(u, v, visible, r, g, b)``.

    What a ``pixel_read`` skinning model reads (`viprig.models.skinning_predictor`): the painting right at
    a point, next to the tokens that summarize the whole image. Hidden points get black.

    Args:
        pos: (N, 3) rows from `prompt_positions` (or `view_positions`); image: the prompt as a PIL image,
            an (S, S, 3) uint8 array or a (3, S, S) float tensor in [0, 1], at the view's size.

    Returns:
        (N, 6) float32.
    """
    if hasattr(image, "convert"):
        arr = np.asarray(image.convert("RGB"), np.float32) / 255.0
    elif hasattr(image, "permute"):  # a (3, S, S) torch tensor, as the training cache holds them
        arr = image.detach().permute(1, 2, 0).float().cpu().numpy()
    else:
        arr = np.asarray(image, np.float32)[..., :3] / 255.0
    H, W = arr.shape[:2]
    pos = np.asarray(pos, np.float32)
    x = np.clip(np.floor((pos[:, 0] + 1) / 2 * W), 0, W - 1).astype(np.int64)
    y = np.clip(np.floor((pos[:, 1] + 1) / 2 * H), 0, H - 1).astype(np.int64)
    rgb = arr[y, x] * (pos[:, 2:3] > 0)
    return np.concatenate([pos, rgb], 1).astype(np.float32)


def _rows(uv: np.ndarray, visible: np.ndarray, size: int) -> np.ndarray:
    """Pixel coordinates (N, 2) and flags (N,) → ``(u, v, visible)`` rows, u and v scaled to [-1, 1]."""
    return np.concatenate([uv / size * 2 - 1, visible[:, None]], 1).astype(np.float32)
