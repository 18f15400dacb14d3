"""Reading a skeletal sketch as a graph, and lifting it into the mesh: the geometry-only sketch baseline.

A drawn skeleton prompt (red joint dots, green bone lines, `viprig.prompts.skeletal` palette) is parsed
into 2D joints and bones; each joint is then lifted to 3D at the middle of the first solid interval
under its pixel (halfway between the front and back surface depths). This needs no training, so it
is the floor the learned stage 1 must beat on prompt-following, and a usable fallback in the app.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh
from PIL import Image
from scipy import ndimage
from scipy.sparse.csgraph import minimum_spanning_tree

from .errors import RigError
from .models.sketch_guidance import SketchGuide
from .prompts.drawing import _as_array  # the drawing readers' validation: any image form, RigError otherwise
from .prompts.parsed import SkeletonSketch
from .prompts.skeletal import BONE_COLOR, JOINT_COLOR
from .render import RenderBuffers, render_buffers
from .skeleton import MAX_JOINTS, Skeleton
from .view import View

COLOR_TOLERANCE = 60  # max L∞ distance (0–255) from a palette colour for a pixel to count as a stroke
MIN_COVERAGE = 0.6  # share of a candidate bone's segment that must be covered by bone/joint ink
SPLIT_BIAS = 0.0  # added to a blob's area ratio before rounding it to a dot count
MAX_SPLIT = 12  # most dots one blob is read as
MIN_ELONGATION = 1.25  # a blob rounder than this is one dot (two touching dots already give about 1.4)


def parse_sketch(image: Image.Image | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Find joints (red dots) and bones (green lines) in a skeleton prompt image.

    Args:
        image: RGB image of the prompt (strokes over a rendering, or strokes on white).

    Returns:
        ``uv`` (N, 2) float pixel centres of the joint dots and ``edges`` (N-1, 2) int index pairs forming
        a spanning tree (bones supported by ink first, then the shortest links joining the pieces).

    Raises:
        RigError: when no joint dot is found.
    """
    rgb = _as_array(image, "skeleton sketch")[..., :3].astype(np.int16)
    joint_ink = np.abs(rgb - np.array(JOINT_COLOR)).max(-1) <= COLOR_TOLERANCE
    bone_ink = np.abs(rgb - np.array(BONE_COLOR)).max(-1) <= COLOR_TOLERANCE
    labels, n = ndimage.label(joint_ink, structure=np.ones((3, 3)))
    if n == 0:
        raise RigError("No joints found in the skeleton sketch: draw joints as red dots connected by green lines.")
    sizes = ndimage.sum(joint_ink, labels, index=np.arange(1, n + 1))
    keep = np.flatnonzero(sizes >= 2) + 1  # single stray pixels are resampling noise, not dots
    if len(keep) == 0:
        keep = np.arange(1, n + 1)
    if len(keep) > MAX_JOINTS:  # refused before the O(N²) linking below, which would take minutes
        raise RigError(
            f"The skeleton sketch has {len(keep)} separate red dots; a skeleton has at most {MAX_JOINTS} joints. "
            "Draw one dot per joint (red is for joints only)."
        )
    uv = _dot_centres(labels, keep, sizes[keep - 1])
    N = len(uv)
    if N > MAX_JOINTS:
        raise RigError(
            f"The skeleton sketch reads as {N} joints (some red blobs look like several dots run together); a "
            f"skeleton has at most {MAX_JOINTS}. Draw smaller, separate dots."
        )
    if N == 1:
        return uv.astype(np.float32), np.zeros((0, 2), np.int64)
    ink = ndimage.binary_dilation(bone_ink | joint_ink, iterations=2)
    # Cost of linking two joints: short and ink-covered links are cheap, uncovered ones are a last resort.
    cost = np.zeros((N, N))
    H, W = ink.shape
    for a in range(N):
        for b in range(a + 1, N):
            length = float(np.linalg.norm(uv[a] - uv[b]))
            k = max(int(math.ceil(length)), 2)
            t = np.linspace(0, 1, k)[:, None]
            pts = uv[a] * (1 - t) + uv[b] * t
            ij = np.clip(pts.astype(np.int64), 0, [W - 1, H - 1])
            covered = ink[ij[:, 1], ij[:, 0]].mean()
            cost[a, b] = cost[b, a] = length * (1.0 if covered >= MIN_COVERAGE else 1e3) + 1e-6
    tree = minimum_spanning_tree(cost).tocoo()
    edges = np.stack([tree.row, tree.col], 1).astype(np.int64)
    return uv.astype(np.float32), edges


