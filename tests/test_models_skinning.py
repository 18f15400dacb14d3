"""Invariants of the skinning backbone and the rigidity-conditioned predictor (tiny configs, CPU)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _tiny_models import VIS_DIM, batch, tiny_config

from viprig.errors import RigError
from viprig.hub import load_pretrained, save_pretrained
from viprig.models.shape_encoder import ShapeEncoderConfig
from viprig.models.skinning_backbone import SkinningBackbone, kl_loss
from viprig.models.skinning_layers import joint_inputs
from viprig.models.skinning_predictor import (
    VARIANTS,
    SkinningPredictor,
    predict_weights,
    skeleton_tensors,
)
from viprig.skeleton import Skeleton


def random_skeleton(J: int, seed: int = 0) -> Skeleton:
    rng = np.random.default_rng(seed)
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, J)])
    return Skeleton(rng.uniform(-0.8, 0.8, (J, 3)), parents)


def positions(B: int = 2, N: int = 150, J: int = 6, seed: int = 1) -> dict:
    """Random prompt-view positions (u, v in [-1, 1], a visibility flag) for `batch`'s points and joints."""
    g = torch.Generator().manual_seed(seed)

    def pos(n):
        return torch.cat(
            [torch.rand(B, n, 2, generator=g) * 2 - 1, (torch.rand(B, n, 1, generator=g) > 0.3).float()], -1
        )

    return {"point_pos": pos(N), "joint_pos": pos(J)}


def model(variant: str = "full", seed: int = 0, **kw) -> SkinningPredictor:
    torch.manual_seed(seed)
    return SkinningPredictor(tiny_config(variant, **kw)).eval()


@pytest.mark.exact
@pytest.mark.parametrize("spatial", [False, True])
@pytest.mark.parametrize("variant", VARIANTS)
def test_fresh_adapters_give_the_backbone_exactly(variant, spatial):
    m = model(variant, spatial=spatial)
    pts, joints, hops, mask, lat, tokens = batch()
    with torch.no_grad():
        base = m.backbone(pts, joints, hops, mask, lat)
        assert torch.equal(m(pts, joints, hops, mask, lat), base)  # prompt=None is the backbone
        assert torch.equal(m(pts, joints, hops, mask, lat, tokens), base)  # zero gates / unit γ multiplier
        assert torch.equal(m(pts, joints, hops, mask, lat, tokens, **positions()), base)  # positions too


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


