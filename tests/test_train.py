"""Training jobs on tiny stand-in data: outputs, frozen parts, exact resume, CLI dispatch, DDP."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from _tiny_train import fake_samples, tiny_backbone_config, tiny_train

from viprig.errors import RigError
from viprig.hub import config_to_dict, load_pretrained, save_pretrained
from viprig.models.skeleton_backbone import SkeletonBackbone
from viprig.models.skeleton_generator import SkeletonGenerator, SkeletonGeneratorConfig
from viprig.models.visual_encoder import VisualEncoder, VisualEncoderConfig
from viprig.train.loop import batch_indices, job_config
from viprig.train.skeleton import SkeletonAdaptersJob, SkeletonBackboneJob, train_backbone
from viprig.train.skeleton_adapters import train_adapters
from viprig.train.visual import VisualEncoderJob, random_masks, train_visual

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]


def tiny_visual_config() -> VisualEncoderConfig:
    return VisualEncoderConfig(image_size=32, patch_size=8, hidden_size=16, num_layers=1, heads=2)


def fake_prompts(sample, seeds):
    return torch.stack([torch.rand(3, 32, 32, generator=torch.Generator().manual_seed(s)) for s in seeds])


def test_batch_indices_cover_epochs_and_split_ranks():
    seen = [i for s in range(5) for i in batch_indices(10, s, rank=0, world=1, batch_size=2, seed=0)]
    assert sorted(seen) == list(range(10))
    a = batch_indices(10, 0, rank=0, world=2, batch_size=2, seed=0)
    b = batch_indices(10, 0, rank=1, world=2, batch_size=2, seed=0)
    assert not set(a) & set(b)


def test_job_config_overrides(tmp_path):
    cfg_file = tmp_path / "c.json"
    cfg_file.write_text(json.dumps({"train": {"steps": 7}, "model": {"shape": {"dim": 64}}}))
    cfg = job_config(SkeletonBackboneJob, str(cfg_file), ["train.lr=0.01", "model.depth=3", "split=val"], data="D")
    assert (cfg.train.steps, cfg.train.lr, cfg.model.depth, cfg.model.shape.dim) == (7, 0.01, 3, 64)
    assert (cfg.split, cfg.data) == ("val", "D")
    with pytest.raises(ValueError):
        job_config(SkeletonBackboneJob, None, ["train.nope=1"])


def test_backbone_job_mixes_real_rigs_and_starts_from_a_trained_backbone(tmp_path):
    from viprig.real_rigs import REAL_TRAIN, augment, load_real_rigs
    from viprig.tokenizer import SkeletonTokenizer
    from viprig.train.common import sample_seed
    from viprig.train.skeleton import init_backbone, real_samples

    if not (REAL_TRAIN / "manifest.json").is_file():
        pytest.skip("../shared/real-rigs-train is not here")
    rigs = load_real_rigs(split="train", limit=2)
    # example k is rig k mod R augmented with the seed of its global index, the same on every call
    ex = real_samples(rigs, 3, seed=0, first=4)
    ref = augment(rigs[0], sample_seed(0, 6)).sample()  # k = 2 → rig 0, global index 6
    np.testing.assert_array_equal(ex[2].vertices, ref.vertices)
    np.testing.assert_array_equal(ex[2].skeleton.joints, ref.skeleton.joints)
    tok = SkeletonTokenizer()
    assert tok.encode(ex[1].skeleton) == tok.encode(real_samples(rigs, 2, seed=0, first=4)[1].skeleton)

    cfg = replace(tiny_backbone_config(), max_tokens=1024)  # real rigs have up to 53 joints
    base = SkeletonBackboneJob(model=cfg, train=tiny_train(2), out=str(tmp_path / "base"))
    train_backbone(base, fake_samples(2))
    job = SkeletonBackboneJob(model=cfg, train=tiny_train(2, lr=0.0), out=str(tmp_path / "ft"), real_fraction=0.5,
                              init_from=base.out)  # fmt: skip
    summary = train_backbone(job, fake_samples(2), real=rigs)
    assert summary["num_examples"] == 4  # 2 SynthRig + 2 real, all within max_tokens
    start, tuned = load_pretrained(SkeletonBackbone, base.out), load_pretrained(SkeletonBackbone, job.out)
    for (k, p), q in zip(start.state_dict().items(), tuned.state_dict().values()):
        torch.testing.assert_close(p, q, msg=k)  # lr 0: the fine-tune keeps the weights it started from
    assert "real_rigs" in (Path(job.out) / "README.md").read_text()
    with pytest.raises(ValueError, match="init_from"):
        init_backbone(SkeletonBackbone(replace(cfg, depth=cfg.depth + 1)), base.out)


@pytest.mark.exact
def test_backbone_job_writes_model_log_and_resumes_exactly(tmp_path):
    samples = fake_samples()
    full = SkeletonBackboneJob(model=tiny_backbone_config(), train=tiny_train(4), out=str(tmp_path / "a"))
    summary = train_backbone(full, samples)
    assert summary["steps"] == 4
    out = Path(full.out)
    assert {"config.json", "model.safetensors", "README.md", "checkpoint.pt", "log.jsonl"} <= {
        p.name for p in out.iterdir()
    }
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4] and all(np.isfinite(r["loss"]) for r in log)
    assert "steps | 4" in (out / "README.md").read_text()
    a = load_pretrained(SkeletonBackbone, out)

    # same run, paused after 2 steps and resumed: bit-identical weights
    half = SkeletonBackboneJob(model=tiny_backbone_config(), train=tiny_train(4, stop_at=2), out=str(tmp_path / "b"))
    train_backbone(half, samples)
    half.train.stop_at = 0
    train_backbone(half, samples, resume=True)
    b = load_pretrained(SkeletonBackbone, half.out)
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k


@pytest.fixture()
def frozen_parts(tmp_path):
    torch.manual_seed(0)
    backbone = SkeletonBackbone(tiny_backbone_config())
    visual = VisualEncoder(tiny_visual_config())
    save_pretrained(backbone, backbone.config, tmp_path / "bb", {})
    save_pretrained(visual, visual.config, tmp_path / "vis", {})
    return backbone, tmp_path / "bb", tmp_path / "vis"


def test_adapter_job_trains_only_resampler_and_adapters(tmp_path, frozen_parts):
    backbone, bb, vis = frozen_parts
    paper = SkeletonGeneratorConfig(fusion="full", num_queries=4, resampler_depth=1)  # the paper's global adapters
    job = SkeletonAdaptersJob(
        model=paper, train=tiny_train(3), backbone=str(bb), visual=str(vis), out=str(tmp_path / "ad")
    )
    train_adapters(job, fake_samples(), prompt_fn=fake_prompts)
    assert (tmp_path / "ad" / "features.pt").is_file()
    gen = load_pretrained(SkeletonGenerator, tmp_path / "ad")
    for k, v in backbone.state_dict().items():
        assert torch.equal(gen.backbone.state_dict()[k], v), k
    assert {k.split(".")[0] for k in gen.state_dict()} == {"backbone", "resampler", "adapters"}
    assert all(float(a.alpha.detach().abs()) > 0 for a in gen.adapters.values())  # the gates opened: adapters trained
    # the optimizer held only the trainable parameters
    ckpt = torch.load(tmp_path / "ad" / "checkpoint.pt", weights_only=False)
    n_opt = sum(len(g["params"]) for g in ckpt["optimizer"]["param_groups"])
    assert n_opt == len(gen.trainable_parameters())
    # the trained generator decodes
    points = torch.randn(1, 64, 6)
    sk = gen.generate(gen.backbone.encode_shape(points), torch.randn(1, 17, 16), greedy=False, max_joints=8)
    assert 1 <= sk.num_joints <= 8


def test_spatial_adapter_job_caches_anchor_positions_and_trains(tmp_path, frozen_parts):
    from viprig.prompts.positions import anchor_positions
    from viprig.tokenizer import SkeletonTokenizer
    from viprig.view import View

    _, bb, vis = frozen_parts
    job = SkeletonAdaptersJob(train=tiny_train(3), backbone=str(bb), visual=str(vis), out=str(tmp_path / "sp"))
    job.model.num_queries, job.model.resampler_depth = 4, 1
    job.model.spatial, job.model.sketch_read = True, False
    views = {}

    def view_fn(sample):  # a different camera per sample, recorded
        return views.setdefault(id(sample), View.canonical(("front", "left", "right", "back")[len(views) % 4]))

    samples = fake_samples()
    train_adapters(job, samples, prompt_fn=fake_prompts, view_fn=view_fn)
    feats = torch.load(tmp_path / "sp" / "features.pt", weights_only=False)
    for i, s in enumerate(samples):  # the cache holds each sequence's anchors in that sample's own view
        t = SkeletonTokenizer().encode(s.skeleton)
        assert torch.equal(feats["anchors"][i, : len(t)], torch.from_numpy(anchor_positions(views[id(s)], t)))
        assert (feats["anchors"][i, len(t) :] == 0).all()
    gen = load_pretrained(SkeletonGenerator, tmp_path / "sp")
    assert gen.config.spatial and not gen.config.sketch_read and gen.image_read is None
    assert all(float(a.alpha.detach().abs()) > 0 for a in gen.adapters.values())  # the spatial adapters trained


def test_sketch_reading_adapter_job_caches_the_prompt_images_and_trains_the_read(tmp_path, frozen_parts):
    from viprig.tokenizer import SkeletonTokenizer

    _, bb, vis = frozen_parts
    job = SkeletonAdaptersJob(train=tiny_train(3), backbone=str(bb), visual=str(vis), out=str(tmp_path / "sr"))
    job.model.num_queries, job.model.resampler_depth = 4, 1
    job.model.spatial = job.model.sketch_read = True
    job.model.read_size = 3
    samples = fake_samples()
    train_adapters(job, samples, prompt_fn=fake_prompts)
    feats = torch.load(tmp_path / "sr" / "features.pt", weights_only=False)
    P, seed = job.prompts_per_sample, job.train.seed
    imgs = torch.stack(
        [fake_prompts(s, [seed * 1_000_003 + i * P + k for k in range(P)]) for i, s in enumerate(samples)]
    )
    assert feats["images"].dtype == torch.uint8 and feats["images"].shape == imgs.shape
    assert (feats["images"].float() / 255 - imgs).abs().max() <= 0.5 / 255 + 1e-6  # the prompts, to the nearest level
    gen = load_pretrained(SkeletonGenerator, tmp_path / "sr")
    assert gen.config.sketch_read and tuple(gen.config.read_radii) == (0.08, 0.3)
    lat, toks = feats["latents"][:1], SkeletonTokenizer().encode(samples[0].skeleton)
    tokens = torch.tensor([toks])
    with torch.no_grad():  # the trained gates let the sketch around the anchors reach the logits
        a, b = (gen(lat, tokens, feats["prompts"][:1, 0], feats["anchors"][:1, : len(toks)], im) for im in imgs[:2, :1])
    assert not torch.allclose(a, b)


def test_visual_job_pretrains_embedded_encoder(tmp_path):
    job = VisualEncoderJob(model=tiny_visual_config(), train=tiny_train(3), out=str(tmp_path / "v"))
    summary = train_visual(job, fake_samples(3), images_fn=lambda s, seed: fake_prompts(s, [seed, seed + 1]))
    assert summary["num_examples"] == 6 and np.isfinite(summary["final_loss"])
    enc = load_pretrained(VisualEncoder, tmp_path / "v")
    assert enc.encode(torch.rand(1, 3, 32, 32)).shape == (1, 17, 16)
    m = random_masks([0, 1], 16, 0.5, seed=0)
    assert m.shape == (2, 16) and (m.sum(1) == 8).all() and torch.equal(m, random_masks([0, 1], 16, 0.5, seed=0))


def test_cli_dispatch(tmp_path, monkeypatch):
    import viprig.train.skeleton as sk
    from viprig.train.__main__ import main

    monkeypatch.setattr(sk, "load_synth", lambda data, split, n: fake_samples(3))
    cfg = tmp_path / "cfg.json"
    cfg.write_text(
        json.dumps({"model": config_to_dict(tiny_backbone_config()), "train": config_to_dict(tiny_train(2))})
    )
    out = tmp_path / "cli"
    summary = main(
        ["skeleton-backbone", "--config", str(cfg), "--set", "train.lr=0.001", "--data", "x", "--out", str(out)]
    )
    assert summary["steps"] == 2 and (out / "model.safetensors").is_file()


def test_cli_takes_the_job_from_the_recipe_and_resumes(tmp_path, monkeypatch):
    import viprig.train.skeleton as sk
    from viprig.train.__main__ import main

    monkeypatch.setattr(sk, "load_synth", lambda data, split, n: fake_samples(3))
    recipe = tmp_path / "recipe.json"
    recipe.write_text(json.dumps({
        "job": "skeleton-backbone", "about": "a tiny backbone", "model": config_to_dict(tiny_backbone_config()),
        "train": config_to_dict(tiny_train(4)), "out": str(tmp_path / "r"),
    }))  # fmt: skip
    half = main(["--config", str(recipe), "--set", "train.stop_at=2"])
    assert half["steps"] == 2
    rest = main(["--config", str(recipe), "--resume"])
    assert rest["steps"] == 4
    log = [json.loads(line)["step"] for line in (tmp_path / "r" / "log.jsonl").read_text().splitlines()]
    assert log == [1, 2, 3, 4]  # the resumed run continued the paused one's log
    with pytest.raises(ValueError, match="recipe"):  # the command line's job must agree with the recipe's
        main(["visual-encoder", "--config", str(recipe)])


def test_recipes_load_strictly(tmp_path):
    from viprig.errors import RigError
    from viprig.train.recipes import load_job

    def write(body: dict) -> str:
        path = tmp_path / "r.json"
        path.write_text(json.dumps({"job": "skeleton-adapters", **body}))
        return str(path)

    kind, cfg = load_job(write({"model": {"fusion": "ca2"}, "max_samples": 5}), ["train.steps=7"])
    assert kind.name == "skeleton-adapters" and isinstance(cfg, SkeletonAdaptersJob)
    assert (cfg.model.fusion, cfg.max_samples, cfg.train.steps) == ("ca2", 5, 7)
    for bad, what in [
        ({"model": {"fusoin": "ca2"}}, "fusoin"),  # a typo
        ({"model": {"sketch_guidance": True}}, "retired"),  # an inference option: pipeline.json, not a recipe
        ({"model": {"coverage": False}}, "retired"),  # a variant no longer built, even switched off
        ({"train": {"steps": 3, "warmup": 1}}, "warmup"),
        ({"prompts": 2}, "prompts"),
    ]:
        with pytest.raises(RigError, match=what):
            load_job(write(bad))
    with pytest.raises(RigError, match="Name the job"):
        load_job(None)


def test_skinning_jobs_train_the_shipped_recipe_at_tiny_size(tmp_path):
    """Backbone, then the shipped adapter recipe (explicit + pixel read, sharp repaints) on cached features."""
    from viprig.models.skinning_backbone import SkinningBackbone, SkinningBackboneConfig
    from viprig.models.skinning_predictor import SkinningPredictor
    from viprig.train.skinning import SkinningAdaptersJob, SkinningBackboneJob
    from viprig.train.skinning import train_backbone as train_skin
    from viprig.train.skinning_adapters import train_adapters as train_skin_adapters

    shape = tiny_backbone_config().shape
    bb_cfg = SkinningBackboneConfig(shape=shape, dim=16, heads=2, joint_depth=1, hop_embed_dim=8)
    bb_job = SkinningBackboneJob(model=bb_cfg, train=tiny_train(2), out=str(tmp_path / "bb"), num_points=32,
                                 subsets_per_sample=1)  # fmt: skip
    samples = fake_samples(3)
    train_skin(bb_job, samples)
    bb = load_pretrained(SkinningBackbone, tmp_path / "bb")
    vis = VisualEncoder(tiny_visual_config())
    save_pretrained(vis, vis.config, tmp_path / "vis", {})

    def prompts(sample, view, seeds, repaint_seeds):  # random paint; the upper half of the mesh repainted
        region = np.asarray(sample.mesh.vertices)[:, 1] > 0
        return torch.rand(len(seeds) + len(repaint_seeds), 3, 32, 32), np.stack([region] * len(repaint_seeds))

    job = SkinningAdaptersJob(train=tiny_train(3), backbone=str(tmp_path / "bb"), visual=str(tmp_path / "vis"),
                              out=str(tmp_path / "ad"), num_points=32, points_per_step=16, prompts_per_sample=1,
                              repaints_per_sample=1)  # fmt: skip
    m = job.model
    m.vis_dim = m.prompt_dim = 16
    m.num_queries, m.resampler_depth, m.heads, m.gamma_hidden = 4, 1, 2, 8
    summary = train_skin_adapters(job, samples, prompt_fn=prompts)
    assert summary["num_examples"] == 3 * 2 and summary["steps"] == 3
    pred = load_pretrained(SkinningPredictor, tmp_path / "ad")
    assert (pred.config.variant, pred.config.spatial, pred.config.pixel_read) == ("explicit", True, True)
    for k, v in bb.state_dict().items():  # the backbone did not move
        assert torch.equal(pred.backbone.state_dict()[k], v), k
    card = json.loads((tmp_path / "ad" / "config.json").read_text())["card"]
    assert card["sources"] == {"backbone": job.backbone, "visual_encoder": job.visual, "variant": "explicit"}
    feats = torch.load(tmp_path / "ad" / "features.pt", weights_only=False)
    assert feats["point_rgb"][0].shape == (2, 32, 3) and feats["regions"][0].shape == (1, 32)


DDP_SCRIPT = """
import sys, torch
sys.path.insert(0, {tests!r}); sys.path.insert(0, {repo!r})
torch.set_num_threads(1)
from _tiny_train import fake_samples, tiny_backbone_config, tiny_train
from viprig.train.skeleton import SkeletonBackboneJob, train_backbone
job = SkeletonBackboneJob(model=tiny_backbone_config(), train=tiny_train(2), out={out!r})
s = train_backbone(job, fake_samples())
assert s["world"] == 2, s
"""


@pytest.mark.slow
def test_ddp_two_cpu_processes(tmp_path):
    script = tmp_path / "ddp.py"
    out = tmp_path / "ddp"
    script.write_text(textwrap.dedent(DDP_SCRIPT.format(tests=str(REPO / "tests"), repo=str(REPO), out=str(out))))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with socket.socket() as probe:  # a free port: a fixed one collides with another suite running beside this one
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", f"--master_port={port}", str(script)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (out / "model.safetensors").is_file()
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2]


def _pointer_base(tmp_path, frozen_parts) -> tuple[str, str, list]:
    """A tiny trained generator for the pointer jobs to ride on: its folder, the visual encoder's, and 3 samples."""
    _, bb, vis = frozen_parts
    base = SkeletonAdaptersJob(train=tiny_train(2), backbone=str(bb), visual=str(vis), out=str(tmp_path / "gen"))
    base.model.num_queries, base.model.resampler_depth, base.model.read_size = 4, 1, 3
    samples = fake_samples(3)
    train_adapters(base, samples, prompt_fn=fake_prompts)
    return base.out, str(vis), samples