def _dot_centres(labels: np.ndarray, keep: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """(N, 2) pixel centres (u, v) of the joint dots; a blob of several dots drawn into each other gives several.

    Dense chains (fingers, a detailed spine) run their dots together. A blob's dot count is its area over
    a single dot's (the lower quartile of the blob areas, as most blobs are single dots), and its pixels
    are split into that many clusters along the blob (k-means from quantiles of its principal axis).
    """
    unit = max(float(np.percentile(sizes, 25)), 1.0)
    out = []
    for lab, size in zip(keep, sizes, strict=True):
        rc = np.argwhere(labels == lab).astype(np.float64) + 0.5  # (P, 2) row, col
        k = int(np.clip(np.rint(size / unit + SPLIT_BIAS), 1, min(MAX_SPLIT, len(rc))))
        if k > 1 and _elongation(rc) < MIN_ELONGATION:
            k = 1  # a round blob is one big dot, however large the hand drew it
        out.append(_kmeans_along(rc, k)[:, ::-1])
    return np.concatenate(out).astype(np.float64)


def _elongation(x: np.ndarray) -> float:
    """sqrt of the ratio of principal variances of pixel positions ``x`` (P, 2); 1 for a disc."""
    ev = np.linalg.eigvalsh(np.cov(x.T) + 1e-9 * np.eye(2))
    return float(np.sqrt(ev[1] / max(ev[0], 1e-9)))


def _kmeans_along(x: np.ndarray, k: int, iters: int = 10) -> np.ndarray:
    """(k, 2) centres of ``x`` (P, 2): k-means seeded at quantiles of the principal axis (deterministic)."""
    mean = x.mean(0)
    if k == 1:
        return mean[None]
    axis = np.linalg.svd(x - mean, full_matrices=False)[2][0]
    t = (x - mean) @ axis
    c = mean + np.quantile(t, (np.arange(k) + 0.5) / k)[:, None] * axis
    for _ in range(iters):
        assign = ((x[:, None] - c[None]) ** 2).sum(-1).argmin(1)
        c = np.stack([x[assign == j].mean(0) if (assign == j).any() else c[j] for j in range(k)])
    return c


def lift_sketch(
    mesh: trimesh.Trimesh,
    view: View,
    uv: np.ndarray,
    edges: np.ndarray,
    *,
    root: int | None = None,
    buffers: RenderBuffers | None = None,
) -> Skeleton:
    """Lift 2D joints into the mesh: each joint at the middle of the first solid interval under it.

    Joints drawn off the silhouette snap to the nearest silhouette pixel. The root is the joint of the
    tree's centre (smallest eccentricity) unless given.

    Args:
        mesh: the mesh in the model frame.
        view: the view the sketch was drawn over.
        uv: (N, 2) pixel coordinates at ``view.size``.
        edges: (N-1, 2) tree edges.
        root: optional root joint index.
        buffers: the view's `render_buffers`, when the caller has them already.

    Returns:
        A `Skeleton` in the model frame.
    """
    buffers = buffers if buffers is not None else render_buffers(mesh, view, color=False)
    fg = np.isfinite(buffers.depth)
    if not fg.any():
        raise RigError("The mesh is not visible in this view; pick another view.")
    S = view.size
    ij = np.clip(np.floor(uv).astype(np.int64), 0, S - 1)
    # nearest foreground pixel for every pixel (distance transform indices)
    _, (near_r, near_c) = ndimage.distance_transform_edt(~fg, return_indices=True)
    r, c = near_r[ij[:, 1], ij[:, 0]], near_c[ij[:, 1], ij[:, 0]]
    front, back = buffers.depth[r, c], buffers.back_depth[r, c]
    back = np.where(np.isfinite(back) & (back >= front), back, front)
    depth = (front + back) / 2
    pix = np.stack([c + 0.5, r + 0.5], 1)
    joints = unproject(view, pix, depth)
    N = len(uv)
    adj = [[] for _ in range(N)]
    for a, b in edges:
        adj[a].append(int(b))
        adj[b].append(int(a))
    if root is None:
        ecc = [max(_bfs(adj, s).values()) if N > 1 else 0 for s in range(N)]
        root = int(np.argmin(ecc))
    parents = np.full(N, -1, np.int64)
    order = _bfs(adj, root)
    if len(order) != N:
        raise RigError("The sketch's bones do not connect all joints; join every joint to the skeleton.")
    seen, stack = {root}, [root]
    while stack:
        u = stack.pop()
        for v in adj[u]:
            if v not in seen:
                seen.add(v)
                parents[v] = u
                stack.append(v)
    return Skeleton(joints, parents)


def sketch_skeleton(
    mesh: trimesh.Trimesh, sketch, view: View | None = None, *, buffers: RenderBuffers | None = None
) -> Skeleton:
    """Lift a drawn skeleton into the mesh: a skeleton that follows the drawing with no learned model.

    Args:
        mesh: the mesh in the model frame.
        sketch: a `viprig.prompts.SkeletonSketch`, or a skeleton prompt image (read here, in ``view``).
        view: the view a prompt image was drawn in (a `SkeletonSketch` carries its own).
        buffers: the view's `render_buffers`, when the caller has them already.

    Returns:
        A `Skeleton` in the model frame, joints in the drawing's order.
    """
    sketch = _as_sketch(sketch, view)
    return lift_sketch(mesh, sketch.view, sketch.joints, sketch.bones, buffers=buffers)


def lifted_drawing(
    mesh: trimesh.Trimesh, sketch, view: View | None = None, *, buffers: RenderBuffers | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The drawn joints lifted into the mesh, with what decoding reads of them: the input of a `SketchGuide`
    (``SketchGuide(*drawing, **options)``) and of a generator's learned pointer (``PointerState(*drawing)``).

    Args:
        mesh, sketch, view, buffers: as for `sketch_skeleton`, which lifts the joints.

    Returns:
        ``(joints (N, 3) in drawing order, bones (N - 1, 2), view rays (N, 3) through the joints)``.
    """
    sketch = _as_sketch(sketch, view)
    joints = np.asarray(sketch_skeleton(mesh, sketch, buffers=buffers).joints, np.float64)
    return joints, sketch.bones, view_rays(sketch.view, joints)


def sketch_guide(
    mesh: trimesh.Trimesh, sketch, view: View | None = None, *, buffers: RenderBuffers | None = None, **options
) -> SketchGuide:
    """The drawn joints, lifted into the mesh, as a `SketchGuide` for sketch-guided decoding.

    Args:
        mesh, sketch, view, buffers: as for `lifted_drawing`.
        **options: `SketchGuide` keywords (``sigma_uv``, ``sigma_depth``, ``eps``, …).

    Returns:
        A fresh guide for one decoding run.
    """
    return SketchGuide(*lifted_drawing(mesh, sketch, view, buffers=buffers), **options)


def _as_sketch(sketch, view: View | None) -> SkeletonSketch:
    if isinstance(sketch, SkeletonSketch):
        return sketch
    if view is None:
        raise RigError("A skeleton prompt image needs the view it was drawn in (view=...).")
    # A prompt image (`viprig.skeleton_prompt`, or one a reader made): parsed as it is, in its exact colours.
    image = sketch if isinstance(sketch, Image.Image) else Image.fromarray(_as_array(sketch, "skeleton sketch"))
    if image.size != (view.size, view.size):
        image = image.resize((view.size, view.size), Image.NEAREST)
    joints, bones = parse_sketch(image)
    return SkeletonSketch(image=image.convert("RGB"), joints=joints, bones=bones, view=view)


def view_rays(view: View, points: np.ndarray) -> np.ndarray:
    """(N, 3) unit directions from the camera through ``points`` (N, 3) in the model frame."""
    if view.projection == "orthographic":
        return np.broadcast_to(-view.rotation[2], np.shape(points)).copy()  # the camera looks down its −z
    d = np.asarray(points, np.float64) - view.eye
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def unproject(view: View, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Inverse of ``view.project``: pixels (N, 2) at view depths (N,) → mesh-frame points (N, 3)."""
    uv = np.asarray(uv, np.float64)
    x = uv[:, 0] / view.size * 2 - 1
    y = 1 - uv[:, 1] / view.size * 2
    if view.projection == "orthographic":
        cx, cy = x * view.extent, y * view.extent
    else:
        t = math.tan(math.radians(view.fov_deg) / 2)
        cx, cy = x * depth * t, y * depth * t
    cam = np.stack([cx, cy, -np.asarray(depth, np.float64)], 1)
    return (cam @ view.rotation + view.eye).astype(np.float32)


def _bfs(adj: list[list[int]], start: int) -> dict[int, int]:
    dist, frontier = {start: 0}, [start]
    while frontier:
        nxt = []
        for u in frontier:
            for v in adj[u]:
                if v not in dist:
                    dist[v] = dist[u] + 1
                    nxt.append(v)
        frontier = nxt
    return dist