@pytest.mark.parametrize("spatial", [False, True])
@pytest.mark.parametrize("variant", ["full", "explicit"])
def test_chunked_equals_unchunked(variant, spatial):
    m = model(variant, spatial=spatial)
    with torch.no_grad():  # nonzero gates so the adapters take part
        for name, p in m.named_parameters():
            if name.endswith(("alpha", "beta")):
                p.fill_(0.5)
        if m.gamma_head is not None:
            torch.nn.init.normal_(m.gamma_head.mlp[-1].weight)
        pts, joints, hops, mask, lat, tokens = batch(N=333)
        pos = positions(N=333) if spatial else {}
        ctx = pts[:, :100]
        for context in (None, ctx):
            if spatial:
                pos["context_pos"] = None if context is None else pos["point_pos"][:, :100]
            full = m(pts, joints, hops, mask, lat, tokens, context=context, **pos)
            chunked = m(pts, joints, hops, mask, lat, tokens, context=context, chunk=37, **pos)
            torch.testing.assert_close(chunked, full, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("spatial", [False, True])
def test_context_index_is_the_context_of_those_points(spatial):
    """``context_index`` reuses the query points' features; it must give what encoding them as ``context`` gives."""
    m = model("full", spatial=spatial)
    with torch.no_grad():
        for name, p in m.named_parameters():  # nonzero gates so the adapters take part
            if name.endswith(("alpha", "beta")):
                p.fill_(0.5)
        pts, joints, hops, mask, lat, tokens = batch(N=333)
        pos = positions(N=333) if spatial else {}
        idx = torch.arange(0, 333, 3)
        if spatial:
            pos["context_pos"] = pos["point_pos"][:, idx]
        given = m(pts, joints, hops, mask, lat, tokens, context=pts[:, idx], chunk=50, **pos)
        reused = m(pts, joints, hops, mask, lat, tokens, context_index=idx, chunk=50, **pos)
        torch.testing.assert_close(reused, given, atol=1e-6, rtol=1e-6)
        with pytest.raises(ValueError):
            m(pts, joints, hops, mask, lat, tokens, context=pts[:, idx], context_index=idx, **pos)


@pytest.mark.parametrize("spatial", [False, True])
def test_trainable_set_is_resampler_and_adapters(spatial):
    for variant in VARIANTS:
        m = model(variant, spatial=spatial)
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


@pytest.mark.parametrize("spatial", [False, True])
@pytest.mark.parametrize("variant", VARIANTS)
def test_gradients_reach_only_trainable_parameters(variant, spatial):
    m = model(variant, spatial=spatial)
    m.freeze_backbone()
    m.train()
    m.backbone.eval()
    pts, joints, hops, mask, lat, tokens = batch()
    pos = positions() if spatial else {}
    q = torch.softmax(torch.randn(2, 150, 6), -1).masked_fill(~mask[:, None], 0)
    q = q / q.sum(-1, keepdim=True)
    opt = torch.optim.AdamW(m.trainable_parameters(), lr=1e-2)

    def step():
        opt.zero_grad()
        kl_loss(m(pts, joints, hops, mask, lat, tokens, log=True, **pos), q, mask).backward()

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


# `predict_weights` on 100k vertices and 40 joints (chunks of 8192, joints read 2048 of the vertices), in a fresh
# interpreter so nothing of the test process counts. Peak growth is VmHWM after resetting it (clear_refs) minus
# the RSS before the call; torch's tensors are not Python allocations, so tracemalloc would not see them.
# Measured 66 MB (15 MB of it the (V, J) output); all 100k vertices in one chunk take 212 MB, over the bound.
PREDICT_PEAK_BOUND_MB = 128
PREDICT_MEMORY_SCRIPT = r"""
import json, sys
sys.path[:0] = sys.argv[1:3]  # tests/ (for _tiny_models) and the repository
import numpy as np, torch
from _tiny_models import VIS_DIM, tiny_config
from viprig.models.skinning_predictor import SkinningPredictor, predict_weights
from viprig.skeleton import Skeleton

torch.set_num_threads(1)  # per-thread buffers would make the peak depend on the machine
status = lambda key: next(int(s.split()[1]) for s in open("/proc/self/status") if s.startswith(key)) / 1024
torch.manual_seed(0)
model = SkinningPredictor(tiny_config(jpca_depth=1)).eval()
rng = np.random.default_rng(2)
sk = Skeleton(rng.uniform(-0.8, 0.8, (40, 3)), np.array([-1] + [int(rng.integers(0, j)) for j in range(1, 40)]))
v = np.random.default_rng(3).uniform(-1, 1, (100_000, 3)).astype(np.float32)
lat, tokens = torch.randn(8, 16), torch.randn(10, VIS_DIM)
predict_weights(model, v[:3000], v[:3000], sk, lat, tokens, chunk=1024)  # first-call allocations happen here
try:
    open("/proc/self/clear_refs", "w").write("5")  # VmHWM := VmRSS
except OSError:
    pass  # then VmHWM also holds the earlier peak: the growth is overstated, never understated
before = status("VmRSS:")
w = predict_weights(model, v, v, sk, lat, tokens, chunk=8192, max_context=2048)
err = float(np.abs(w.sum(1) - 1).max())
print(json.dumps({"shape": list(w.shape), "row_err": err, "peak_mb": status("VmHWM:") - before}))
"""


def test_hundred_thousand_vertices_in_bounded_memory():
    import json
    import subprocess
    import sys
    from pathlib import Path

    tests = Path(__file__).resolve().parent
    cmd = [sys.executable, "-c", PREDICT_MEMORY_SCRIPT, str(tests), str(tests.parent)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["shape"] == [100_000, 40] and out["row_err"] < 1e-5
    print(f"predict_weights, 100k vertices x 40 joints: peak growth {out['peak_mb']:.0f} MB")
    assert out["peak_mb"] < PREDICT_PEAK_BOUND_MB, out


def test_joint_inputs_follow_the_convention():
    sk = Skeleton(np.array([[0, 0, 0], [0, 1, 0], [1, 1, 0], [-1, 1, 0]]), np.array([-1, 0, 1, 1]))
    x = joint_inputs(sk)
    np.testing.assert_array_equal(x[0, :3], x[0, 3:6])  # the root's parent is itself
    np.testing.assert_allclose(x[1, 6:], [0, 0, 0])  # mean of the offsets to (1,1,0) and (-1,1,0)
    np.testing.assert_allclose(x[0, 6:], [0, 1, 0])
    np.testing.assert_allclose(x[2, 6:], [0, 0, 0])  # leaf
    j, h, mk = skeleton_tensors(sk)
    assert j.shape == (1, 4, 9) and h.shape == (1, 4, 4) and int(h[0, 2, 3]) == 2 and mk.all()


@pytest.mark.exact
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
    from _toy import tube

    from viprig.baselines import bone_heat_weights
    from viprig.models.skeleton_backbone import SkeletonBackbone, SkeletonBackboneConfig
    from viprig.models.visual_encoder import VisualEncoder, VisualEncoderConfig
    from viprig.train import skinning as S
    from viprig.train.loop import Dist, TrainConfig
    from viprig.train.skinning_adapters import train_adapters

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

    def fake_prompts(s, view, seeds, repaint_seeds):  # random images; repaint the top half of the mesh
        region = np.asarray(s.mesh.vertices)[:, 1] > 0
        return torch.rand(len(seeds) + len(repaint_seeds), 3, 64, 64), np.stack([region] * len(repaint_seeds))

    ad_job.repaints_per_sample = 1
    ad_job.repaint_target = "current"  # the default "truth" is `sharpen_rows` without ``at``
    ad_job.model = tiny_config("no_joint", spatial=True)
    summary = train_adapters(ad_job, samples, d=Dist(), prompt_fn=fake_prompts)
    assert summary["steps"] == 3 and (tmp_path / "ad" / "log.jsonl").read_text().count("\n") == 3
    assert summary["num_examples"] == 2 * 2  # (1 GT prompt + 1 repaint) per sample
    feats = torch.load(tmp_path / "ad" / "features.pt", weights_only=False)
    assert feats["point_pos"][0].shape == (32, 3) and feats["joint_pos"][1].shape == (4, 3)
    assert feats["regions"][0].shape == (1, 32) and feats["prompts"].shape[:2] == (2, 2)
    pred = load_pretrained(SkinningPredictor, tmp_path / "ad")
    assert pred.config.spatial
    for k, v in bb.state_dict().items():  # the backbone did not move
        assert torch.equal(pred.backbone.state_dict()[k], v), k
    s = samples[1]
    v = np.asarray(s.mesh.vertices, np.float32)
    lat = pred.backbone.encode_shape(torch.from_numpy(np.concatenate([v, v], 1)[None, :64]))
    w = predict_weights(pred, v, v, s.skeleton, lat, vis.encode(torch.rand(1, 3, 64, 64)))
    assert w.shape == (len(v), 4)
    from viprig.prompts.positions import prompt_positions
    from viprig.view_select import select_view

    pos = prompt_positions(s.mesh, s.skeleton, select_view(s.mesh, s.skeleton)[0])
    w = predict_weights(pred, v, v, s.skeleton, lat, vis.encode(torch.rand(1, 3, 64, 64)), positions=pos)
    assert w.shape == (len(v), 4)


def test_prompt_grid_positions():
    from viprig.models.adapters import prompt_grid

    pos, is_patch = prompt_grid(1 + 4)
    assert not is_patch[0] and is_patch[1:].all()
    torch.testing.assert_close(pos[1:], torch.tensor([[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5], [0.5, 0.5]]))
    pos, is_patch = prompt_grid(9)  # no CLS: row-major, x across a row
    assert is_patch.all() and pos[1, 0] > pos[0, 0] and pos[3, 1] > pos[0, 1]
    with pytest.raises(ValueError):
        prompt_grid(7)


def test_prompt_positions_project_and_flag_visibility():
    import trimesh

    from viprig.prompts.positions import prompt_positions
    from viprig.view import View

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    sk = Skeleton(np.array([[0.0, 0.0, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, 3.0]]), np.array([-1, 0, 1]))
    view = View.canonical("front", size=128)  # looks along -z
    vpos, jpos = prompt_positions(mesh, sk, view)
    v = np.asarray(mesh.vertices)
    assert vpos.shape == (len(v), 3) and jpos.shape == (3, 3) and vpos.dtype == np.float32
    assert (np.abs(vpos[:, :2]) <= 1).all()
    assert vpos[v[:, 2] > 0.2, 2].all() and not vpos[v[:, 2] < -0.2, 2].any()  # front seen, back hidden
    assert jpos[0, 2] == 1 and jpos[1, 2] == 1  # joints inside the sphere
    assert jpos[1, 1] < jpos[0, 1]  # the upper joint sits higher in the image (v grows downwards)
    top = v[:, 1].argmax()
    assert abs(vpos[top, 1] + 0.5 / view.extent) < 0.02  # y = 0.5 at the top of an unfitted view


def test_spatial_adapter_reads_the_prompt_near_its_projection():
    """A point's adapter output changes far more when the paint at its own projection changes than elsewhere."""
    torch.manual_seed(0)
    m = SkinningPredictor(tiny_config("full", spatial=True, num_queries=16)).eval()
    with torch.no_grad():
        for name, p in m.named_parameters():
            if name.endswith(("alpha", "beta")):
                p.fill_(1.0)
    g = 8
    tokens = torch.randn(1, 1 + g * g, VIS_DIM)
    edited = tokens.clone()
    corner = [1 + r * g + c for r in range(2) for c in range(2)]  # the top-left 2x2 patches
    edited[0, corner] += 3 * torch.randn(len(corner), VIS_DIM)
    pos = torch.tensor([[[-0.85, -0.85, 1.0], [0.85, 0.85, 1.0], [0.85, -0.85, 1.0]]])  # near, far, far
    h = torch.randn(1, 3, 32)
    with torch.no_grad():
        a = m.injection(tokens).post_point(h, pos)
        b = m.injection(edited).post_point(h, pos)
    change = (a - b).norm(dim=-1)[0]
    assert change[0] > 3 * change[1] and change[0] > 3 * change[2], change


def test_sharpen_rows_and_local_repaint():
    from viprig.train.rigidity_prompts import sharpen_rows

    q = torch.tensor([[0.6, 0.4, 0.0], [0.2, 0.3, 0.5], [0.5, 0.5, 0.0]])
    out = sharpen_rows(q, torch.tensor([True, False, False]))
    torch.testing.assert_close(out, torch.tensor([[1.0, 0.0, 0.0], [0.2, 0.3, 0.5], [0.5, 0.5, 0.0]]))
    assert sharpen_rows(q, torch.zeros(3, dtype=torch.bool)) is q
    at_given = sharpen_rows(q, torch.tensor([True, True, False]), at=torch.tensor([1, 0, 2]))  # "current" owners
    torch.testing.assert_close(at_given, torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.5, 0.0]]))


