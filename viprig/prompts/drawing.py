"""Reading what a person drew, and turning rigs into drawings the app can put on its sketch pad.

Accepted drawings (numpy arrays or PIL images, any canvas size, square):

- the app's RGBA **stroke layer** (alpha 0 where nothing was drawn), composited over ``background``;
- an RGB (or opaque RGBA) **composite** of strokes over the rendering;
- the dict ``{"background", "layers", "composite"}`` that Gradio's ``ImageEditor`` hands a handler
  (``layers`` is ``[]`` when nothing was drawn; several layers are merged in order).

Stroke colours are snapped to the palette by chromaticity (colour / brightest channel), so shaded paint,
slightly off colours and antialiased cores all read as the colour meant; stroke pixels with no palette
colour near them are an error when they are more than 2 % of the strokes, else dropped.
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from ..errors import RigError
from ..render import render_buffers
from ..view import View
from .rigidity import (
    RIGIDITY_COLORS,
    RIGIDITY_NAMES,
    SHADE_FLOOR,
    paint_levels,
    pixel_levels_from_vertices,
    rigidity_levels,
)
from .rigidity import nearest_vertex as _nearest_vertex
from .skeletal import BONE_COLOR, JOINT_COLOR, strokes_from_skeleton  # noqa: F401 (re-exported: the pad layer)

SKELETON_CLASSES = [("bone", BONE_COLOR), ("joint", JOINT_COLOR)]  # later classes win where strokes overlap
CHROMA_TOLERANCE = 0.35  # max distance between normalized colours
MIN_SATURATION = 0.5  # below this a pixel is shading (grey), not paint
MAX_UNKNOWN = 0.02
MAX_DRAWING_SIDE = 2048  # px; reading costs ~0.3 KB per pixel, so 2048² peaks near 0.6 GB (docs/RELIABILITY.md)


def read_skeleton_drawing(drawing, background=None, size: int = 224) -> Image.Image:
    """A person's skeletal sketch as a model-ready skeletal prompt (exact palette strokes on the rendering).

    Args:
        drawing: stroke layer, composite, or ImageEditor dict (see the module docstring).
        background: the rendering the strokes were drawn on (any size; resized); overrides the dict's.
        size: output side (the view size the model expects).

    Returns:
        ``PIL.Image`` RGB of ``size`` squared.

    Raises:
        RigError: nothing drawn, a malformed image, or colours outside the skeleton palette.
    """
    classes, bg, _ = _read(drawing, background, size, SKELETON_CLASSES, "skeleton")
    out = bg.copy()
    for k, (_, rgb) in enumerate(SKELETON_CLASSES):
        out[classes == k] = rgb
    return Image.fromarray(out)


def read_rigidity_drawing(drawing, background=None, size: int = 224) -> Image.Image:
    """A person's rigidity painting as a model-ready rigidity prompt (painted like `rigidity_prompt`).

    Paint outside the mesh (white background pixels, all channels > 240) is dropped when the background is known, as the
    training prompts paint only the surface.

    Args / Returns / Raises: as `read_skeleton_drawing`.
    """
    levels, bg = _read_rigidity_levels(drawing, background, size)
    return Image.fromarray(paint_levels(bg, levels))


def lift_rigidity(paint, mesh, view: View | None = None, background=None, *, buffers=None) -> np.ndarray:
    """Rigidity levels per mesh vertex from a rigidity painting.

    Each painted pixel votes for the nearest projected vertex of its visible face (weight 1) and, weakly
    (0.01), for all three vertices of that face, so vertices smaller than a pixel still get the majority of
    their faces' pixels. Vertices with no painted visible pixel get -1.

    Args:
        paint: a `viprig.prompts.RigidityPaint`, or any drawing form (read here, in ``view``).
        mesh: the trimesh.
        view: the view it was painted in (a `RigidityPaint` carries its own).
        background: as in `read_rigidity_drawing` (drawings only).
        buffers: `render_buffers(mesh, view)` if the caller has them (only face ids are read).

    Returns:
        (V,) int8 levels in {-1 unseen, 0 rigid, 1 transitional, 2 flexible}.
    """
    from .parsed import RigidityPaint  # parsed builds on this module

    if not isinstance(paint, RigidityPaint):
        if view is None:
            raise RigError("lift_rigidity needs the view a drawing was painted in (view=...).")
        paint = RigidityPaint.read(paint, view, background, allow_empty=True)
    view, pix = paint.view, paint.levels
    buf = buffers if buffers is not None else render_buffers(mesh, view, color=False)
    rows, cols = np.nonzero((buf.face_id >= 0) & (pix >= 0))
    V = len(mesh.vertices)
    votes = np.zeros((V, 3))
    if len(rows):
        lev = pix[rows, cols].astype(np.int64)
        near = _nearest_vertex(rows, cols, buf.face_id, mesh, view)
        np.add.at(votes, (near, lev), 1.0)
        tri = np.asarray(mesh.faces)[buf.face_id[rows, cols]]
        for c in range(3):
            np.add.at(votes, (tri[:, c], lev), 0.01)
    return np.where(votes.sum(1) > 0, votes.argmax(1), -1).astype(np.int8)


def rigidity_strokes(mesh, weights_or_levels: np.ndarray, view: View, size: int | None = None) -> Image.Image:
    """The rigidity map of some weights (or levels) as an RGBA layer in flat palette colours, for the pad.

    Args:
        mesh: the trimesh; weights_or_levels: (V, J) weights or (V,) levels; view: the camera;
        size: layer side (canvas size), default ``view.size``.

    Returns:
        ``PIL.Image`` RGBA, alpha 255 on the visible surface and 0 elsewhere.
    """
    a = np.asarray(weights_or_levels)
    levels = rigidity_levels(a) if a.ndim == 2 else a.astype(np.int8)
    pix = pixel_levels_from_vertices(levels, mesh, view, render_buffers(mesh, view, color=False))
    rgba = np.zeros((*pix.shape, 4), np.uint8)
    for k, rgb in RIGIDITY_COLORS.items():
        rgba[pix == k] = (*rgb, 255)
    img = Image.fromarray(rgba)
    size = int(size or view.size)
    return img if size == view.size else img.resize((size, size), Image.NEAREST)


# ----------------------------------------------------------------------------------------------- internals
def _read_rigidity_levels(drawing, background, size: int, allow_empty: bool = False):
    classes = [(RIGIDITY_NAMES[k], c) for k, c in RIGIDITY_COLORS.items()]
    levels, bg, from_composite = _read(
        drawing, background, size, classes, "rigidity", allow_empty=allow_empty, exclusive=True
    )
    if from_composite:
        # The paint hides the shading; undo `paint_levels`' modulation from the brightest channel, so a
        # prompt read back is the same prompt and flat paint (brightest 255) reads as unshaded.
        mx = bg.max(-1).astype(np.float32) / 255.0
        grey = np.clip((mx - SHADE_FLOOR) / (1 - SHADE_FLOOR), 0, 1) * 255
        bg = np.where((levels >= 0)[..., None], grey[..., None].round().astype(np.uint8), bg)
    elif (levels >= 0).any():
        outside = bg.min(-1) > 240  # white = off the mesh (the shaded surface stays below ~240)
        if not outside.all():
            levels = np.where(outside, -1, levels).astype(np.int8)
    return levels, bg


def _read(drawing, background, size, classes, what, allow_empty=False, exclusive=False):
    """Parse any drawing form into an (size, size) int8 class map (-1 none) and an RGB background."""
    size = int(size)
    bg_in, from_composite = background, False
    if isinstance(drawing, dict):
        layers = [x for x in (drawing.get("layers") or []) if x is not None]
        bg_in = background if background is not None else drawing.get("background")
        comp = drawing.get("composite")
        if layers:
            arrs = [_as_array(x, "layer") for x in layers]
            layer = arrs[0] if arrs[0].shape[-1] == 4 else _opaque(arrs[0])
            for x in arrs[1:]:
                layer = _over(x if x.shape[-1] == 4 else _opaque(x), layer)
            rgb, mask = layer[..., :3], layer[..., 3] >= 128
        elif comp is not None:
            rgb, mask = _as_array(comp, "composite")[..., :3], None
            if bg_in is not None and rgb.shape[0] == rgb.shape[1]:  # non-square: refused below, with the reason
                bga = _resize_rgb(_as_array(bg_in, "background")[..., :3], rgb.shape[0])
                mask = np.abs(rgb.astype(np.int16) - bga).max(-1) > 40
            else:
                bg_in, from_composite = rgb, True
        else:
            rgb, mask = None, None
    else:
        arr = _as_array(drawing, "drawing")
        if arr.shape[-1] == 4 and arr[..., 3].min() < 255:
            rgb, mask = arr[..., :3], arr[..., 3] >= 128
        else:
            rgb, mask = arr[..., :3], None
            if bg_in is None:
                bg_in, from_composite = rgb, True  # its own background; kept strokes are redrawn on top
    cls_small = np.full((size, size), -1, np.int8)
    bg = None if bg_in is None else _resize_rgb(_as_array(bg_in, "background")[..., :3], size)
    if rgb is not None:
        if rgb.shape[0] != rgb.shape[1]:
            raise RigError(f"The {what} drawing must be square like the rendering; got {rgb.shape[1]}x{rgb.shape[0]}.")
        cls = _snap(rgb, classes)
        painted = cls >= 0 if mask is None else mask
        if mask is not None and mask.any():
            unknown = mask & (cls < 0)
            if unknown.sum() > MAX_UNKNOWN * mask.sum():
                bad = tuple(int(x) for x in rgb[unknown][0])
                allowed = ", ".join(f"{n} {c}" for n, c in classes)
                raise RigError(f"The {what} drawing uses a colour {bad} outside its palette; use {allowed}.")
        cls = np.where(painted, cls, -1)
        cls_small = _downsample_classes(cls, len(classes), size, exclusive)
    if not (cls_small >= 0).any() and not allow_empty:
        if what == "skeleton":
            raise RigError(
                "Nothing drawn on the sketch pad: draw joints and bones over the rendering, or press auto rig."
            )
        raise RigError(
            "Nothing painted: paint rigid / transitional / flexible regions, or derive them from the weights."
        )
    if bg is None:
        bg = np.full((size, size, 3), 255, np.uint8)
    return cls_small, bg, from_composite


def _as_array(x, what: str) -> np.ndarray:
    """Any image-like to (H, W, 3|4) uint8."""
    if isinstance(x, Image.Image):
        x = x.convert("RGBA" if x.mode in ("RGBA", "LA", "P", "PA") else "RGB")
    try:
        a = np.asarray(x)
    except Exception:
        raise RigError(f"The {what} is not an image (got {type(x).__name__}).") from None
    if a.dtype == object or a.ndim not in (2, 3):
        raise RigError(f"The {what} must be an (H, W), (H, W, 3) or (H, W, 4) image; got shape {a.shape}.")
    if a.dtype.kind == "f":  # NaN paints nothing; an empty array is refused below by its size
        a = np.nan_to_num(a, nan=0.0, posinf=255.0, neginf=0.0)
        a = np.clip(a * (255.0 if a.size and a.max() <= 1.0 else 1.0), 0, 255).round()
    a = a.astype(np.uint8)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, -1)
    if a.shape[-1] == 2:  # grey + alpha
        a = np.concatenate([np.repeat(a[..., :1], 3, -1), a[..., 1:]], -1)
    if a.shape[-1] not in (3, 4) or min(a.shape[:2]) < 8:
        raise RigError(f"The {what} must be an RGB or RGBA image of at least 8x8; got shape {a.shape}.")
    if max(a.shape[:2]) > MAX_DRAWING_SIDE:
        raise RigError(
            f"The {what} is {a.shape[1]}x{a.shape[0]} px, over the limit of {MAX_DRAWING_SIDE} px a side; "
            "scale it down to the rendering's size and try again."
        )
    return a


def _opaque(rgb: np.ndarray) -> np.ndarray:
    return np.concatenate([rgb[..., :3], np.full((*rgb.shape[:2], 1), 255, np.uint8)], -1)


def _over(top: np.ndarray, below: np.ndarray) -> np.ndarray:
    """Stroke layers stacked: opaque-enough pixels of ``top`` replace ``below`` (strokes are not blended)."""
    if top.shape != below.shape:
        raise RigError(f"Drawing layers differ in size: {top.shape[:2]} vs {below.shape[:2]}; use one canvas size.")
    return np.where((top[..., 3] >= 128)[..., None], top, below)


def _snap(rgb: np.ndarray, classes) -> np.ndarray:
    """(H, W) class index of the nearest palette colour by chromaticity, -1 for grey or far colours."""
    c = rgb.astype(np.float32)
    mx = c.max(-1)
    sat = (mx - c.min(-1)) / np.maximum(mx, 1.0)
    norm = c / np.maximum(mx, 1.0)[..., None]
    pal = np.asarray([p for _, p in classes], np.float32)
    pal = pal / pal.max(1, keepdims=True)
    d = np.linalg.norm(norm[..., None, :] - pal, axis=-1)
    k = d.argmin(-1)
    ok = (d.min(-1) <= CHROMA_TOLERANCE) & (sat >= MIN_SATURATION) & (mx >= 60)
    return np.where(ok, k, -1).astype(np.int8)


def _downsample_classes(cls: np.ndarray, n: int, size: int, exclusive: bool) -> np.ndarray:
    """Class map to ``size`` keeping thin strokes: a class survives in an output pixel it covers enough.

    Coverage is the class's area fraction of the output pixel's footprint. The threshold ``min(0.5, 0.5 / s)``
    (s = canvas / size) is met by a line half a canvas pixel wide, so a 1-px line on a 4x larger canvas still
    survives, like a max-pool of the stroke mask before downsampling.
    """
    H = cls.shape[0]
    if H == size:
        return cls.astype(np.int8)
    if H < size:
        return (
            np.asarray(Image.fromarray(cls.astype(np.int16) + 1).resize((size, size), Image.NEAREST)).astype(np.int8)
            - 1
        )
    s = H / size
    thr = min(0.5, 0.5 / s)
    cover = np.stack(
        [np.asarray(Image.fromarray((cls == k).astype(np.float32)).resize((size, size), Image.BOX)) for k in range(n)]
    )
    keep = cover >= thr - 1e-6
    out = np.full((size, size), -1, np.int8)
    if exclusive:  # paint regions: the best-covered class
        best = np.where(keep, cover, -1).argmax(0)
        out[keep.any(0)] = best[keep.any(0)]
    else:  # strokes: later classes (joints) over earlier ones (bones)
        for k in range(n):
            out[keep[k]] = k
    return out


def _resize_rgb(rgb: np.ndarray, size: int) -> np.ndarray:
    if rgb.shape[0] == size and rgb.shape[1] == size:
        return np.ascontiguousarray(rgb[..., :3])
    return np.asarray(Image.fromarray(np.ascontiguousarray(rgb[..., :3])).resize((size, size), Image.LANCZOS))
