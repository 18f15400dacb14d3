"""Invariants of the skinning backbone and the rigidity-conditioned predictor (tiny configs, CPU)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from viprig.hub import load_pretrained, save_pretrained
from viprig.models.shape_encoder import ShapeEncoderConfig
from viprig.models.skinning_backbone import SkinningBackbone, SkinningBackboneConfig, joint_inputs, kl_loss
from viprig.models.skinning_predictor import (
    VARIANTS,
    SkinningPredictor,
    SkinningPredictorConfig,
    predict_weights,
    skeleton_tensors,
)
from viprig.skeleton import Skeleton

VIS_DIM = 24


def tiny_config(variant: str = "full", jpca_depth: int = 2) -> SkinningPredictorConfig:
    shape = ShapeEncoderConfig(num_points=64, num_latents=8, dim=16, depth=1, heads=2, num_freqs=2)
    bb = SkinningBackboneConfig(shape=shape, dim=32, heads=2, joint_depth=1, jpca_depth=jpca_depth, hop_embed_dim=8)
    return SkinningPredictorConfig(
        backbone=bb, variant=variant, vis_dim=VIS_DIM, prompt_dim=16, num_queries=4, resampler_depth=1, heads=2,
        gamma_hidden=8,
    )  # fmt: skip


def random_skeleton(J: int, seed: int = 0) -> Skeleton:
    rng = np.random.default_rng(seed)
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, J)])
    return Skeleton(rng.uniform(-0.8, 0.8, (J, 3)), parents)


def batch(seed: int = 0, B: int = 2, N: int = 150, J: int = 6):
    """Random inputs with the second sample's last two joints padded."""
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(B, N, 6, generator=g) * 2 - 1
    joints = torch.rand(B, J, 9, generator=g) * 2 - 1
    hops = torch.randint(0, 12, (B, J, J), generator=g)
    mask = torch.ones(B, J, dtype=torch.bool)
    mask[1, J - 2 :] = False
    lat = torch.randn(B, 8, 16, generator=g)
    tokens = torch.randn(B, 10, VIS_DIM, generator=g)
    return pts, joints, hops, mask, lat, tokens


def model(variant: str = "full", seed: int = 0, **kw) -> SkinningPredictor:
    torch.manual_seed(seed)
    return SkinningPredictor(tiny_config(variant, **kw)).eval()


@pytest.mark.parametrize("variant", VARIANTS)
def test_fresh_adapters_give_the_backbone_exactly(variant):
    m = model(variant)
    pts, joints, hops, mask, lat, tokens = batch()
    with torch.no_grad():
        base = m.backbone(pts, joints, hops, mask, lat)
        assert torch.equal(m(pts, joints, hops, mask, lat), base)  # prompt=None is the backbone
        assert torch.equal(m(pts, joints, hops, mask, lat, tokens), base)  # zero gates / unit γ multiplier


def test_rows_sum_to_one_and_padding_gets_zero():
    m = model()
    pts, joints, hops, mask, lat, tokens = batch()
    with torch.no_grad():
        w = m(pts, joints, hops, mask, lat, tokens)
        log_w = m(pts, joints, hops, mask, lat, tokens, log=True)
    assert w.shape == (2, 150, 6)
    torch.testing.assert_close(w.sum(-1), torch.ones(2, 150))
    assert (w[1, :, 4:] == 0).all() and torch.isneginf(log_w[1, :, 4:]).all()
    torch.testing.assert_close(log_w[0].exp(), w[0])


def test_one_joint_gives_all_ones():
    m = model()
    sk = Skeleton(np.zeros((1, 3)), np.array([-1]))
    rng = np.random.default_rng(0)
    v = rng.uniform(-1, 1, (50, 3)).astype(np.float32)
    w = predict_weights(m, v, v / np.linalg.norm(v, axis=1, keepdims=True), sk, torch.randn(8, 16))
    assert w.shape == (50, 1) and (w == 1).all()


def test_128_joints_and_prompt_through_predict_weights():
    m = model()
    sk = random_skeleton(128)
    rng = np.random.default_rng(1)
    v = rng.uniform(-1, 1, (300, 3)).astype(np.float32)
    w = predict_weights(m, v, v, sk, torch.randn(1, 8, 16), torch.randn(10, VIS_DIM), chunk=64)
    assert w.shape == (300, 128) and w.dtype == np.float32
    np.testing.assert_allclose(w.sum(1), 1, atol=1e-5)