def _with_rgb(pos: dict, seed: int = 2) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {k: torch.cat([v, torch.rand(*v.shape[:2], 3, generator=g) * v[..., 2:3]], -1) for k, v in pos.items()}


def test_with_pixels_reads_the_colour_under_each_visible_point():
    from viprig.prompts.positions import with_pixels

    img = np.zeros((4, 4, 3), np.uint8)
    img[0, 3] = (255, 0, 0)  # top-right pixel
    img[2, 1] = (0, 255, 51)
    pos = np.array([[0.9, -0.9, 1], [-0.4, 0.1, 1], [0.9, -0.9, 0], [1.0, 1.0, 1]], np.float32)
    out = with_pixels(pos, img)
    np.testing.assert_array_equal(out[:, :3], pos)
    np.testing.assert_allclose(out[:, 3:], [[1, 0, 0], [0, 1, 0.2], [0, 0, 0], [0, 0, 0]], atol=1e-6)
    tensor = torch.from_numpy(img).permute(2, 0, 1).float() / 255  # the training cache's layout
    np.testing.assert_allclose(with_pixels(pos, tensor), out, atol=1e-6)


def _fresh_is_the_backbone_and_every_trainable_part_learns(m: SkinningPredictor, open_up, **inputs) -> None:
    """Identity at init; then, with ``open_up(m)`` leaving the identity init, every trainable part gets a gradient."""
    pts, joints, hops, mask, lat, tokens = batch()
    with torch.no_grad():
        fresh = m(pts, joints, hops, mask, lat, tokens, **inputs)
        assert torch.equal(fresh, m.backbone(pts, joints, hops, mask, lat))
        open_up(m)
    m.freeze_backbone()
    m.train()
    m.backbone.eval()
    q = torch.softmax(torch.randn(2, 150, 6), -1).masked_fill(~mask[:, None], 0)
    log_w = m(pts, joints, hops, mask, lat, tokens, log=True, **inputs)
    kl_loss(log_w, q / q.sum(-1, keepdim=True), mask).backward()
    for name, p in m.named_parameters():
        assert (p.grad is not None and p.grad.abs().sum() > 0) == p.requires_grad, name