def test_pointer_job_trains_only_the_pointer_with_dagger_rounds_and_resumes(tmp_path, frozen_parts):
    from viprig.train.skeleton_pointer import SkeletonPointerJob, train_pointer

    gen_dir, vis, samples = _pointer_base(tmp_path, frozen_parts)
    job = SkeletonPointerJob(generator=gen_dir, visual=vis, out=str(tmp_path / "ptr"), hidden=4,
                             steps=3, batch_size=2, rounds=1, rollouts=2, partial_share=0.5,
                             rollout_share=0.5)  # fmt: skip
    summary = train_pointer(job, samples)
    assert [r["phase"] for r in summary["log"]] == [0, 1]
    assert summary["log"][1]["examples"] > summary["log"][0]["examples"]  # the rollouts were aggregated
    src, gen = load_pretrained(SkeletonGenerator, gen_dir), load_pretrained(SkeletonGenerator, job.out)
    assert gen.config.pointer and float(gen.pointer.gate.detach()) != 0  # the pointer trained
    for k, v in src.state_dict().items():  # and nothing else moved
        assert torch.equal(gen.state_dict()[k], v), k
    # one more round on resume: the finished phases are not redone
    job.rounds = 2
    assert [r["phase"] for r in train_pointer(job, samples, resume=True)["log"]] == [0, 1, 2]