@pytest.mark.parametrize("variant", ["full", "explicit"])
def test_chunked_equals_unchunked(variant):
    m = model(variant)
    with torch.no_grad():  # nonzero gates so the adapters take part
        for name, p in m.named_parameters():
            if name.endswith(("alpha", "beta")):
                p.fill_(0.5)
        if m.gamma_head is not None:
            torch.nn.init.normal_(m.gamma_head.mlp[-1].weight)
        pts, joints, hops, mask, lat, tokens = batch(N=333)
        ctx = pts[:, :100]
        for context in (None, ctx):
            full = m(pts, joints, hops, mask, lat, tokens, context=context)
            chunked = m(pts, joints, hops, mask, lat, tokens, context=context, chunk=37)
            torch.testing.assert_close(chunked, full, atol=1e-5, rtol=1e-5)


def test_trainable_set_is_resampler_and_adapters():
    for variant in VARIANTS:
        m = model(variant)
        m.freeze_backbone()
        names = {n.split(".")[0] for n, p in m.named_parameters() if p.requires_grad}
        expected = {"resampler", "gamma_head"} if variant == "explicit" else {"resampler", "adapters"}
        assert names == expected, variant
        assert not any(p.requires_grad for p in m.backbone.parameters())
    full = {n.split(".")[1] for n, p in model("full").named_parameters() if n.startswith("adapters.")}
    assert full == {"pre_point", "pre_joint", "post_point", "post_joint"}
    assert {n.split(".")[1] for n, _ in model("no_point").named_parameters() if n.startswith("adapters.")} == {
        "pre_joint",
        "post_joint",
    }


@pytest.mark.parametrize("variant", VARIANTS)
def test_gradients_reach_only_trainable_parameters(variant):
    m = model(variant)
    m.freeze_backbone()
    m.train()
    m.backbone.eval()
    pts, joints, hops, mask, lat, tokens = batch()
    q = torch.softmax(torch.randn(2, 150, 6), -1).masked_fill(~mask[:, None], 0)
    q = q / q.sum(-1, keepdim=True)
    opt = torch.optim.AdamW(m.trainable_parameters(), lr=1e-2)

    def step():
        opt.zero_grad()
        kl_loss(m(pts, joints, hops, mask, lat, tokens, log=True), q, mask).backward()

    step()
    if variant == "explicit":
        assert m.gamma_head.mlp[-1].weight.grad.abs().sum() > 0
    else:
        for a in m.adapters.values():  # the gates see the signal at once
            assert a.alpha.grad.abs().sum() > 0 and a.beta.grad.abs().sum() > 0
    opt.step()
    step()  # gates (or the γ head's last layer) are now nonzero: everything trainable gets a signal
    for name, p in m.named_parameters():
        if p.requires_grad:
            assert p.grad is not None and p.grad.abs().sum() > 0, name
        else:
            assert p.grad is None, name


def test_backbone_pretraining_trains_gamma_and_shape_encoder():
    m = model()
    pts, joints, hops, mask, lat, _ = batch()
    surf = torch.rand(2, 64, 6) * 2 - 1
    q = torch.softmax(torch.randn(2, 150, 6), -1).masked_fill(~mask[:, None], 0)
    q = q / q.sum(-1, keepdim=True)
    kl_loss(m.backbone(pts, joints, hops, mask, m.backbone.encode_shape(surf), log=True), q, mask).backward()
    assert m.backbone.logit_scale.grad is not None and m.backbone.logit_scale.grad.abs() > 0
    assert all(p.grad is not None for p in m.backbone.shape_encoder.parameters())


def test_kl_loss():
    m = model()
    pts, joints, hops, mask, lat, _ = batch()
    with torch.no_grad():
        log_w = m.backbone(pts, joints, hops, mask, lat, log=True)
    q = log_w.exp()
    assert kl_loss(log_w, q, mask).abs() < 1e-6
    other = torch.softmax(torch.randn_like(q), -1).masked_fill(~mask[:, None], 0)
    other = other / other.sum(-1, keepdim=True)
    loss = kl_loss(log_w, other, mask)
    assert torch.isfinite(loss) and loss > 0
    pm = torch.ones(2, 150, dtype=torch.bool)
    pm[0, :10] = False
    assert torch.isfinite(kl_loss(log_w, other, mask, pm))


def test_hundred_thousand_vertices_in_bounded_memory():
    m = model(jpca_depth=1)
    sk = random_skeleton(40, seed=2)
    rng = np.random.default_rng(3)
    v = rng.uniform(-1, 1, (100_000, 3)).astype(np.float32)
    w = predict_weights(m, v, v, sk, torch.randn(8, 16), torch.randn(10, VIS_DIM), chunk=8192, max_context=2048)
    assert w.shape == (100_000, 40)
    np.testing.assert_allclose(w.sum(1), 1, atol=1e-5)