def _open_gates(m: SkinningPredictor) -> None:
    for a in m.adapters.values():
        a.alpha.fill_(0.5)
        a.beta.fill_(0.5)


def _perturb_gamma_head(m: SkinningPredictor) -> None:
    m.gamma_head.mlp[-1].weight.normal_()  # the multiplier varies from point to point


@pytest.mark.exact
def test_pixel_read_fresh_is_the_backbone_and_every_part_trains():
    _fresh_is_the_backbone_and_every_trainable_part_learns(
        model("full", spatial=True, pixel_read=True), _open_gates, **_with_rgb(positions())
    )
    with pytest.raises(RigError, match="spatial"):
        model("full", spatial=False, pixel_read=True)


@pytest.mark.exact
def test_pixel_read_point_sees_its_own_paint_only():
    """Repainting the pixel under one point changes that point's adapter output and no other point's."""
    m = model("full", spatial=True, pixel_read=True)
    with torch.no_grad():
        for name, p in m.named_parameters():
            if name.endswith(("alpha", "beta")):
                p.fill_(1.0)
    tokens = torch.randn(1, 10, VIS_DIM)
    rows = [[-0.5, -0.5, 1.0, 0.9, 0.1, 0.1], [0.5, 0.5, 1.0, 0.2, 0.2, 0.9], [0.0, 0.3, 1.0, 0.5, 0.5, 0.5]]
    pos = torch.tensor([rows])
    edited = pos.clone()
    edited[0, 0, 3:] = torch.tensor([0.1, 0.1, 0.9])
    h = torch.randn(1, 3, 32)
    with torch.no_grad():
        a, b = (m.injection(tokens).post_point(h, p) for p in (pos, edited))
    change = (a - b).norm(dim=-1)[0]
    assert change[0] > 0 and torch.equal(change[1:], torch.zeros(2))


