"""`python -m viprig.bench.figures`: real characters rigged by us, by the artist and by bone heat, in one PNG.

Each row is one of the shared real rigs (`viprig.bench.cases.real_cases`), seen from the view
`viprig.select_view` picks for the artist's skeleton, as five panels:

1. the auto rig (the skeleton model with no drawing) over the rendering, with its CD-J2J to the artist's;
2. the artist's skeleton over the same rendering;
3. the artist's weights as a colour map (each joint a colour, a vertex the weighted mix of its joints');
4. bone heat's weights for the artist's skeleton, with their L1 to the artist's;
5. the learned skinning's weights for the artist's skeleton (no rigidity prompt), with their L1.

The metrics are the benchmark's (`viprig.metrics.skeleton_cd`, `viprig.metrics.skinning_prl`), so the
numbers match ``docs/RESULTS.md``'s rows for the same weights.

    python -m viprig.bench.figures --out docs/figures/real_rigs.png
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from .. import metrics
from ..errors import RigError
from ..render import MESH_COLOR, RenderBuffers, render_buffers
from ..view import View
from ..view_select import select_view

DEFAULT_NAMES = ("Q_Man_Casual", "Q_Horse", "Q_Trex", "RobotExpressive")  # a humanoid, a quadruped, a creature, a robot
PANEL = 224
TITLE_H, LABEL_H = 18, 16  # the row's title strip and each panel's label strip, in pixels
BONE, JOINT = (20, 110, 230), (220, 40, 40)
FADE = 0.6  # how far an occluded bone or joint is blended towards white
_ALBEDO = float(np.mean(MESH_COLOR))  # an unweighted vertex keeps the rendering's grey
_BONE_SAMPLES = 16  # visibility tests along each bone


def joint_colors(num_joints: int) -> np.ndarray:
    """(J, 3) distinct colours in [0, 1]: golden-ratio hues, alternating saturation and value.

    Neighbouring indices (often parent and child) land far apart on the hue circle, so adjacent
    regions of a weight map stay tellable apart.
    """
    j = np.arange(num_joints)
    h = (j * 0.618034) % 1.0
    s = np.where(j % 2 == 0, 0.85, 0.55)
    v = np.where(j % 3 == 2, 0.7, 0.95)
    k = (np.array([5.0, 3.0, 1.0])[None] + h[:, None] * 6) % 6
    return v[:, None] - (v * s)[:, None] * np.clip(np.minimum(k, 4 - k), 0, 1)


def weight_panel(mesh, weights: np.ndarray, view: View, buffers: RenderBuffers, colors: np.ndarray) -> Image.Image:
    """The weights as a colour map: each pixel the interpolated ``weights @ colors``, shaded like the rendering.

    Args:
        mesh: the mesh the buffers were rendered from.
        weights: (V, J) weights (rows normalized here; an unweighted vertex is grey).
        view: the buffers' view.
        buffers: `render_buffers` of ``mesh`` from ``view``, with colour.
        colors: (J, 3) joint colours in [0, 1].

    Returns:
        An RGB image of ``view.size`` (white background).
    """
    w = np.asarray(weights, np.float64)
    total = w.sum(1, keepdims=True)
    vc = np.where(total > 1e-8, (w / np.maximum(total, 1e-8)) @ colors, _ALBEDO)
    F = np.asarray(mesh.faces)
    rows, cols = np.nonzero(buffers.face_id >= 0)
    tri = F[buffers.face_id[rows, cols]]  # (N, 3) corners of each covered pixel's face
    bary = _barycentric(view, np.asarray(mesh.vertices), tri, cols + 0.5, rows + 0.5)
    rgb = np.einsum("nk,nkc->nc", bary, vc[tri])
    # The rendering's lightness is the lighting: scaled so its brightest few percent are full colour, with a
    # floor that keeps the dark sides' colours readable.
    light = buffers.color[rows, cols].astype(np.float64).mean(1)
    light /= max(float(np.percentile(light, 97)), 1.0) if len(light) else 1.0
    rgb *= np.clip(0.3 + 0.7 * light, 0.0, 1.0)[:, None]
    out = np.full((view.size, view.size, 3), 255, np.uint8)
    out[rows, cols] = np.clip(rgb * 255 + 0.5, 0, 255).astype(np.uint8)
    return Image.fromarray(out)


def _barycentric(view: View, V: np.ndarray, tri: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """(N, 3) barycentric coordinates of pixel centres ``(px, py)`` in their faces ``tri``, summing to 1."""
    uv, z = view.project_pixels(V)
    a, b, c = uv[tri[:, 0]], uv[tri[:, 1]], uv[tri[:, 2]]
    e1, e2 = b - a, c - a
    qx, qy = px - a[:, 0], py - a[:, 1]
    area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    area = np.where(np.abs(area) > 1e-12, area, 1e-12)
    w1 = (qx * e2[:, 1] - qy * e2[:, 0]) / area
    w2 = (e1[:, 0] * qy - e1[:, 1] * qx) / area
    bary = np.clip(np.stack([1 - w1 - w2, w1, w2], 1), 0.0, 1.0)
    if view.projection == "perspective":  # screen-space weights over depth are the perspective-correct ones
        bary = bary / z[tri]
    return bary / np.maximum(bary.sum(1, keepdims=True), 1e-12)


def skeleton_panel(background: np.ndarray, skeleton, view: View, buffers: RenderBuffers) -> Image.Image:
    """``skeleton`` drawn over ``background``: bones as lines, joints as dots, hidden parts lighter.

    Args:
        background: (S, S, 3) uint8 rendering of the view.
        skeleton: a `viprig.Skeleton` in the mesh frame.
        view: the view.
        buffers: its render buffers (for the visibility of joints and points along the bones).

    Returns:
        An RGB image.
    """
    img = Image.fromarray(background).convert("RGB")
    draw = ImageDraw.Draw(img)
    joints = np.asarray(skeleton.joints, np.float64)
    scale = view.size / PANEL
    width, radius = max(1, round(2 * scale)), 2.5 * scale
    t = np.linspace(0.0, 1.0, _BONE_SAMPLES + 1)
    for p, c in skeleton.bones:
        pts = joints[p] + t[:, None] * (joints[c] - joints[p])
        uv, _, vis = view.project(pts, buffers)
        for k in range(_BONE_SAMPLES):  # a piece is hidden when both of its ends are
            colour = BONE if vis[k] or vis[k + 1] else _faded(BONE)
            draw.line([tuple(uv[k]), tuple(uv[k + 1])], fill=colour, width=width)
    uv, _, vis = view.project(joints, buffers)
    for j in np.argsort(vis, kind="stable"):  # visible joints last, on top
        r = radius * (1.6 if j == skeleton.root else 1.0)
        x, y = uv[j]
        draw.ellipse([x - r, y - r, x + r, y + r], fill=JOINT if vis[j] else _faded(JOINT))
    return img


def _faded(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    return tuple(int(round(c + FADE * (255 - c))) for c in rgb)


def case_panels(skeleton_rigger, skinning_rigger, case, size: int = PANEL) -> tuple[list[Image.Image], list[str], dict]:
    """The five panels of one case, their labels and the numbers on them.

    Args:
        skeleton_rigger: a `viprig.Rigger` whose skeleton model makes the auto rig.
        skinning_rigger: a `viprig.Rigger` whose skinning model makes panel 5.
        case: a `viprig.bench.cases.Case` (mesh, artist skeleton and weights).
        size: panel side in pixels.

    Returns:
        (panels, labels, ``{"name", "kind", "joints", "cd_j2j", "l1_bone_heat", "l1_learned"}``); a number is
        None when its method failed.
    """
    from ..baselines import bone_heat_weights

    mesh, artist = case.mesh, case.skeleton
    try:
        auto = skeleton_rigger.generate_skeleton(mesh)  # no prompt: the skeleton model alone
        cd = metrics.skeleton_cd(auto, artist)["j2j"]
    except RigError:
        auto, cd = None, None
    # The artist skeleton picks the direction; the zoom takes in the auto rig too, so none of its errors is cut off.
    view, _ = select_view(mesh, artist, size=size, fit=False)
    keep = [np.asarray(mesh.vertices), artist.joints] + ([] if auto is None else [auto.joints])
    view = view.fitted(np.concatenate(keep))
    buffers = render_buffers(mesh, view)
    colors = joint_colors(artist.num_joints)
    maps = {"bone heat": bone_heat_weights(mesh.vertices, mesh.faces, artist)}
    try:
        maps["learned skinning"] = skinning_rigger.predict_skinning(mesh, artist)  # no prompt: the skinning model alone
    except RigError:
        maps["learned skinning"] = None
    l1 = {k: None if w is None else metrics.skinning_prl(w, case.weights)["l1"] for k, w in maps.items()}
    blank = Image.fromarray(buffers.color)
    panels = [
        blank if auto is None else skeleton_panel(buffers.color, auto, view, buffers),
        skeleton_panel(buffers.color, artist, view, buffers),
        weight_panel(mesh, case.weights, view, buffers, colors),
        *(blank if w is None else weight_panel(mesh, w, view, buffers, colors) for w in maps.values()),
    ]
    labels = [
        "auto rig: " + ("failed" if auto is None else f"CD-J2J = {cd:.1f} %, {auto.num_joints} joints"),
        f"artist skeleton: {artist.num_joints} joints",
        "artist weights",
        *(f"{k}: " + ("failed" if v is None else f"L1 = {v:.3f}") for k, v in l1.items()),
    ]
    numbers = {"name": case.name, "kind": case.kind, "joints": artist.num_joints, "cd_j2j": cd,
               "l1_bone_heat": l1["bone heat"], "l1_learned": l1["learned skinning"]}  # fmt: skip
    return panels, labels, numbers


def real_rig_figure(skeleton_rigger, skinning_rigger, cases: Sequence, path: str | Path, *, size: int = PANEL) -> list:
    """Compose the figure: one row per case (a title strip, then five labelled panels) into one PNG.

    Args:
        skeleton_rigger: `viprig.Rigger` for the auto rig (panel 1).
        skinning_rigger: `viprig.Rigger` for the learned weights (panel 5).
        cases: the cases, one row each.
        path: the PNG to write (folders are made).
        size: panel side in pixels.

    Returns:
        The per-row numbers (see `case_panels`), in row order.
    """
    font = ImageFont.load_default(size=12)
    title_font = ImageFont.load_default(size=14)
    row_h = TITLE_H + LABEL_H + size
    sheet = Image.new("RGB", (5 * size, row_h * len(cases)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    rows = []
    for r, case in enumerate(cases):
        panels, labels, numbers = case_panels(skeleton_rigger, skinning_rigger, case, size)
        top = r * row_h
        title = f"{case.name} ({case.kind or 'no kind'}), {len(case.mesh.vertices):,} vertices"
        draw.text((4, top + 2), title, fill=(0, 0, 0), font=title_font)
        for c, (panel, label) in enumerate(zip(panels, labels)):
            draw.text((c * size + 4, top + TITLE_H + 1), label, fill=(60, 60, 60), font=font)
            sheet.paste(panel, (c * size, top + TITLE_H + LABEL_H))
        draw.line([(0, top + row_h - 1), (5 * size, top + row_h - 1)], fill=(210, 210, 210))
        rows.append(numbers)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # An adaptive 256-colour palette keeps the sheet a few hundred kB; shading and maps survive it.
    sheet.quantize(256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
    return rows


def load_riggers(weights=None, skeleton_backbone=None, skinning_backbone=None) -> tuple:
    """The (skeleton, skinning) riggers: ``viprig.load(weights)``, either stage replaced by a bare backbone.

    Args:
        weights: a checkpoints folder (None: the shipped ``assets/checkpoints``).
        skeleton_backbone: a `SkeletonBackbone` folder for the auto rig instead of the folder's generator.
        skinning_backbone: a `SkinningBackbone` folder for panel 5 (one with ``config.prior`` works as is).

    Returns:
        (skeleton rigger, skinning rigger).
    """
    from ..hub import load_pretrained
    from ..models.skinning_backbone import SkinningBackbone
    from ..pipeline import Rigger, load, load_skeleton_model

    base = load(weights)
    skeleton = skinning = base
    if skeleton_backbone is not None:
        skeleton = Rigger(skeleton_model=load_skeleton_model(skeleton_backbone), config=base.config)
    if skinning_backbone is not None:
        skinning = Rigger(skinning_model=load_pretrained(SkinningBackbone, skinning_backbone), config=base.config)
    return skeleton, skinning


def main(argv: list[str] | None = None) -> None:
    """Command line: write the figure and print each row's numbers."""
    from .cases import real_cases

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/figures/real_rigs.png")
    ap.add_argument("--weights", default=None, help="checkpoints folder (default: the shipped assets/checkpoints)")
    ap.add_argument("--skeleton-backbone", default=None, help="a skeleton-backbone folder for the auto rig")
    ap.add_argument("--skinning-backbone", default=None, help="a skinning-backbone folder for the learned weights")
    ap.add_argument("--names", nargs="+", default=list(DEFAULT_NAMES), help="real rigs to show, one row each")
    ap.add_argument("--size", type=int, default=PANEL, help="panel side in pixels")
    args = ap.parse_args(argv)
    by_name = {c.name: c for c in real_cases()}
    missing = [n for n in args.names if n not in by_name]
    if missing:
        raise SystemExit(f"no real rig named {', '.join(missing)}; have {', '.join(sorted(by_name))}")
    riggers = load_riggers(args.weights, args.skeleton_backbone, args.skinning_backbone)
    rows = real_rig_figure(*riggers, [by_name[n] for n in args.names], args.out, size=args.size)
    for row in rows:
        print(row)
    print(args.out)


if __name__ == "__main__":
    main()
