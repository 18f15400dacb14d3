"""The stage-1 counterfactual benchmark (`viprig.bench.prompt_path`) on a tiny generator: fresh adapters read
nothing, so every prompt scores exactly as the backbone; opened gates make the score depend on the strokes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _tiny_models import MEDIA_DIM, tiny_generator
from _toy import cross

from viprig import Skeleton
from viprig.bench import prompt_path as pp
from viprig.bench.cases import Case
from viprig.models.visual_encoder import VisualEncoder, VisualEncoderConfig
from viprig.pipeline import Rigger

torch.set_num_threads(1)


def _case() -> Case:
    mesh, sk = cross()
    no_head = Skeleton(sk.joints[:5], sk.parents[:5])  # a second valid rig of the mesh: the head joint left out
    return Case(name="cross", mesh=mesh, skeleton=sk, weights=np.zeros((len(mesh.vertices), 6)), variants=[sk, no_head],
                target=0)  # fmt: skip


def _rigger(gen) -> Rigger:
    torch.manual_seed(0)
    vis = VisualEncoder(VisualEncoderConfig(hidden_size=MEDIA_DIM, num_layers=1, heads=2)).eval()
    return Rigger(skeleton_model=gen, visual_encoder=vis)


@pytest.mark.parametrize("kw", [{}, {"spatial": True, "sketch_read": True}])
def test_fresh_adapters_score_every_prompt_as_the_backbone(kw):
    nll = pp.case_nll(_rigger(tiny_generator("full", **kw)), _case())
    assert set(nll) == set(pp.INPUTS)
    for k in pp.INPUTS:
        assert nll[k] == pytest.approx(nll["backbone"], abs=1e-6), k


def test_open_gates_make_the_score_depend_on_the_strokes():
    gen = tiny_generator("full", spatial=True, sketch_read=True)
    with torch.no_grad():
        for name, p in gen.named_parameters():
            if name.endswith(("alpha", "beta")):
                p.fill_(1.0)
    nll = pp.case_nll(_rigger(gen), _case())
    assert abs(nll["matching"] - nll["blank"]) > 1e-4 and abs(nll["matching"] - nll["other variant"]) > 1e-4
    assert nll["backbone"] == pp.case_nll(_rigger(tiny_generator("full")), _case())["backbone"]  # same frozen part


def test_evaluate_skips_single_rig_meshes_and_tabulates_the_gap():
    single = _case()
    single.variants, single.target = [single.skeleton], 0
    res = pp.evaluate({"fresh": _rigger(tiny_generator("full"))}, [_case(), single], "t")
    assert res["fresh"]["n"] == 1 and res["fresh"]["gap"] == pytest.approx(0.0, abs=1e-6)
    row = pp.table(res)["rows"][0]
    assert row[0] == "fresh" and row[-1] == 1


def test_bench_rows_for_saved_models_take_each_stage_its_own(tmp_path):
    from viprig.bench.__main__ import _folders
    from viprig.hub import save_pretrained
    from viprig.models.skeleton_generator import SkeletonGenerator
    from viprig.pipeline import load_skeleton_model

    gen = tiny_generator("full")
    save_pretrained(gen, gen.config, tmp_path / "gen")
    save_pretrained(gen.backbone, gen.config.backbone, tmp_path / "bb")
    folders = [str(tmp_path / "gen"), str(tmp_path / "bb")]
    assert _folders(folders, "skeleton-backbone") == [str(tmp_path / "bb")]
    assert _folders(folders, "skinning-backbone") == []
    from_bb = load_skeleton_model(str(tmp_path / "bb"))  # a backbone becomes a generator without adapters
    assert isinstance(from_bb, SkeletonGenerator)
    for k, v in gen.backbone.state_dict().items():
        assert torch.equal(from_bb.backbone.state_dict()[k], v), k
    assert isinstance(load_skeleton_model(str(tmp_path / "gen")), SkeletonGenerator)


def test_skinning_counterfactual_scores_three_prompts_and_tabulates_the_gap():
    import dataclasses

    from viprig import load
    from viprig.synth import generate_character, split_seeds

    rigger = load()
    rigger = dataclasses.replace(rigger, config=dataclasses.replace(rigger.config, level_match=False))
    ch = generate_character(split_seeds("val", 1)[0])
    row = pp.skinning_case_l1(rigger, ch, variant=len(ch.variants))  # wraps to variant 0
    assert set(row) == set(pp.SKIN_INPUTS) and all(0.0 <= v <= 2.0 for v in row.values())
    assert row["matching"] != row["other style"]  # the painting reaches the weights
    t = pp.skinning_table([row, row])
    assert t["rows"][0][-1] == 2 and t["rows"][0][4] == pytest.approx(row["other style"] - row["matching"])


def test_stage_goes_with_prompt_path_only():
    from viprig.bench.__main__ import main

    for argv in (["skinning", "--stage", "2"], ["prompt-path", "--stage", "3"]):
        with pytest.raises(SystemExit):
            main(argv)
