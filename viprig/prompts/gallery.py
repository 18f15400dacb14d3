"""A picture gallery of prompts for docs/PROMPTS.md, from three characters built of trimesh capsules.

Run ``python -m viprig.prompts.gallery --out docs/prompts``. The characters (`biped`, `snake`, `quadruped`)
are also the fixtures of the prompt tests: a rig whose geometry and weights are known exactly.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image, ImageDraw

from ..mesh import prepare_mesh
from ..skeleton import Skeleton


def capsule_character(
    joints, parents, radii, sigma=0.02, rigid=(), max_edge=0.06
) -> tuple[trimesh.Trimesh, Skeleton, np.ndarray]:
    """A mesh of one capsule per bone, its skeleton, and distance-based soft weights, normalized to [-1, 1].

    Args:
        joints: (J, 3) positions; parents: (J,) with -1 for the root; radii: capsule radius per bone (by child).
        sigma: blend width of the weights (larger = smoother, more "flexible").
        rigid: joints whose capsules get one-hot weights (a rigid region).

    Returns:
        ``(mesh, skeleton, weights (V, J) float32)``; joint j owns the bone from j towards its children.
    """
    joints = np.asarray(joints, np.float64)
    parents = np.asarray(parents)
    parts, owner = [], []
    for c, p in enumerate(parents):
        if p < 0:
            continue
        a, b = joints[p], joints[c]
        cap = trimesh.creation.capsule(height=float(np.linalg.norm(b - a)), radius=radii[c], count=[12, 12])
        T = trimesh.geometry.align_vectors([0, 0, 1], (b - a) / np.linalg.norm(b - a))
        T[:3, 3] = (a + b) / 2
        cap.apply_transform(T)
        # trimesh's capsule has vertices only on its caps: split the long side so weights vary along the bone.
        v, f = trimesh.remesh.subdivide_to_size(cap.vertices, cap.faces, max_edge=max_edge)
        cap = trimesh.Trimesh(v, f, process=False)
        parts.append(cap)
        owner += [p] * len(cap.vertices)  # the parent joint's transform moves this bone (glTF convention)
    mesh = trimesh.util.concatenate(parts)
    mesh = prepare_mesh(mesh)
    norm = mesh.metadata["normalization"]
    skel = Skeleton(norm.to_model(joints), parents)
    V = np.asarray(mesh.vertices)
    seg_a, seg_b = skel.joints[np.maximum(parents, 0)], skel.joints
    # Distance of every vertex to every joint's owned bone (j -> its children; a leaf owns only its point).
    d = np.full((len(V), len(parents)), np.inf)
    for c, p in enumerate(parents):
        if p >= 0:
            d[:, p] = np.minimum(d[:, p], _seg_dist(V, seg_a[c], seg_b[c]))
    for j in range(len(parents)):
        d[:, j] = np.minimum(d[:, j], np.linalg.norm(V - skel.joints[j], axis=1))
    w = np.exp(-((d - d.min(1, keepdims=True)) ** 2) / (2 * sigma**2))
    w[w < 1e-4] = 0
    owner = np.asarray(owner)
    for j in rigid:
        m = owner == j
        w[m] = 0
        w[m, j] = 1
    w /= w.sum(1, keepdims=True)
    return mesh, skel, w.astype(np.float32)


def _seg_dist(P: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((P - a) @ ab) / max(float(ab @ ab), 1e-12), 0, 1)
    return np.linalg.norm(P - (a + t[:, None] * ab), axis=1)


def biped(sigma: float = 0.02, max_edge: float = 0.06):
    """A T-posed biped (pelvis root, spine, head, arms, legs); the head is rigid."""
    j = [
        (0, 0.0, 0), (0, 0.35, 0), (0, 0.7, 0), (0, 1.0, 0),  # pelvis, spine, chest, head
        (-0.25, 0.62, 0), (-0.6, 0.62, 0), (-0.95, 0.62, 0),  # right arm (character's right = -X)
        (0.25, 0.62, 0), (0.6, 0.62, 0), (0.95, 0.62, 0),  # left arm
        (-0.15, -0.05, 0), (-0.17, -0.5, 0), (-0.18, -0.95, 0),  # right leg
        (0.15, -0.05, 0), (0.17, -0.5, 0), (0.18, -0.95, 0),  # left leg
    ]  # fmt: skip
    parents = [-1, 0, 1, 2, 2, 4, 5, 2, 7, 8, 0, 10, 11, 0, 13, 14]
    radii = [0, 0.12, 0.13, 0.12, 0.07, 0.06, 0.05, 0.07, 0.06, 0.05, 0.09, 0.08, 0.07, 0.09, 0.08, 0.07]
    return capsule_character(j, parents, radii, sigma=sigma, rigid=(2,), max_edge=max_edge)


def snake(sigma: float = 0.02, axis: int = 2, max_edge: float = 0.06):
    """A long body of 8 segments along ``axis`` (Z by default: seen end-on from the front)."""
    pts = np.zeros((9, 3))
    pts[:, axis] = np.linspace(1.0, -1.0, 9)
    pts[:, 1] = 0.03 * np.sin(np.linspace(0, 3, 9))
    return capsule_character(pts, [-1, 0, 1, 2, 3, 4, 5, 6, 7], [0] + [0.09] * 8, sigma=sigma, max_edge=max_edge)


def quadruped(sigma: float = 0.02, max_edge: float = 0.06):
    """A four-legged animal facing +Z (spine along Z, neck, head, tail, four legs); rigid head."""
    j = [
        (0, 0.3, -0.5), (0, 0.35, 0.0), (0, 0.32, 0.5), (0, 0.6, 0.75), (0, 0.6, 1.0),  # hips, back, chest, neck, head
        (0, 0.35, -0.85), (0, 0.3, -1.2),  # tail
        (-0.18, 0.0, 0.5), (-0.18, -0.35, 0.5), (0.18, 0.0, 0.5), (0.18, -0.35, 0.5),  # front legs
        (-0.18, 0.0, -0.5), (-0.18, -0.35, -0.5), (0.18, 0.0, -0.5), (0.18, -0.35, -0.5),  # hind legs
    ]  # fmt: skip
    parents = [-1, 0, 1, 2, 3, 0, 5, 2, 7, 2, 9, 0, 11, 0, 13]
    radii = [0, 0.17, 0.18, 0.09, 0.1, 0.08, 0.05, 0.07, 0.06, 0.07, 0.06, 0.07, 0.06, 0.07, 0.06]
    return capsule_character(j, parents, radii, sigma=sigma, rigid=(3,), max_edge=max_edge)


def weight_image(mesh, weights, view, joint: int | None = None) -> Image.Image:
    """The weights on the rendering: one joint's weight as a heat map, or (None) the top joint's colour."""
    from ..render import render_buffers
    from .rigidity import nearest_vertex

    buf = render_buffers(mesh, view)
    out = buf.color.copy()
    rows, cols = np.nonzero(buf.mask)
    v = nearest_vertex(rows, cols, buf.face_id, mesh, view)
    shade = buf.color[rows, cols].mean(-1, keepdims=True) / 255.0
    if joint is None:
        hues = np.random.default_rng(3).integers(40, 255, (weights.shape[1], 3))
        col = (np.asarray(weights)[v] @ hues).clip(0, 255)
    else:
        x = np.asarray(weights)[v, joint][:, None]
        col = np.concatenate([255 * x, 40 + 0 * x, 255 * (1 - x)], 1)
    out[rows, cols] = (col * (0.3 + 0.7 * shade)).clip(0, 255).astype(np.uint8)
    return Image.fromarray(out)


def make_gallery(out: str | os.PathLike) -> list[Path]:
    """Write the gallery PNGs (one strip per character) and return their paths."""
    from ..view_select import select_view
    from .drawing import lift_rigidity, read_skeleton_drawing, strokes_from_skeleton
    from .rigidity import rigidity_prompt
    from .skeletal import skeleton_prompt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, build in (("biped", biped), ("snake", snake), ("quadruped", quadruped)):
        mesh, skel, w = build()
        view, scores = select_view(mesh, skel)
        tiles = {
            f"clean ({view.name})": skeleton_prompt(mesh, skel, view),
            "perturbed seed 1": skeleton_prompt(mesh, skel, view, perturb=1),
            "perturbed seed 2": skeleton_prompt(mesh, skel, view, perturb=2),
            "weights (top joint)": weight_image(mesh, w, view),
            "rigidity prompt": rigidity_prompt(mesh, w, view),
            "rigidity seed 1": rigidity_prompt(mesh, w, view, perturb=1),
        }
        # Round trip as the app does it: strokes on a 512 pad, read back at 224.
        layer = strokes_from_skeleton(skel, view, 512)
        tiles["512 pad read back"] = read_skeleton_drawing(layer, background=tiles[f"clean ({view.name})"], size=224)
        lifted = lift_rigidity(tiles["rigidity prompt"], mesh, view)
        tiles[f"lifted ({(lifted >= 0).mean():.0%} seen)"] = _levels_image(mesh, lifted, view)
        path = out / f"{name}.png"
        _strip(tiles).save(path)
        written.append(path)
        best = sorted(scores.items(), key=lambda kv: -kv[1]["score"])[:3]
        print(name, "view:", view.name, {k: round(v["score"], 3) for k, v in best})
    return written


def _levels_image(mesh, levels, view) -> Image.Image:
    from ..render import render_buffers
    from .rigidity import paint_levels, pixel_levels_from_vertices

    buf = render_buffers(mesh, view)
    return Image.fromarray(paint_levels(buf.color, pixel_levels_from_vertices(levels, mesh, view, buf)))


def _strip(tiles: dict[str, Image.Image]) -> Image.Image:
    S = next(iter(tiles.values())).size[0]
    sheet = Image.new("RGB", (S * len(tiles), S + 18), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for i, (label, img) in enumerate(tiles.items()):
        sheet.paste(img.convert("RGB"), (i * S, 18))
        draw.text((i * S + 4, 3), label, fill=(0, 0, 0))
    return sheet


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/prompts")
    args = ap.parse_args(argv)
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    for p in make_gallery(args.out):
        print("wrote", p)


if __name__ == "__main__":
    main()
