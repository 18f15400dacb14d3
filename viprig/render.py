"""Rendering for prompts: a shaded image (pyrender, headless EGL) and exact per-pixel buffers (numpy).

The shaded colour comes from pyrender. Depth, back depth and face ids come from a small numpy z-buffer
rasterizer that uses exactly `View.project`, because pyrender resolves 4x MSAA (face-id colours blend at
triangle edges) and linearizes orthographic depth with the perspective formula. Pixel centres are sampled
(as OpenGL does), so both agree to well under a pixel.

EGL contexts are bound to a thread and not safe to share (DESIGN §9). Creating a context, compiling and
JIT-ing its shaders (Mesa llvmpipe) and deleting it (pyrender's `delete` runs a full `gc.collect`) cost
several times the draw itself, so one `OffscreenRenderer` per process is kept: every use takes the
process-wide `RENDER_LOCK`, makes the context current in the calling thread, renders, frees the mesh's
OpenGL buffers and releases the context again (`eglMakeCurrent(..., EGL_NO_CONTEXT)`), so any thread may
take it next. A forked child never touches its parent's context (it makes its own). On a platform whose
context cannot be released (not EGL) a renderer is created and deleted per call, as before.
`render_many` also shares one set-up over a batch of views.
"""

from __future__ import annotations

import atexit
import os
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image

from .errors import RigError
from .view import ZFAR, ZNEAR, View

RENDER_LOCK = threading.Lock()
MESH_COLOR = (0.72, 0.72, 0.74)  # light grey albedo: the palette colours stand out, never reaches pure white
BACKGROUND = (255, 255, 255)
_CHUNK = 2_000_000  # pixel candidates per rasterizer pass


@dataclass(frozen=True, eq=False)
class RenderBuffers:
    """Per-pixel buffers of one view (row 0 at the top).

    Attributes:
        color: (H, W, 3) uint8 shaded rendering (None when rendered with ``color=False``).
        depth: (H, W) float32 front-surface depth along the view axis; inf on background.
        face_id: (H, W) int32 index of the visible face; -1 on background.
        back_depth: (H, W) float32 depth of the first back-facing surface (reversed culling); inf where none.
    """

    color: np.ndarray | None
    depth: np.ndarray
    face_id: np.ndarray
    back_depth: np.ndarray

    def visible_vertices(self, faces: np.ndarray, num_vertices: int) -> np.ndarray:
        """(V,) bool: the corners of every face that covers some pixel (what a painting over the view reaches)."""
        seen = np.zeros(num_vertices, bool)
        seen[np.asarray(faces)[np.unique(self.face_id[self.face_id >= 0])].ravel()] = True
        return seen

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool foreground."""
        return self.face_id >= 0


def render(mesh, view: View) -> Image.Image:
    """Shaded RGB rendering of ``mesh`` from ``view`` (white background).

    Args:
        mesh: a ``trimesh.Trimesh`` in the model frame.
        view: the camera.

    Returns:
        ``PIL.Image`` RGB of ``view.size`` squared.
    """
    return Image.fromarray(render_many(mesh, [view])[0])


def render_buffers(mesh, view: View, *, color: bool = True) -> RenderBuffers:
    """Colour (optional), depth, face-id and back-depth buffers of one view.

    Args:
        mesh: a ``trimesh.Trimesh``.
        view: the camera.
        color: also make the shaded pyrender image (the other buffers need no OpenGL).

    Returns:
        A `RenderBuffers`.
    """
    return render_buffers_many(mesh, [view], color=color)[0]


def render_buffers_many(mesh, views: Sequence[View], *, color: bool = True) -> list[RenderBuffers]:
    """`render_buffers` for several views, sharing one OpenGL context for the colour images."""
    colors = render_many(mesh, views) if color else [None] * len(views)
    V, F = _arrays(mesh)
    out = []
    for view, col in zip(views, colors):
        uv, z = view.project_pixels(V)
        # One pass fills both buffers: camera-facing faces the front z-buffer, back faces the reversed one.
        (depth, fid), (back, _) = _rasterize(uv, z, F, view.size, (+1, -1), view.projection == "perspective")
        out.append(RenderBuffers(col, depth, fid, back))
    return out


def render_many(mesh, views: Sequence[View]) -> list[np.ndarray]:
    """Shaded renderings of one mesh from several views, one OpenGL context for the whole batch.

    Returns:
        A list of (S, S, 3) uint8 arrays, in the order of ``views``.
    """
    if not views:
        return []
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")  # must precede the first pyrender/OpenGL import
    import pyrender

    V, F = _arrays(mesh)
    size = views[0].size
    if any(v.size != size for v in views):
        raise RigError("render_many needs views of one image size; render other sizes in another call.")
    material = pyrender.MetallicRoughnessMaterial(
        baseColorFactor=[*MESH_COLOR, 1.0], metallicFactor=0.0, roughnessFactor=1.0, doubleSided=True
    )
    import trimesh

    tm = trimesh.Trimesh(V, F, process=False, validate=False)
    pm = pyrender.Mesh.from_trimesh(tm, material=material, smooth=_smooth_ok(tm))
    images = []
    with RENDER_LOCK:
        kept = os.environ.get("PYOPENGL_PLATFORM") == "egl"
        # Other platforms cannot release a context from a thread: one renderer per call there.
        renderer = _kept_renderer(pyrender, size) if kept else pyrender.OffscreenRenderer(size, size)
        try:
            scene = pyrender.Scene(bg_color=[1.0, 1.0, 1.0, 1.0], ambient_light=[0.28, 0.28, 0.28])
            scene.add(pm)
            cam_node = scene.add(_camera(pyrender, views[0]), pose=views[0].pose)
            # Key light from above-left of the camera, dim fill from the camera: shape reads, nothing saturates.
            key_node = scene.add(pyrender.DirectionalLight(intensity=2.2), pose=_key_light_pose(views[0]))
            fill_node = scene.add(pyrender.DirectionalLight(intensity=0.9), pose=views[0].pose)
            for view in views:
                # Move the nodes instead of re-adding them: pyrender then keeps its compiled shaders.
                cam_node.camera = _camera(pyrender, view)
                scene.set_pose(cam_node, view.pose)
                scene.set_pose(key_node, _key_light_pose(view))
                scene.set_pose(fill_node, view.pose)
                img, _ = renderer.render(scene)
                images.append(np.ascontiguousarray(img[..., :3]))
            if kept:
                _release(renderer)
        except BaseException:
            if kept:
                _drop_kept()  # a failed render may leave the context in any state: start clean next time
            raise
        finally:
            if not kept:
                renderer.delete()
    return images


_KEPT: dict = {}  # "renderer": the process's one kept OffscreenRenderer; guarded by RENDER_LOCK


def _kept_renderer(pyrender, size: int):
    """The kept `OffscreenRenderer` at ``size``, current in this thread (call under `RENDER_LOCK`)."""
    r = _KEPT.get("renderer")
    if r is not None:
        try:
            r._platform.make_current()
        except Exception:
            # Another renderer's `delete` terminated the shared EGL display (pyrender calls eglTerminate):
            # this context is gone, so forget it without touching it and make a new one.
            _forget(_KEPT.pop("renderer"))
            r = None
    if r is None:
        r = _KEPT["renderer"] = pyrender.OffscreenRenderer(size, size)
    r.viewport_width = r.viewport_height = size  # pyrender resizes its framebuffers on the next render
    return r


def _release(renderer) -> None:
    """Free the scene's OpenGL buffers and make the kept context not current in this thread."""
    from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglMakeCurrent

    inner = renderer._renderer
    for mesh in inner._meshes:
        for p in mesh.primitives:
            p.delete()
    inner._meshes = set()  # no reference to the caller's mesh outlives the call
    eglMakeCurrent(renderer._platform._egl_display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)