def test_pointer_job_continues_a_trained_pointer_training_only_its_boundary_head(tmp_path, frozen_parts):
    from viprig.train.pointer_fit import trainable_parameters
    from viprig.train.skeleton_pointer import SkeletonPointerJob, build, train_pointer

    gen_dir, vis, samples = _pointer_base(tmp_path, frozen_parts)
    first = SkeletonPointerJob(generator=gen_dir, visual=vis, out=str(tmp_path / "ptr"), hidden=4,
                               steps=3, batch_size=2, rounds=1, rollouts=2, sharpness=3.0)  # fmt: skip
    train_pointer(first, samples)
    sharp = load_pretrained(SkeletonGenerator, first.out)
    assert sharp.config.pointer_sharpness == sharp.pointer.sharpness == 3.0  # saved to decode as the job says
    job = replace(first, generator=first.out, out=str(tmp_path / "ptr2"), trainable="boundary", first_round=2,
                  sharpness=None, eos_shift=4.0)  # fmt: skip
    gen, _ = build(job)
    head = {id(q) for q in gen.pointer.boundary.parameters()}
    assert {id(q) for q in trainable_parameters(gen)} == head
    assert {id(q) for q in gen.parameters() if q.requires_grad} == head
    summary = train_pointer(job, samples)
    assert [r["phase"] for r in summary["log"]] == [1]  # round 2 only: teacher forcing alone is not repeated
    before, after = load_pretrained(SkeletonGenerator, first.out), load_pretrained(SkeletonGenerator, job.out)
    moved = {k for k, v in before.state_dict().items() if not torch.equal(after.state_dict()[k], v)}
    assert moved and all(k.startswith("pointer.boundary.") for k in moved), moved  # the head moved, nothing else
    with pytest.raises(RigError, match="trainable"):
        replace(job, trainable="scorer")
    with pytest.raises(RigError, match="first_round"):
        replace(job, first_round=0)
    with pytest.raises(RigError, match="sharpness"):
        replace(job, sharpness=0.0)
    with pytest.raises(RigError, match="eos_shift"):
        replace(job, eos_shift=-1.0)
    assert load_pretrained(SkeletonGenerator, job.out).config.pointer_sharpness == 3.0  # the generator's own kept