@pytest.mark.parametrize("kind", [{}, {"pixel_read": True}, {"variant": "explicit", "pixel_read": True}])
def test_pipeline_gives_a_spatial_predictor_the_prompt_view_positions(monkeypatch, kind):
    """`Rigger.predict_skinning` hands a spatial model the positions of the view the prompt was drawn in."""
    import trimesh
    from _toy import tube

    import viprig.models.skinning_predictor as predictor
    from viprig.baselines import bone_heat_weights
    from viprig.models.visual_encoder import VisualEncoder, VisualEncoderConfig
    from viprig.pipeline import Rigger
    from viprig.prompts import rigidity_prompt
    from viprig.view_select import select_view

    V, F = tube(n_rings=16, n_sides=10, radius=0.15)
    mesh = trimesh.Trimesh(V, F, process=False)
    sk = Skeleton(np.stack([np.zeros(3), np.linspace(-0.8, 0.8, 3), np.zeros(3)], 1), np.arange(3) - 1)
    torch.manual_seed(0)
    kind = dict(kind)
    cfg = tiny_config(kind.pop("variant", "full"), spatial=True, num_queries=16, **kind)
    cfg.backbone.shape.num_points = 64
    pred = SkinningPredictor(cfg).eval()  # a pixel-read model fails on 3-column positions: it runs only on 6
    vis = VisualEncoder(VisualEncoderConfig(hidden_size=VIS_DIM, num_layers=1, heads=2)).eval()
    seen = []
    real = predictor.prompt_positions
    monkeypatch.setattr(predictor, "prompt_positions", lambda *a, **k: seen.append(a[2]) or real(*a, **k))
    view = select_view(mesh, sk)[0]
    prompt = rigidity_prompt(mesh, bone_heat_weights(V, F, sk), view)
    w = Rigger(skinning_model=pred, visual_encoder=vis).predict_skinning(mesh, sk, prompt, view)
    assert w.shape == (len(V), 3) and seen == [view]
