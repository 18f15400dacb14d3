"""Skeletal and rigidity prompts, reading drawings, lifting rigidity back to vertices, the prompt cache."""

from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image, ImageDraw

from viprig.errors import RigError
from viprig.prompts import (
    BONE_COLOR,
    JOINT_COLOR,
    RIGIDITY_COLORS,
    Perturbation,
    lift_rigidity,
    read_rigidity_drawing,
    read_skeleton_drawing,
    rigidity_levels,
    rigidity_prompt,
    rigidity_strokes,
    skeleton_prompt,
    strokes_from_skeleton,
)
from viprig.prompts.dataset import cache_prompts, load_prompt_cache, prompt_pairs
from viprig.prompts.gallery import biped
from viprig.render import render_buffers
from viprig.view import View


@pytest.fixture(scope="module")
def character():
    mesh, skel, w = biped(max_edge=0.1)
    view = View.canonical("front").fitted(np.concatenate([mesh.vertices, skel.joints]))
    return mesh, skel, w, view, render_buffers(mesh, view)


def test_skeleton_prompt_draws_joints_and_bones(character):
    mesh, skel, _, view, buf = character
    img = np.asarray(skeleton_prompt(mesh, skel, view, buffers=buf))
    assert img.shape == (view.size, view.size, 3)
    uv, _, _ = view.project(skel.joints)
    for u, v in uv.astype(int):
        assert tuple(img[v, u]) == JOINT_COLOR
    a, b = uv[skel.bones[0, 0]], uv[skel.bones[0, 1]]
    mid = ((a + b) / 2).astype(int)
    assert tuple(img[mid[1], mid[0]]) in (BONE_COLOR, JOINT_COLOR)
    layer = np.asarray(strokes_from_skeleton(skel, view))
    assert set(np.unique(layer[..., 3])) <= {0, 255}
    colors = {tuple(c) for c in layer[layer[..., 3] == 255][:, :3]}
    assert colors <= {JOINT_COLOR, BONE_COLOR}


def test_perturbed_prompts_are_deterministic_per_seed(character):
    mesh, skel, w, view, buf = character
    a = np.asarray(skeleton_prompt(mesh, skel, view, perturb=3, buffers=buf))
    b = np.asarray(skeleton_prompt(mesh, skel, view, perturb=Perturbation(seed=3), buffers=buf))
    c = np.asarray(skeleton_prompt(mesh, skel, view, perturb=4, buffers=buf))
    clean = np.asarray(skeleton_prompt(mesh, skel, view, buffers=buf))
    assert np.array_equal(a, b) and not np.array_equal(a, c) and not np.array_equal(a, clean)
    r1 = np.asarray(rigidity_prompt(mesh, w, view, perturb=5, buffers=buf))
    r2 = np.asarray(rigidity_prompt(mesh, w, view, perturb=5, buffers=buf))
    assert np.array_equal(r1, r2)


def test_rigidity_levels_extremes():
    onehot = np.eye(6, dtype=np.float32)[np.arange(50) % 6]
    assert (rigidity_levels(onehot) == 0).all()
    assert (rigidity_levels(np.full((50, 6), 1 / 6)) == 2).all()
    assert (rigidity_levels(np.ones((5, 1))) == 0).all()  # J = 1: entropy 0
    assert rigidity_levels(np.array([[0.96, 0.04] + [0.0] * 18])).item() == 1  # a slight blend
    with pytest.raises(RigError):
        rigidity_levels(np.ones(5))
    with pytest.raises(RigError):
        rigidity_levels(-np.ones((3, 2)))


def test_rigidity_prompt_paints_only_the_surface(character):
    mesh, _, w, view, buf = character
    img = np.asarray(rigidity_prompt(mesh, w, view, buffers=buf)).astype(int)
    assert _saturated(img[~buf.mask]).mean() == 0  # off the mesh only white and pyrender's grey edge fringe
    fg = img[buf.mask]
    assert ((fg.max(1) - fg.min(1)) > 100).mean() > 0.99  # saturated paint everywhere on the mesh
    with pytest.raises(RigError, match="one row per vertex"):
        rigidity_prompt(mesh, w[:-1], view, buffers=buf)


def test_lifting_a_painted_prompt_recovers_levels(character):
    mesh, _, w, view, buf = character
    levels = rigidity_levels(w)
    assert len(np.unique(levels)) == 3
    lifted = lift_rigidity(rigidity_prompt(mesh, w, view, buffers=buf), mesh, view)
    seen = lifted >= 0
    assert seen.mean() > 0.2
    assert (lifted[seen] == levels[seen]).mean() >= 0.95
    # The flat stroke layer the app puts on the pad lifts the same way.
    layer = rigidity_strokes(mesh, w, view, size=448)
    lifted2 = lift_rigidity(layer, mesh, view)
    assert (lifted2[seen] == levels[seen]).mean() >= 0.95


def _saturated(rgb):
    return (rgb.max(-1) - rgb.min(-1)) > 0.5 * np.maximum(rgb.max(-1), 1)


def _stroke_layer(size=512, width=3):
    layer = Image.new("RGBA", (size, size), (0, 0, 0, 0))
    d = ImageDraw.Draw(layer)
    lines = [((60, 100), (450, 100)), ((100, 60), (100, 450)), ((150, 150), (420, 400))]
    for a, b in lines:
        d.line([a, b], fill=(*BONE_COLOR, 255), width=width)
    for x, y in [(300, 300), (60, 100)]:
        d.ellipse([x - 4, y - 4, x + 4, y + 4], fill=(*JOINT_COLOR, 255))
    return layer, lines


