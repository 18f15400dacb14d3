"""Skeletal prompts: projected joints (dots) and parent-child bones (lines) over the rendering.

The same drawing code makes the training prompts, the benchmark prompts and the stroke layer the app puts
on the sketch pad after "auto rig" (`strokes_from_skeleton`), so a person's drawing, a projected result and
a training sample all live in one picture language: the palette below, on the shaded rendering.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

from ..errors import RigError
from ..render import RenderBuffers, render_buffers
from ..view import View

JOINT_COLOR = (255, 0, 0)  # joint dots: the app's red brush
BONE_COLOR = (0, 192, 0)  # bone lines: the app's green brush
SKELETON_PALETTE = {"joint": JOINT_COLOR, "bone": BONE_COLOR}
BASE_SIZE = 224  # stroke sizes below are in pixels at this image size and scale with the view
JOINT_RADIUS = 3.0
BONE_WIDTH = 2.0


@dataclass(frozen=True)
class Perturbation:
    """Imitations of a person's drawing, deterministic per ``seed`` (sizes in pixels at 224 px).

    Args:
        seed: seed of the ``np.random.default_rng`` that draws every random choice.
        jitter: standard deviation of the joint position noise.
        p_drop: probability that a non-root joint is left out (its children connect to its parent).
        p_extra: probability per bone of an extra joint drawn part-way along it, slightly off the line.
        wobble: amplitude of the smooth sideways wobble of bone strokes.
        radius_range: joint dot radius range; width_range: bone width range (one draw per prompt).
        color_jitter: per-channel colour change of each stroke kind (small; readers snap to the palette).
        p_hide_occluded: probability (per prompt) that joints hidden by the body are not drawn.
    """

    seed: int = 0
    jitter: float = 1.5
    p_drop: float = 0.08
    p_extra: float = 0.05
    wobble: float = 1.0
    radius_range: tuple[float, float] = (2.0, 4.5)
    width_range: tuple[float, float] = (1.0, 3.5)
    color_jitter: int = 24
    p_hide_occluded: float = 0.3


def as_perturbation(perturb: None | int | Perturbation) -> Perturbation | None:
    """None stays None (clean prompt), an int becomes ``Perturbation(seed=int)``."""
    if perturb is None or isinstance(perturb, Perturbation):
        return perturb
    if isinstance(perturb, (int, np.integer)):
        return Perturbation(seed=int(perturb))
    raise TypeError(f"perturb must be None, an int seed or a Perturbation; got {type(perturb).__name__}")


def skeleton_prompt(
    mesh, skeleton, view: View, perturb: None | int | Perturbation = None, *, buffers: RenderBuffers | None = None
) -> Image.Image:
    """The rendering with the skeleton's projected joints and bones drawn on it.

    Args:
        mesh: the trimesh (model frame).
        skeleton: a `viprig.Skeleton`.
        view: the camera.
        perturb: None for the clean prompt, an int seed or a `Perturbation` for a person-like drawing.
        buffers: `render_buffers(mesh, view)` when the caller already has them (with colour).

    Returns:
        ``PIL.Image`` RGB of ``view.size``.
    """
    if buffers is None or buffers.color is None:
        buffers = render_buffers(mesh, view)
    layer = strokes_from_skeleton(skeleton, view, view.size, perturb=perturb, buffers=buffers)
    base = Image.fromarray(buffers.color).convert("RGBA")
    return Image.alpha_composite(base, layer).convert("RGB")


def strokes_from_skeleton(
    skeleton,
    view: View,
    size: int | tuple[int, int] | None = None,
    *,
    perturb: None | int | Perturbation = None,
    buffers: RenderBuffers | None = None,
) -> Image.Image:
    """The skeleton as an RGBA stroke layer (alpha 0 where nothing is drawn, 255 on strokes).

    This is what the app places on the sketch pad after "auto rig", for the user to edit.

    Args:
        skeleton: a `viprig.Skeleton`.
        view: the camera the layer belongs to.
        size: layer side in pixels (the pad's canvas; a square ``(w, h)`` works too); defaults to ``view.size``.
            Strokes scale with it.
        perturb: as in `skeleton_prompt`.
        buffers: depth buffers of ``view`` (needed only to hide occluded joints under a perturbation).

    Returns:
        ``PIL.Image`` RGBA of ``size`` squared.
    """
    if isinstance(size, (tuple, list)):
        if size[0] != size[1]:
            raise RigError(f"The stroke layer must be square like the rendering; got {size[0]}x{size[1]}.")
        size = size[0]
    size = int(size or view.size)
    p = as_perturbation(perturb)
    uv, _, _ = view.project(np.asarray(skeleton.joints))
    uv = uv * (size / view.size)
    scale = size / BASE_SIZE
    parents = np.asarray(skeleton.parents)
    J = len(parents)
    kept = np.ones(J, bool)  # False: dropped, bones pass through to the nearest kept ancestor
    dotted = np.ones(J, bool)  # False: no dot (dropped, or hidden by the body and left out)
    radius, width = JOINT_RADIUS * scale, BONE_WIDTH * scale
    joint_rgb, bone_rgb = JOINT_COLOR, BONE_COLOR
    extra: list[np.ndarray] = []
    segments: list[tuple[np.ndarray, np.ndarray]] = []
    rng = None
    if p is not None:
        rng = np.random.default_rng(p.seed)
        uv = uv + rng.normal(0.0, p.jitter * scale, uv.shape)
        drop = rng.random(J) < p.p_drop
        drop[parents < 0] = False
        kept &= ~drop
        dotted &= ~drop
        # Without buffers the occlusion is unknown; every joint is then drawn (documented).
        if rng.random() < p.p_hide_occluded and buffers is not None:
            dotted &= view.project(np.asarray(skeleton.joints), buffers)[2]
        radius = rng.uniform(*p.radius_range) * scale
        width = rng.uniform(*p.width_range) * scale
        joint_rgb = _jitter_color(JOINT_COLOR, p.color_jitter, rng)
        bone_rgb = _jitter_color(BONE_COLOR, p.color_jitter, rng)
    for c in range(J):
        a = parents[c]
        # A dropped joint is skipped: the stroke goes to its nearest kept ancestor, as a sparser drawing would.
        while a >= 0 and not kept[a]:
            a = parents[a]
        if a < 0 or not kept[c]:
            continue
        pa, pc = uv[a], uv[c]
        if rng is not None and rng.random() < p.p_extra:
            t = rng.uniform(0.3, 0.7)
            normal = np.array([pa[1] - pc[1], pc[0] - pa[0]]) / (np.linalg.norm(pc - pa) + 1e-9)
            mid = pa + t * (pc - pa) + normal * rng.normal(0.0, 2.0 * scale)
            extra.append(mid)
            segments += [(pa, mid), (mid, pc)]
        else:
            segments.append((pa, pc))
    layer = Image.new("RGBA", (size, size), (0, 0, 0, 0))
    draw = ImageDraw.Draw(layer)
    for pa, pc in segments:
        pts = _wobbly(pa, pc, p.wobble * scale if p else 0.0, rng)
        draw.line([tuple(q) for q in pts], fill=(*bone_rgb, 255), width=max(1, int(round(width))), joint="curve")
    dots = [uv[j] for j in range(J) if dotted[j]] + extra
    for q in dots:
        r = max(radius, 1.0)
        draw.ellipse([q[0] - r, q[1] - r, q[0] + r, q[1] + r], fill=(*joint_rgb, 255))
    return layer


def _jitter_color(rgb: tuple[int, int, int], amount: int, rng: np.random.Generator) -> tuple[int, int, int]:
    c = np.asarray(rgb) + rng.integers(-amount, amount + 1, 3)
    return tuple(int(x) for x in np.clip(c, 0, 255))


def _wobbly(pa: np.ndarray, pc: np.ndarray, amp: float, rng: np.random.Generator | None) -> np.ndarray:
    """Points of a stroke from pa to pc with a smooth sideways wobble that vanishes at both ends."""
    length = float(np.linalg.norm(pc - pa))
    if amp <= 0 or rng is None or length < 4:
        return np.stack([pa, pc])
    n = int(np.clip(length / 4, 3, 24))
    t = np.linspace(0, 1, n)
    normal = np.array([pa[1] - pc[1], pc[0] - pa[0]]) / length
    k = rng.uniform(0.5, 2.0)
    phase = rng.uniform(0, 2 * np.pi)
    offset = amp * np.sin(np.pi * t) * np.sin(2 * np.pi * k * t + phase)
    return pa + t[:, None] * (pc - pa) + offset[:, None] * normal
