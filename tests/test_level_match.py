"""Level matching (`viprig.models.level_match`): per-point temperatures that enforce the painted rigidity level."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from viprig.models.level_match import LEVEL_BANDS, match_levels, normalized_entropy, spread_levels
from viprig.models.skinning_predictor import SkinningPredictor
from viprig.skeleton import Skeleton


def _entropy(w: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return normalized_entropy(np.log(np.asarray(w, np.float64)))


def random_rows(n: int = 400, J: int = 8, seed: int = 0) -> np.ndarray:
    """Rows from one-hot-ish to even, a few with pruned (zero) joints."""
    rng = np.random.default_rng(seed)
    w = np.exp(rng.normal(size=(n, J)) * rng.uniform(0.1, 6.0, (n, 1)))
    w[: n // 4, -3:] = 0.0
    return (w / w.sum(1, keepdims=True)).astype(np.float32)


def test_normalized_entropy_on_hand_computed_rows():
    w = np.array([[1, 0, 0, 0], [0.25, 0.25, 0.25, 0.25], [0.5, 0.5, 0, 0]])
    np.testing.assert_allclose(_entropy(w), [0.0, 1.0, np.log(2) / np.log(4)], atol=1e-12)
    assert _entropy(np.ones((3, 1))).tolist() == [0.0, 0.0, 0.0]


def test_rows_land_in_their_band_and_keep_order_zeros_and_sums():
    w = random_rows()
    levels = np.random.default_rng(1).integers(-1, 3, len(w))
    out = match_levels(w, levels)
    h_in, h_out = _entropy(w), _entropy(out)
    np.testing.assert_allclose(out.sum(1), 1, atol=1e-5)
    assert (out[w == 0] == 0).all()  # a pruned joint stays pruned
    assert (out.argmax(1) == w.argmax(1)).all()  # a temperature never changes the strongest joint
    for level, (low, high) in enumerate(LEVEL_BANDS):
        sel = levels == level
        inside = sel & (h_in >= low) & (h_in <= high)
        np.testing.assert_array_equal(out[inside], w[inside])
        # rows outside their band end on its nearest edge, unless their support cannot reach it
        reach = sel & ~inside & (h_in > high) | (sel & (h_in < low) & ((w > 0).sum(1) > 1))
        edge = np.where(h_in > high, high, low)
        assert reach.any() and np.abs(h_out[reach] - edge[reach]).max() < 1e-4
    np.testing.assert_array_equal(out[levels == -1], w[levels == -1])


def test_a_changed_level_changes_only_its_rows():
    """Edit locality by construction: the weights of points whose paint did not change stay exactly the same."""
    w = random_rows(seed=2)
    before = np.full(len(w), 2)
    after = before.copy()
    after[50:80] = 0
    a, b = match_levels(w, before), match_levels(w, after)
    changed = np.nonzero((a != b).any(1))[0]
    assert set(changed) <= set(range(50, 80)) and len(changed) > 0
    assert (_entropy(b[50:80]) <= LEVEL_BANDS[0][1] + 1e-4).all()


def test_a_blend_painted_over_a_pruned_single_joint_is_matched_on_the_unpruned_row():
    raw = np.array([[0.97, 0.02, 0.01], [0.97, 0.02, 0.01]], np.float32)
    pruned = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], np.float32)
    out = match_levels(pruned, np.array([2, 0]), unpruned_log=np.log(raw))
    assert abs(_entropy(out[:1])[0] - LEVEL_BANDS[2][0]) < 1e-4 and out[1].tolist() == [1.0, 0.0, 0.0]
    np.testing.assert_array_equal(match_levels(pruned, np.array([2, 0])), pruned)  # without it: nothing to blend


def test_one_joint_and_bad_shapes():
    w = np.ones((5, 1), np.float32)
    np.testing.assert_array_equal(match_levels(w, np.zeros(5, int)), w)
    with pytest.raises(ValueError, match="levels"):
        match_levels(random_rows(10), np.zeros(9, int))


def test_hidden_points_take_the_nearest_visible_level_and_unpainted_stays_unpainted():
    points = np.array([[0, 0, 0], [1, 0, 0], [5, 0, 0], [0, 0.1, 0], [1, 0.1, 0], [5, 0.1, 0]], float)
    levels = np.array([0, 2, -1, -1, -1, -1])  # visible: the first three (the third unpainted)
    visible = np.array([1, 1, 1, 0, 0, 0], bool)
    assert spread_levels(points, levels, visible).tolist() == [0, 2, -1, 0, 2, -1]
    assert spread_levels(points, levels, np.ones(6, bool)).tolist() == levels.tolist()


def _tube_case(weights: str):
    import trimesh
    from _toy import tube

    from viprig.prompts import rigidity_prompt
    from viprig.view_select import select_view

    V, F = tube(n_rings=16, n_sides=10, radius=0.15)
    mesh = trimesh.Trimesh(V, F, process=False)
    sk = Skeleton(np.stack([np.zeros(3), np.linspace(-0.8, 0.8, 3), np.zeros(3)], 1), np.arange(3) - 1)
    view = select_view(mesh, sk)[0]
    if weights == "rigid":  # every vertex owned by its nearest joint: the whole surface painted rigid
        d = ((V[:, None] - sk.joints[None]) ** 2).sum(-1)
        w = np.eye(3)[d.argmin(1)]
    else:  # an even blend everywhere: painted flexible
        w = np.full((len(V), 3), 1 / 3)
    return mesh, sk, view, rigidity_prompt(mesh, w, view)


@pytest.mark.parametrize("painted", ["rigid", "flexible"])
def test_rigger_gives_what_was_painted(painted):
    """A level-matching predictor returns rigid weights where rigid was painted and blended where flexible was."""
    from _tiny_models import VIS_DIM, tiny_config

    from viprig.models.visual_encoder import VisualEncoder, VisualEncoderConfig
    from viprig.pipeline import PipelineConfig, Rigger
    from viprig.prompts import rigidity_levels

    mesh, sk, view, prompt = _tube_case(painted)
    vis = VisualEncoder(VisualEncoderConfig(hidden_size=VIS_DIM, num_layers=1, heads=2)).eval()
    want = 0 if painted == "rigid" else 2
    got = {}
    for match in (False, True):
        torch.manual_seed(0)
        cfg = tiny_config("explicit")
        cfg.backbone.shape.num_points = 64
        m = SkinningPredictor(cfg).eval()
        # the opposite of what is painted: even blends for rigid paint, one-hot rows (pruned to one joint) for flexible
        m.backbone.logit_scale.data.fill_(0.3 if painted == "rigid" else 1e3)
        rigger = Rigger(skinning_model=m, visual_encoder=vis, config=PipelineConfig(level_match=match))
        w = rigger.predict_skinning(mesh, sk, prompt, view)
        np.testing.assert_allclose(w.sum(1), 1, atol=1e-5)
        got[match] = np.mean(rigidity_levels(w) == want)
    assert got[True] >= 0.95 and got[False] < 0.05  # the hidden side follows the painted one through spread_levels


def test_level_bands_travel_in_the_pipeline_config(tmp_path):
    """The level bands are an inference option: saved in pipeline.json beside the weights, read back by load."""
    from viprig.hub import save_config_file
    from viprig.pipeline import PIPELINE_CONFIG, PipelineConfig, load

    bands = ((0.0, 0.01), (0.05, 0.2), (0.25, 1.0))
    save_config_file(PipelineConfig(level_bands=bands, level_match=False), tmp_path / PIPELINE_CONFIG)
    back = load(tmp_path).config
    assert back.level_bands == bands and not back.level_match and back.sketch_guidance


@pytest.mark.exact
def test_bench_row_for_the_backbone_with_level_matching_is_the_backbone():
    from _tiny_models import batch, tiny_config

    from viprig.bench.skinning import fresh_adapters

    torch.manual_seed(0)
    m = SkinningPredictor(tiny_config("explicit")).eval()
    torch.nn.init.normal_(m.gamma_head.mlp[-1].weight)  # a trained head: not the identity
    alone = fresh_adapters(m)
    pts, joints, hops, mask, lat, tokens = batch()
    with torch.no_grad():
        base = m.backbone(pts, joints, hops, mask, lat)
        assert torch.equal(alone(pts, joints, hops, mask, lat, tokens), base)  # nothing learned: the backbone
        assert not torch.equal(m(pts, joints, hops, mask, lat, tokens), base)
