"""`viprig.bench.figures`: the real-rig figure's panels and grid, on toy rigs with tiny random models (CPU)."""

from __future__ import annotations

import numpy as np
import torch
from _tiny_models import tiny_config, tiny_generator
from _toy import cross, toy_rig
from PIL import Image

from viprig.baselines import bone_heat_weights
from viprig.bench.cases import Case
from viprig.bench.figures import LABEL_H, TITLE_H, case_panels, joint_colors, real_rig_figure, weight_panel
from viprig.models.skinning_backbone import SkinningBackbone
from viprig.pipeline import PipelineConfig, Rigger
from viprig.render import render_buffers
from viprig.view_select import select_view

SIZE = 64  # small panels: the test checks the layout and the colouring, not the looks


def _cases() -> list[Case]:
    rig = toy_rig()
    mesh, sk = cross()
    v = np.asarray(mesh.vertices)
    nearest = np.linalg.norm(v[:, None] - sk.joints[None], axis=2).argmin(1)
    nearest[np.abs(v[:, 0]) > 0.3] = 2  # an "artist" who gives both arms to the chest: bone heat gives the hands
    w = np.eye(sk.num_joints)[nearest]
    return [
        Case("toy", rig.mesh, rig.skeleton, rig.weights, [rig.skeleton], 0, kind="toy"),
        Case("cross", mesh, sk, w, [sk], 0, kind="toy"),
    ]


def test_joint_colors_are_distinct_and_in_range():
    c = joint_colors(50)
    assert c.shape == (50, 3) and c.min() >= 0 and c.max() <= 1
    assert len({tuple(np.round(x, 3)) for x in c}) == 50


def test_weight_panel_changes_exactly_where_the_weights_do():
    rig = toy_rig()
    view, _ = select_view(rig.mesh, rig.skeleton, size=SIZE)
    buffers = render_buffers(rig.mesh, view)
    colors = joint_colors(3)
    y = np.asarray(rig.mesh.vertices)[:, 1]
    changed = rig.weights.copy()
    changed[y > 0.5] = [0.0, 0.0, 1.0]  # the top of the tube goes to the tip joint
    a, b = (np.asarray(weight_panel(rig.mesh, w, view, buffers, colors), np.int64) for w in (rig.weights, changed))
    assert (a[~buffers.mask] == 255).all()  # background stays white
    corners = y[np.asarray(rig.mesh.faces)[buffers.face_id]]  # (S, S, 3) heights of each pixel's face corners
    low, high = buffers.mask & (corners.max(-1) < 0.5), buffers.mask & (corners.min(-1) > 0.5)
    assert low.any() and high.any()
    np.testing.assert_array_equal(a[low], b[low])  # no corner changed: the same pixels
    assert (np.abs(a[high] - b[high]).sum(-1) > 30).mean() > 0.9  # every corner changed: other colours


class _Echo:
    """A skinning "model" that returns the artist's weights: panel 5 must then be panel 3, pixel for pixel."""

    def __init__(self, cases: list[Case]):
        self.weights = {id(c.mesh): c.weights for c in cases}

    def predict_skinning(self, mesh, skeleton) -> np.ndarray:
        return self.weights[id(mesh)]


def test_learned_skinning_runs_through_the_rigger():
    torch.manual_seed(0)
    case = _cases()[1]
    rigger = Rigger(skinning_model=SkinningBackbone(tiny_config().backbone).eval())
    numbers = case_panels(Rigger(), rigger, case, SIZE)[2]
    assert numbers["cd_j2j"] is None  # no skeleton weights: the auto rig fails, the panel says so
    assert 0 <= numbers["l1_learned"] <= 2


def test_figure_has_the_panel_grid_and_its_numbers(tmp_path):
    torch.manual_seed(0)
    skeleton = Rigger(skeleton_model=tiny_generator(), config=PipelineConfig(max_joints=8))
    cases = _cases()
    skinning = _Echo(cases)
    path = tmp_path / "figure.png"
    rows = real_rig_figure(skeleton, skinning, cases, path, size=SIZE)
    row_h = TITLE_H + LABEL_H + SIZE
    img = np.asarray(Image.open(path).convert("RGB"), np.int64)
    assert img.shape == (row_h * len(cases), 5 * SIZE, 3)
    assert [r["name"] for r in rows] == ["toy", "cross"]
    for r, case in zip(rows, cases):
        assert r["cd_j2j"] is None or r["cd_j2j"] >= 0
        assert r["l1_learned"] == 0
        want = bone_heat_weights(case.mesh.vertices, case.mesh.faces, case.skeleton)
        assert abs(r["l1_bone_heat"] - np.abs(want - case.weights).sum(1).mean()) < 1e-4
    # On the cross the artist's arms and bone heat's differ: so do panels 3 and 4; 3 and 5 share their colours.
    top = row_h + TITLE_H + LABEL_H
    artist, heat, echo = (img[top : top + SIZE, c * SIZE : (c + 1) * SIZE] for c in (2, 3, 4))
    fg = (artist < 250).any(-1)
    assert fg.mean() > 0.05
    np.testing.assert_array_equal(artist, echo)
    assert (np.abs(artist - heat).sum(-1)[fg] > 30).mean() > 0.2


def test_backbone_folders_replace_either_stage(tmp_path):
    from _tiny_models import tiny_backbone_config

    from viprig.bench.figures import load_riggers
    from viprig.hub import save_pretrained
    from viprig.models.skeleton_backbone import SkeletonBackbone
    from viprig.models.skeleton_generator import SkeletonGenerator

    torch.manual_seed(0)
    skel_cfg, skin_cfg = tiny_backbone_config(), tiny_config().backbone
    save_pretrained(SkeletonBackbone(skel_cfg), skel_cfg, tmp_path / "skel")
    save_pretrained(SkinningBackbone(skin_cfg), skin_cfg, tmp_path / "skin")
    (tmp_path / "empty").mkdir()
    skeleton, skinning = load_riggers(tmp_path / "empty", tmp_path / "skel", tmp_path / "skin")
    assert isinstance(skeleton.skeleton_model, SkeletonGenerator) and skeleton.skinning_model is None
    assert isinstance(skinning.skinning_model, SkinningBackbone) and skinning.skeleton_model is None