def test_reading_a_512_stroke_layer_keeps_thin_strokes():
    layer, lines = _stroke_layer()
    out = np.asarray(read_skeleton_drawing(layer, background=Image.new("RGB", (224, 224), (180, 180, 180))))
    assert out.shape == (224, 224, 3)
    green = (out == BONE_COLOR).all(-1)
    s = 224 / 512
    for a, b in lines:
        for t in np.linspace(0.1, 0.9, 15):
            x, y = (np.array(a) + t * (np.array(b) - np.array(a))) * s
            r, c = int(y), int(x)
            near = (out[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2] != (180, 180, 180)).any()
            assert near, (a, b, t)
    assert green.sum() > 0.8 * sum(np.hypot(*np.subtract(b, a)) * s for a, b in lines)
    assert (out == JOINT_COLOR).all(-1)[int(300 * s), int(300 * s)]
    colors = {tuple(c) for c in out.reshape(-1, 3)}
    assert colors <= {(180, 180, 180), BONE_COLOR, JOINT_COLOR}


def test_reading_the_editor_dict_and_composites(character):
    mesh, skel, _, view, buf = character
    bg = Image.fromarray(buf.color).resize((600, 600))
    layer = strokes_from_skeleton(skel, view, 600)
    comp = Image.alpha_composite(bg.convert("RGBA"), layer)
    ref = np.asarray(skeleton_prompt(mesh, skel, view, buffers=buf))
    for drawing in (
        {"background": np.asarray(bg), "layers": [np.asarray(layer)], "composite": np.asarray(comp)},
        {"background": bg, "layers": [], "composite": comp},  # no layers: strokes = composite minus background
        comp.convert("RGB"),  # a bare composite
    ):
        out = np.asarray(read_skeleton_drawing(drawing, size=view.size))
        red_ref, red_out = (ref == JOINT_COLOR).all(-1), (out == JOINT_COLOR).all(-1)
        assert (red_ref & red_out).sum() > 0.7 * red_ref.sum()
    same = np.asarray(read_skeleton_drawing(Image.fromarray(ref), size=view.size))
    assert (same == ref).all(-1).mean() > 0.99


def test_drawing_validation():
    blank = np.zeros((512, 512, 4), np.uint8)
    with pytest.raises(RigError, match="(?i)nothing drawn.*auto rig"):
        read_skeleton_drawing(blank)
    bg = np.full((512, 512, 3), 200, np.uint8)
    with pytest.raises(RigError, match="(?i)nothing drawn"):
        read_skeleton_drawing({"background": bg, "layers": [], "composite": bg})
    odd = blank.copy()
    odd[100:140, 100:140] = (128, 0, 255, 255)  # purple: no brush has it
    with pytest.raises(RigError, match=r"palette.*\(255, 0, 0\)"):
        read_skeleton_drawing(odd)
    with pytest.raises(RigError, match="square"):
        read_skeleton_drawing(np.zeros((300, 200, 4), np.uint8) + np.array([255, 0, 0, 255], np.uint8))
    with pytest.raises(RigError):
        read_skeleton_drawing(np.zeros((4, 4, 4, 4)))
    grey = Image.new("L", (256, 256), 128)  # converted, then found empty
    with pytest.raises(RigError, match="(?i)nothing drawn"):
        read_skeleton_drawing(grey)
    with pytest.raises(RigError, match="(?i)nothing painted"):
        read_rigidity_drawing(blank)


def test_reading_a_rigidity_painting(character):
    mesh, _, _, view, buf = character
    layer = np.zeros((512, 512, 4), np.uint8)
    layer[:, :256] = (*RIGIDITY_COLORS[0], 255)  # left half rigid, right half flexible, paint everywhere
    layer[:, 256:] = (*RIGIDITY_COLORS[2], 255)
    bg = Image.fromarray(buf.color)
    out = np.asarray(read_rigidity_drawing(layer, background=bg, size=view.size)).astype(int)
    assert _saturated(out[~buf.mask]).mean() < 0.01  # paint off the mesh is dropped (bar the edge fringe)
    left, right = buf.mask.copy(), buf.mask.copy()
    left[:, view.size // 2 :] = False
    right[:, : view.size // 2] = False
    assert (out[left][:, 0] > out[left][:, 2]).mean() > 0.98 and (out[right][:, 2] > out[right][:, 0]).mean() > 0.98
    lifted = lift_rigidity({"background": bg, "layers": [layer], "composite": None}, mesh, view)
    x = np.asarray(mesh.vertices)[:, 0]
    seen = lifted >= 0
    assert (lifted[seen & (x < -0.1)] == 0).mean() > 0.95 and (lifted[seen & (x > 0.1)] == 2).mean() > 0.95


def test_prompt_pairs_and_cache(tmp_path, character):
    mesh, skel, w, _, _ = character
    sample = SimpleNamespace(mesh=mesh, skeleton=skel, weights=w, character="biped", variant="compact", style="soft")
    view, sk, rg = prompt_pairs(sample, seed=1)
    view2, sk2, _ = prompt_pairs(sample, seed=1)
    assert view == view2 and np.array_equal(np.asarray(sk), np.asarray(sk2))
    assert sk.size == rg.size == (224, 224)
    paths = cache_prompts(tmp_path, loader=lambda d: [sample], seeds=(None, 1))
    assert len(paths) == 1 and paths[0].exists()
    d = load_prompt_cache(paths[0])
    assert d["skeletal"].shape == (2, 224, 224, 3) and d["skeletal"].dtype == np.uint8
    assert d["view"] == view and np.array_equal(d["skeletal"][1], np.asarray(sk))
    mtime = paths[0].stat().st_mtime_ns
    cache_prompts(tmp_path, loader=lambda d: [sample], seeds=(None, 1))
    assert paths[0].stat().st_mtime_ns == mtime  # cached: not rewritten
