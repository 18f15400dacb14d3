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
    uv, _ = view._project_raw(verts)
    seen = buffers.visible_vertices(mesh.faces, len(verts))
    vpos = np.concatenate([uv / view.size * 2 - 1, seen[:, None]], 1).astype(np.float32)
    if skeleton is None:
        return vpos, np.zeros((0, 3), np.float32)
    juv, _, jvis = view.project(np.asarray(skeleton.joints, np.float64), buffers)
    jpos = np.concatenate([juv / view.size * 2 - 1, jvis[:, None]], 1).astype(np.float32)
    return vpos, jpos