def test_pointer_pool_spreads_real_rigs_evenly_and_refuses_a_share_of_one():
    from viprig.train.skeleton_pointer import SkeletonPointerJob, spread

    pool = spread(list(range(6)), ["a", "b", "c"])
    assert pool == [0, "a", 1, 2, "b", 3, 4, "c", 5]  # both in order; every third item real, as each round slices it
    assert spread([1, 2], []) == [1, 2]
    for bad in (1.0, -0.1):
        with pytest.raises(RigError, match="real_fraction"):
            SkeletonPointerJob(real_fraction=bad)


def test_stop_odds_shift_moves_eos_at_joint_boundaries_only():
    from viprig.models.sketch_pointer import PHASE_BOUNDARY, PHASE_JOINT, PHASE_NONE
    from viprig.tokenizer import EOS
    from viprig.train.pointer_fit import shift_stop_odds

    V = 267
    logp = torch.full((2, 3, V), -float(np.log(V)))  # uniform generator
    phase = torch.tensor([[PHASE_NONE, PHASE_BOUNDARY, PHASE_JOINT], [PHASE_BOUNDARY, PHASE_BOUNDARY, PHASE_NONE]])
    out = shift_stop_odds(logp, phase, torch.tensor([float(np.log(2.0)), -float(np.log(2.0))]))
    assert torch.allclose(out.exp().sum(-1), torch.ones(2, 3))
    # raised by ln 2: EOS weighs 2 of V + 1; lowered by ln 2: 1/2 of V - 1/2; elsewhere uniform
    assert out[0, 1, EOS].exp().item() == pytest.approx(2 / (V + 1))
    assert out[0, 1, 0].exp().item() == pytest.approx(1 / (V + 1))
    assert out[1, 0, EOS].exp().item() == pytest.approx(0.5 / (V - 0.5))
    for b, t in [(0, 0), (0, 2), (1, 2)]:
        assert torch.allclose(out[b, t], logp[b, t])