def test_joint_inputs_follow_the_convention():
    sk = Skeleton(np.array([[0, 0, 0], [0, 1, 0], [1, 1, 0], [-1, 1, 0]]), np.array([-1, 0, 1, 1]))
    x = joint_inputs(sk)
    np.testing.assert_array_equal(x[0, :3], x[0, 3:6])  # the root's parent is itself
    np.testing.assert_allclose(x[1, 6:], [0, 0, 0])  # mean of the offsets to (1,1,0) and (-1,1,0)
    np.testing.assert_allclose(x[0, 6:], [0, 1, 0])
    np.testing.assert_allclose(x[2, 6:], [0, 0, 0])  # leaf
    j, h, mk = skeleton_tensors(sk)
    assert j.shape == (1, 4, 9) and h.shape == (1, 4, 4) and int(h[0, 2, 3]) == 2 and mk.all()


def test_save_load_round_trip(tmp_path):
    m = model("explicit")
    save_pretrained(m, m.config, tmp_path / "skin")
    m2 = load_pretrained(SkinningPredictor, tmp_path / "skin")
    assert m2.config == m.config
    pts, joints, hops, mask, lat, tokens = batch()
    with torch.no_grad():
        assert torch.equal(m2(pts, joints, hops, mask, lat, tokens), m(pts, joints, hops, mask, lat, tokens))
    bb = SkinningBackbone(m.config.backbone)
    save_pretrained(bb, bb.config, tmp_path / "bb")
    assert load_pretrained(SkinningBackbone, tmp_path / "bb").config == bb.config


def test_training_jobs_smoke(tmp_path):
    """Both jobs run a few steps on handmade tubes (bone-heat GT), write a model, and the model predicts."""
    from dataclasses import dataclass

    import trimesh
    from test_baselines import tube

    from viprig.baselines import bone_heat_weights
    from viprig.models.skeleton_backbone import SkeletonBackbone, SkeletonBackboneConfig
    from viprig.models.visual_encoder import VisualEncoder, VisualEncoderConfig
    from viprig.train import skinning as S
    from viprig.train.loop import Dist, TrainConfig

    @dataclass
    class Sample:
        mesh: trimesh.Trimesh
        skeleton: Skeleton
        weights: np.ndarray

    samples = []
    for k in range(2):
        V, F = tube(n_rings=16, n_sides=10, radius=0.15)
        J = 3 + k
        sk = Skeleton(np.stack([np.zeros(J), np.linspace(-0.8, 0.8, J), np.zeros(J)], 1), np.arange(J) - 1)
        samples.append(Sample(trimesh.Trimesh(V, F, process=False), sk, bone_heat_weights(V, F, sk)))
    train = TrainConfig(steps=3, batch_size=2, lr=1e-3, pct_start=0.5, log_every=1, progress=False)
    shape = ShapeEncoderConfig(num_points=64, num_latents=8, dim=16, depth=1, heads=2, num_freqs=2)
    skel = SkeletonBackbone(SkeletonBackboneConfig(shape=shape, dim=16, depth=1, heads=2, max_tokens=64))
    save_pretrained(skel, skel.config, tmp_path / "skel")
    bb_cfg = tiny_config().backbone
    bb_job = S.SkinningBackboneJob(
        model=bb_cfg, train=train, shape_from=str(tmp_path / "skel"), out=str(tmp_path / "bb"), num_points=32,
        subsets_per_sample=2,
    )  # fmt: skip
    summary = S.train_backbone(bb_job, samples, d=Dist())
    assert summary["steps"] == 3 and np.isfinite(summary["final_loss"])
    bb = load_pretrained(SkinningBackbone, tmp_path / "bb")
    for k, v in skel.shape_encoder.state_dict().items():  # the stage-1 shape encoder was copied and kept frozen
        assert torch.equal(bb.shape_encoder.state_dict()[k], v), k

    vis = VisualEncoder(VisualEncoderConfig(hidden_size=VIS_DIM, num_layers=1, heads=2))
    save_pretrained(vis, vis.config, tmp_path / "vis")
    ad_job = S.SkinningAdaptersJob(
        model=tiny_config("no_joint"), train=train, backbone=str(tmp_path / "bb"), visual=str(tmp_path / "vis"),
        out=str(tmp_path / "ad"), num_points=32, prompts_per_sample=1,
    )  # fmt: skip
    summary = S.train_adapters(ad_job, samples, d=Dist(), prompt_fn=lambda s, seeds: torch.rand(len(seeds), 3, 64, 64))
    assert summary["steps"] == 3 and (tmp_path / "ad" / "log.jsonl").read_text().count("\n") == 3
    pred = load_pretrained(SkinningPredictor, tmp_path / "ad")
    for k, v in bb.state_dict().items():  # the backbone did not move
        assert torch.equal(pred.backbone.state_dict()[k], v), k
    s = samples[1]
    v = np.asarray(s.mesh.vertices, np.float32)
    lat = pred.backbone.encode_shape(torch.from_numpy(np.concatenate([v, v], 1)[None, :64]))
    w = predict_weights(pred, v, v, s.skeleton, lat, vis.encode(torch.rand(1, 3, 64, 64)))
    assert w.shape == (len(v), 4)
