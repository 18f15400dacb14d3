"""Gallery of SynthRig characters: one row per family, rig variants with skeletons and weight heat maps.

Rendering is a self-contained orthographic z-buffered splat of surface samples (numpy + PIL), so the
gallery does not depend on the project's OpenGL renderer.

    python -m viprig.synth.gallery --out docs/synthrig_gallery.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from .character import FAMILIES, ZERO_SHOT_FAMILIES, generate_character

BG = np.array([250, 250, 252], np.float32)
LIGHT = np.array([0.35, 0.5, 0.8])


def view_rotation(yaw_deg: float = 30.0, pitch_deg: float = 12.0) -> np.ndarray:
    """World -> camera rotation for a camera on +z looking at the origin (3/4 front view)."""
    y, p = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    return rx @ ry


def fit(vertices: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and scale (fraction of the image per unit) that frame the projected mesh with a margin."""
    cam = np.asarray(vertices, np.float64) @ rot.T
    lo, hi = cam[:, :2].min(0), cam[:, :2].max(0)
    return (lo + hi) / 2, 0.9 / float((hi - lo).max())


def project(points: np.ndarray, rot: np.ndarray, size: int, frame=None) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) and depth (N,) (larger = nearer) of model-frame points."""
    cam = np.asarray(points, np.float64) @ rot.T
    centre, scale = (np.zeros(2), 0.45) if frame is None else frame
    px = size / 2 + (cam[:, 0] - centre[0]) * scale * size
    py = size / 2 - (cam[:, 1] - centre[1]) * scale * size
    return np.stack([px, py], 1), cam[:, 2]


def render_splat(
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    rot: np.ndarray,
    size: int,
    samples: int = 160_000,
    frame=None,
) -> np.ndarray:
    """Shaded (size, size, 3) uint8 image of a mesh with per-vertex colours (N, 3) in [0, 1].

    Args:
        vertices, faces: the mesh.
        colors: per-vertex RGB, interpolated over each face.
        rot: world -> camera rotation (`view_rotation`).
        size: image side in pixels.
        samples: surface samples splatted (area-weighted); enough to cover every visible pixel.
        frame: (centre, scale) from `fit`; None fits the mesh.
    """
    frame = fit(vertices, rot) if frame is None else frame
    rng = np.random.default_rng(0)
    v = np.asarray(vertices, np.float64)
    tri = v[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(n, axis=1)
    n = n / np.maximum(area, 1e-12)[:, None]
    fi = rng.choice(len(faces), size=samples, p=area / area.sum())
    r1, r2 = rng.random(samples), rng.random(samples)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    pts = (tri[fi] * bary[..., None]).sum(1)
    col = (np.asarray(colors, np.float64)[faces[fi]] * bary[..., None]).sum(1)
    pix, depth = project(pts, rot, size, frame)
    normal_cam = n[fi] @ rot.T
    shade = 0.35 + 0.65 * np.abs(normal_cam @ (LIGHT / np.linalg.norm(LIGHT)))
    ix, iy = pix[:, 0].astype(int), pix[:, 1].astype(int)
    ok = (ix >= 0) & (ix < size) & (iy >= 0) & (iy < size)
    ix, iy, depth, rgb = ix[ok], iy[ok], depth[ok], (col * shade[:, None])[ok]
    order = np.argsort(-depth, kind="stable")  # nearest first; np.unique keeps the first occurrence
    flat = (iy * size + ix)[order]
    _, first = np.unique(flat, return_index=True)
    img = np.tile(BG, (size * size, 1))
    img[flat[first]] = 255 * np.clip(rgb[order][first], 0, 1)
    return img.reshape(size, size, 3).astype(np.uint8)


def _palette(J: int) -> np.ndarray:
    """J distinct colours (golden-ratio hues) for the per-joint weight map."""
    rng = np.random.default_rng(7)
    hues = (np.arange(J) * 0.61803) % 1.0
    return _hsv(hues, 0.55 + 0.4 * rng.random(J), 0.75 + 0.25 * rng.random(J))


def _hsv(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = []
    for n in (5, 3, 1):
        k = (n + h * 6) % 6
        out.append(v - v * s * np.clip(np.minimum(k, 4 - k), 0, 1))
    return np.stack(out, 1)


def entropy(weights: np.ndarray) -> np.ndarray:
    """Normalized Shannon entropy per vertex (DESIGN §4): 0 rigid .. 1 flexible."""
    J = weights.shape[1]
    return -(weights * np.log(weights + 1e-8)).sum(1) / np.log(max(J, 2))


def heat(x: np.ndarray) -> np.ndarray:
    """Blue (0) -> yellow (0.5) -> red (1) ramp for values in [0, 1]."""
    x = np.clip(x, 0, 1)[:, None]
    blue, yellow, red = np.array([0.2, 0.35, 0.95]), np.array([1.0, 0.85, 0.2]), np.array([0.9, 0.15, 0.1])
    return np.where(x < 0.5, blue + (yellow - blue) * (2 * x), yellow + (red - yellow) * (2 * x - 1))


def draw_skeleton(img: Image.Image, skeleton, rot: np.ndarray, size: int, frame) -> None:
    """Bones as lines, joints as dots, the root as a larger ring (drawn over the shaded mesh)."""
    draw = ImageDraw.Draw(img)
    pix, _ = project(skeleton.joints, rot, size, frame)
    for p, c in skeleton.bones:
        draw.line([tuple(pix[p]), tuple(pix[c])], fill=(20, 110, 230), width=2)
    for j, (x, y) in enumerate(pix):
        r = 4 if j == skeleton.root else 2
        fill = (230, 40, 40) if j == skeleton.root else (10, 40, 120)
        draw.ellipse([x - r, y - r, x + r, y + r], fill=fill)


def character_row(seed: int, family: str, cell: int) -> list[Image.Image]:
    """Cells for one character: each variant with its skeleton, then weights and two entropy maps."""
    ch = generate_character(seed, family)
    rot = view_rotation()
    v, f = np.asarray(ch.mesh.vertices), np.asarray(ch.mesh.faces)
    grey = np.where(ch.rigid_mask[:, None], [0.62, 0.6, 0.55], [0.85, 0.82, 0.78])
    fr = fit(v, rot)
    base = render_splat(v, f, grey, rot, cell, frame=fr)
    cells = []
    for sk, name in zip(ch.variants[:4], ch.variant_names[:4]):
        im = Image.fromarray(base)
        draw_skeleton(im, sk, rot, cell, fr)
        ImageDraw.Draw(im).text((4, cell - 14), f"{name} J={sk.num_joints}", fill=(0, 0, 0))
        cells.append(im)
    while len(cells) < 4:
        cells.append(Image.new("RGB", (cell, cell), tuple(int(c) for c in BG)))
    vi = 1  # detailed
    w = ch.skin(vi, 2)
    cols = w @ _palette(w.shape[1])
    im = Image.fromarray(render_splat(v, f, cols, rot, cell, frame=fr))
    ImageDraw.Draw(im).text((4, cell - 14), "weights (detailed, style 2)", fill=(0, 0, 0))
    cells.append(im)
    for st in (0, 1):
        # top-4 weights cap the entropy at log 4, so the map is scaled by that instead of log J
        h = entropy(ch.skin(vi, st)) * np.log(max(w.shape[1], 2)) / np.log(4)
        im = Image.fromarray(render_splat(v, f, heat(h), rot, cell, frame=fr))
        ImageDraw.Draw(im).text((4, cell - 14), f"entropy/log4, style {st}", fill=(0, 0, 0))
        cells.append(im)
    return cells


def make_gallery(out: str | Path, cell: int = 200, seed: int = 11) -> Path:
    """Render the grid (one row per family, zero-shot families last) to ``out``. Returns the path."""
    fams = list(FAMILIES) + list(ZERO_SHOT_FAMILIES)
    rows = [character_row(seed + i, fam, cell) for i, fam in enumerate(fams)]
    label_w = 90
    grid = Image.new("RGB", (label_w + cell * len(rows[0]), cell * len(rows)), (255, 255, 255))
    draw = ImageDraw.Draw(grid)
    for r, (fam, cells) in enumerate(zip(fams, rows)):
        tag = " (zero-shot)" if fam in ZERO_SHOT_FAMILIES else ""
        draw.text((6, r * cell + cell // 2 - 6), fam + ("\n" + tag.strip() if tag else ""), fill=(0, 0, 0))
        for c, im in enumerate(cells):
            grid.paste(im, (label_w + c * cell, r * cell))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    grid.save(out)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/synthrig_gallery.png")
    ap.add_argument("--cell", type=int, default=200)
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args(argv)
    print(make_gallery(args.out, args.cell, args.seed))


if __name__ == "__main__":
    main()