def test_pointer_sharpness_is_the_lowest_cd_that_does_not_over_generate_more():
    from viprig.train.pointer_sharpness import best_sharpness

    def row(s, j2j, over, follow=50.0, failures=0):
        return {"sharpness": s, "j2j": j2j, "over": over, "follow": follow, "failures": failures}

    rows = [row(1.0, 3.9, 25.0), row(2.0, 2.6, 32.5), row(3.0, 2.2, 12.5), row(4.0, 1.8, 37.5)]
    assert best_sharpness(rows) == 3.0  # 4 has the lowest CD but over-generates more often than 1
    assert best_sharpness(rows[1:]) == 4.0  # without the unsharpened row there is nothing to hold it to
    assert best_sharpness([row(1.0, 3.9, 25.0), row(3.0, 2.2, 12.5, failures=1)]) == 1.0  # failures count first
    assert best_sharpness([row(1.0, 2.0, 0.0, follow=50.0), row(2.0, 2.0, 0.0, follow=80.0)]) == 2.0  # ties: following


def test_pointer_expert_stops_at_the_true_count_once_the_drawing_is_covered_and_past_the_ratio_anyway(
    tmp_path, frozen_parts
):
    from dataclasses import replace as copy_with
    from functools import partial

    from viprig.models.decode_options import DecodeOptions
    from viprig.models.sketch_pointer import PHASE_BOUNDARY, PointerState
    from viprig.prompts.positions import view_positions
    from viprig.tokenizer import EOS, NUM_BINS
    from viprig.train.skeleton_pointer import SkeletonPointerJob, build, prompted, rollout_example

    gen_dir, vis, samples = _pointer_base(tmp_path, frozen_parts)
    job = SkeletonPointerJob(generator=gen_dir, visual=vis, hidden=4, expert_stop_ratio=None)
    gen, visual = build(job)  # a fresh pointer adds exactly 0: the decode is the generator's whatever is drawn

    def relabelled(p, ratio: float) -> int:
        """Rollouts without and with the stop rule: the same decode, EOS exactly at the boundaries with at least
        ``ratio`` times the true joints out, or the true count and nothing drawn left uncovered."""
        n = p.sample.skeleton.num_joints
        plain = rollout_example(p, gen, job)
        stop = rollout_example(p, gen, replace(job, expert_stop_ratio=ratio))
        boundaries = np.flatnonzero(plain.inputs.phase == PHASE_BOUNDARY)  # the i-th has i joints out
        covered = plain.inputs.glob[boundaries, 2] == 0  # no uncovered share
        late = boundaries[[i >= ratio * n or (i >= n and c) for i, c in enumerate(covered)]]
        assert (stop.target[late] == EOS).all()
        keep = np.setdiff1d(np.arange(len(plain.target)), late)
        assert torch.equal(stop.target[keep], plain.target[keep])
        return len(late)

    checked = 0
    for p in prompted(samples, gen, visual, 0):
        n = p.sample.skeleton.num_joints
        state = p.fresh()
        opts = DecodeOptions(max_joints=min(2 * n + 4, 128))  # the rollouts' options
        gen.generate_tokens(p.latents, p.prompt, opts, project=partial(view_positions, p.view),
                            prompt_image=p.pixels, pointer=state)  # fmt: skip
        if len(state.joints) < 2 * n:
            continue
        # the drawing as prompted (hardly covered by a random generator): stop past 1.5x the true count, or at the
        # true count where nothing drawn is left uncovered
        checked += relabelled(p, 1.5)
        # a drawing of the first two decoded joints, covered once they are out: stop at the true count
        drawn = np.array(state.joints[:2]) * 2 / NUM_BINS - 1
        p = copy_with(p, state=PointerState(drawn, np.array([[0, 1]]), np.tile([0.0, 0.0, 1.0], (2, 1))))
        late = relabelled(p, 100.0)
        assert late >= n  # every boundary from the n-th on (2n joints or more out) was covered
        checked += late
    assert checked  # some rollout ran past the true count, so the relabelling was exercised