def _drop_kept() -> None:
    """Delete the kept renderer (call under `RENDER_LOCK`); the next render makes a new one."""
    r = _KEPT.pop("renderer", None)
    if r is not None:
        try:
            r.delete()
        except Exception:  # pragma: no cover - the context is unusable either way
            _forget(r)


def _forget(r) -> None:
    """Disarm a renderer whose context must not be touched: pyrender's ``__del__`` methods would delete it."""
    for obj, method in ((r, "delete"), (r._renderer, "delete"), (r._platform, "delete_context")):
        if obj is not None:
            setattr(obj, method, lambda: None)


def _after_fork_in_child() -> None:
    # The parent's context is not this process's to use or delete; the child makes its own when it renders.
    r = _KEPT.pop("renderer", None)
    if r is not None:
        _forget(r)


def _delete_at_exit() -> None:
    with RENDER_LOCK:
        _drop_kept()


os.register_at_fork(after_in_child=_after_fork_in_child)
atexit.register(_delete_at_exit)


def rasterize(
    uv: np.ndarray, depth: np.ndarray, faces: np.ndarray, size: int, *, cull: int = 0, perspective: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer triangles given projected vertices, sampling pixel centres.

    Args:
        uv: (V, 2) pixel coordinates; depth: (V,) view depth.
        faces: (F, 3) vertex indices.
        size: image side.
        cull: +1 keep camera-facing faces (counter-clockwise as seen), -1 keep only back faces, 0 keep all.
        perspective: interpolate 1/depth (perspective-correct) instead of depth.

    Returns:
        ``depth`` (S, S) float32 (inf on background) and ``face_id`` (S, S) int32 (-1 on background).
    """
    return _rasterize(uv, depth, faces, size, (cull,), perspective)[0]


def _rasterize(uv, depth, faces, size, culls, perspective) -> list[tuple[np.ndarray, np.ndarray]]:
    """`rasterize` for several ``cull`` settings in one pass (each a z-buffer of its own, stacked)."""
    S = int(size)
    B = len(culls)
    zbuf = np.full(B * S * S, np.inf)
    fbuf = np.full(B * S * S, -1, np.int64)
    faces = np.asarray(faces)
    # Per-corner columns (elementwise min / max of three columns is much faster than reducing a size-3 axis).
    x = [uv[faces[:, k], 0] for k in range(3)]
    y = [uv[faces[:, k], 1] for k in range(3)]
    tz = [depth[faces[:, k]] for k in range(3)]
    dx1, dy1, dx2, dy2 = x[1] - x[0], y[1] - y[0], x[2] - x[0], y[2] - y[0]
    area = dx1 * dy2 - dy1 * dx2  # image v points down: camera-facing CCW gives area < 0
    keep = np.abs(area) > 1e-12
    for z in tz:
        keep &= (z > ZNEAR) & (z < ZFAR)
    # Which stacked buffer each face goes to (-1: none); `culls` must pick disjoint faces, e.g. (+1, -1).
    slot = np.full(len(area), -1, np.int64)
    for b, cull in reversed(list(enumerate(culls))):
        slot[keep & (area < 0 if cull > 0 else area > 0 if cull < 0 else True)] = b
    lo = np.stack([np.minimum(np.minimum(x[0], x[1]), x[2]), np.minimum(np.minimum(y[0], y[1]), y[2])], 1)
    hi = np.stack([np.maximum(np.maximum(x[0], x[1]), x[2]), np.maximum(np.maximum(y[0], y[1]), y[2])], 1)
    lo = np.maximum(np.ceil(lo - 0.5).astype(np.int64), 0)
    hi = np.minimum(np.floor(hi - 0.5).astype(np.int64), S - 1)
    n = hi - lo + 1
    idx = np.flatnonzero((slot >= 0) & (n[:, 0] > 0) & (n[:, 1] > 0))
    if len(idx):
        geo = (x[0], y[0], dx1, dy1, dx2, dy2, area, *tz)
        counts = n[idx, 0] * n[idx, 1]
        # Chunk by candidate count so a few screen-filling triangles cannot exhaust memory.
        cum = np.cumsum(counts)
        start = 0
        while start < len(idx):
            done = cum[start - 1] if start else 0
            stop = max(int(np.searchsorted(cum, done + _CHUNK, side="right")), start + 1)
            _raster_chunk(idx[start:stop], counts[start:stop], geo, slot, lo, n, S, zbuf, fbuf, perspective)
            start = stop
    zbuf, fbuf = zbuf.reshape(B, S, S).astype(np.float32), fbuf.reshape(B, S, S).astype(np.int32)
    return [(zbuf[b], fbuf[b]) for b in range(B)]


def _raster_chunk(idx, counts, geo, slot, lo, n, S, zbuf, fbuf, perspective) -> None:
    x0, y0, dx1, dy1, dx2, dy2, area, z0, z1, z2 = geo
    f = np.repeat(idx, counts)
    k = np.arange(len(f)) - np.repeat(np.cumsum(counts) - counts, counts)
    nx = n[f, 0]
    px = lo[f, 0] + k % nx + 0.5
    py = lo[f, 1] + k // nx + 0.5
    a = area[f]
    qx, qy = px - x0[f], py - y0[f]
    # Barycentric coordinates from edge functions (sub-triangle areas over the full area).
    w1 = (qx * dy2[f] - qy * dx2[f]) / a
    w2 = (dx1[f] * qy - dy1[f] * qx) / a
    w0 = 1.0 - w1 - w2
    inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
    f, w0, w1, w2 = f[inside], w0[inside], w1[inside], w2[inside]
    pix = ((py[inside] - 0.5) * S + (px[inside] - 0.5)).astype(np.int64) + slot[f] * (S * S)
    if perspective:
        z = 1.0 / (w0 / z0[f] + w1 / z1[f] + w2 / z2[f])
    else:
        z = w0 * z0[f] + w1 * z1[f] + w2 * z2[f]
    np.minimum.at(zbuf, pix, z)
    win = z <= zbuf[pix]
    fbuf[pix[win]] = f[win]


def _arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    try:
        V = np.asarray(mesh.vertices, np.float64)
        F = np.asarray(mesh.faces, np.int64)
    except AttributeError:
        raise RigError("Rendering needs a triangle mesh (trimesh.Trimesh); got something else.") from None
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise RigError("Rendering needs a triangle mesh with (V, 3) vertices and (F, 3) faces.")
    return V, F


def _smooth_ok(tm) -> bool:
    """Smooth shading unless the mesh is tiny or boxy (where averaged normals look wrong)."""
    return len(tm.faces) > 200


def _camera(pyrender, view: View):
    if view.projection == "orthographic":
        return pyrender.OrthographicCamera(xmag=view.extent, ymag=view.extent, znear=ZNEAR, zfar=ZFAR)
    return pyrender.PerspectiveCamera(yfov=np.radians(view.fov_deg), aspectRatio=1.0, znear=ZNEAR, zfar=ZFAR)


def _key_light_pose(view: View) -> np.ndarray:
    """A directional light tilted up and to the left of the camera's axis."""
    R = view.rotation
    d = R[2] + 0.6 * R[1] - 0.5 * R[0]
    d /= np.linalg.norm(d)
    z = d
    x = np.cross(R[1], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    return T
