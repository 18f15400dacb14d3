"""The geometric prior in the skinning backbone (issue 19): off = today's head, on = ``γ·cos − s·d``, plumbed
through the predictor, `predict_weights`, the Rigger and the backbone job (tiny configs, CPU)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh
from _tiny_models import VIS_DIM, batch, tiny_config
from _tiny_train import fake_samples, tiny_train

from viprig.baselines.geodesic_prior import SIGMA, geodesic_prior
from viprig.errors import RigError
from viprig.models.skinning_backbone import SkinningBackbone, SkinningBackboneConfig
from viprig.models.skinning_predictor import VARIANTS, SkinningPredictor, predict_weights
from viprig.skeleton import Skeleton

torch.set_num_threads(1)


def prior_config(variant: str = "full", **kw):
    cfg = tiny_config(variant, **kw)
    return replace(cfg, backbone=replace(cfg.backbone, prior=True))


def backbones(seed: int = 0) -> tuple[SkinningBackbone, SkinningBackbone]:
    """A backbone without the prior and one with it, sharing every other weight."""
    torch.manual_seed(seed)
    off = SkinningBackbone(tiny_config().backbone).eval()
    on = SkinningBackbone(prior_config().backbone).eval()
    missing, unexpected = on.load_state_dict(off.state_dict(), strict=False)
    assert missing == ["prior_log_scale"] and not unexpected
    return off, on


def distances(B: int = 2, N: int = 150, J: int = 6, seed: int = 3) -> torch.Tensor:
    """(B, N, J) random distances, some beyond the clamp."""
    return torch.rand(B, N, J, generator=torch.Generator().manual_seed(seed)) * 0.4


def test_defaults_are_the_prior_alone_baseline_and_off():
    cfg = SkinningBackboneConfig()
    assert cfg.prior is False and cfg.prior_sigma == SIGMA  # the bias starts as prior_weights' logits
    assert cfg.prior_limit == geodesic_prior.__kwdefaults__["limit"]
    assert "prior_log_scale" not in SkinningBackbone(cfg).state_dict()  # shipped weights load strictly
    _, on = backbones()
    assert math.isclose(float(on.prior_scale.detach()), 1 / SIGMA, rel_tol=1e-6)


@pytest.mark.exact
def test_zero_distances_give_todays_head_exactly():
    off, on = backbones()
    pts, joints, hops, mask, lat, _ = batch()
    with torch.no_grad():
        for log in (False, True):
            base = off(pts, joints, hops, mask, lat, log=log)
            assert torch.equal(on(pts, joints, hops, mask, lat, log=log, prior=torch.zeros(2, 150, 6)), base)


def test_the_bias_is_minus_s_times_clamped_distance():
    off, on = backbones()
    pts, joints, hops, mask, lat, _ = batch()
    d = distances()
    with torch.no_grad():
        on.prior_log_scale.fill_(math.log(7.0))
        want = (off(pts, joints, hops, mask, lat, log=True) - 7.0 * d.clamp(0, 0.3)).log_softmax(-1)
        got = on(pts, joints, hops, mask, lat, log=True, prior=d)
    real = mask[:, None, :].expand_as(got)
    torch.testing.assert_close(got[real], want[real], atol=1e-5, rtol=1e-5)
    assert torch.isneginf(got[~real]).all()


def test_prior_is_required_with_it_and_refused_without():
    off, on = backbones()
    pts, joints, hops, mask, lat, _ = batch()
    with pytest.raises(ValueError, match="pass prior"):
        on(pts, joints, hops, mask, lat)
    with pytest.raises(ValueError, match="no geometric prior"):
        off(pts, joints, hops, mask, lat, prior=distances())
    with pytest.raises(ValueError, match="shape"):
        on(pts, joints, hops, mask, lat, prior=distances(N=149))


@pytest.mark.exact
@pytest.mark.parametrize("variant", VARIANTS)
def test_fresh_adapters_give_the_prior_backbone_exactly(variant):
    torch.manual_seed(0)
    m = SkinningPredictor(prior_config(variant)).eval()
    pts, joints, hops, mask, lat, tokens = batch()
    d = distances()
    with torch.no_grad():
        base = m.backbone(pts, joints, hops, mask, lat, prior=d)
        assert torch.equal(m(pts, joints, hops, mask, lat, prior=d), base)
        assert torch.equal(m(pts, joints, hops, mask, lat, tokens, prior=d), base)
        f_p = m.backbone.point_stream(pts, lat)
        f_j = m.backbone.joint_stream(joints, hops, mask, lat)
        assert torch.equal(m.match(f_p, f_j, mask, tokens, prior=d), base)  # the adapter-training path


@pytest.mark.parametrize("variant", ["full", "explicit"])
def test_chunked_equals_unchunked_with_the_prior(variant):
    torch.manual_seed(0)
    m = SkinningPredictor(prior_config(variant)).eval()
    with torch.no_grad():  # non-identity adapters, so the prompt path is exercised too
        for p in m.parameters():
            if not p.any():
                p.normal_(0.0, 0.5)
    pts, joints, hops, mask, lat, tokens = batch()
    d = distances()
    context = pts[:, ::3]
    with torch.no_grad():
        full = m(pts, joints, hops, mask, lat, tokens, context=context, prior=d, log=True)
        chunked = m(pts, joints, hops, mask, lat, tokens, context=context, prior=d, log=True, chunk=37)
    torch.testing.assert_close(chunked, full, atol=1e-5, rtol=1e-5)


def test_gradient_reaches_the_prior_scale():
    from viprig.train.skinning import BackboneLoss

    _, on = backbones()
    on.train()
    pts, joints, hops, mask, lat, _ = batch()
    target = torch.softmax(torch.randn(2, 150, 6), -1) * mask[:, None]
    target = target / target.sum(-1, keepdim=True)
    loss = BackboneLoss(on)(pts, joints, hops, mask, target, latents=lat, prior=distances())
    loss.backward()
    assert on.prior_log_scale.grad is not None and on.prior_log_scale.grad.abs() > 0


def _capsule_rig() -> tuple[trimesh.Trimesh, Skeleton]:
    mesh = trimesh.creation.capsule(height=1.2, radius=0.3, count=[12, 12])
    mesh.vertices /= np.abs(mesh.vertices).max()
    sk = Skeleton(np.array([[0, 0, -0.6], [0, 0, 0], [0, 0, 0.6]]), np.array([-1, 0, 1]))
    return mesh, sk


def test_predict_weights_and_the_rigger_pass_the_prior():
    from viprig.pipeline import Rigger, _shape_latents

    mesh, sk = _capsule_rig()
    off, on = backbones()
    v = np.asarray(mesh.vertices, np.float32)
    n = np.asarray(mesh.vertex_normals, np.float32)
    with torch.no_grad():
        lat = _shape_latents(on, mesh)[0]
    d = geodesic_prior(v, mesh.faces, sk)
    w = predict_weights(on, v, n, sk, lat, prior=d, chunk=50)
    np.testing.assert_allclose(w.sum(1), 1, atol=1e-5)
    with pytest.raises(RigError, match="needs the geometric prior"):
        predict_weights(on, v, n, sk, lat)
    with pytest.raises(RigError, match="has no geometric prior"):
        predict_weights(off, v, n, sk, lat, prior=d)
    with pytest.raises(RigError, match="shape"):
        predict_weights(on, v, n, sk, lat, prior=d[:-1])
    # the Rigger computes the prior itself for a backbone that has one (and only then)
    for net, d_net in ((on, d), (off, None)):
        rigger = Rigger(skinning_model=net)
        want = predict_weights(net, v, n, sk, lat, prior=d_net, prune=rigger.config.skin_prune)
        np.testing.assert_allclose(rigger.predict_skinning(mesh, sk), want, atol=1e-6, rtol=0)


def test_cached_prior_is_the_prior_of_exactly_its_input(tmp_path):
    from viprig.train.skin_data import cached_prior

    s = fake_samples(2)
    prior = cached_prior(tmp_path)
    first = prior(s[0])
    assert len(list(tmp_path.glob("*.npy"))) == 1
    np.testing.assert_array_equal(first, geodesic_prior(s[0].mesh.vertices, s[0].mesh.faces, s[0].skeleton))
    np.testing.assert_array_equal(prior(s[0]), first)  # read back
    assert prior(s[1]).shape == (len(s[1].mesh.vertices), s[1].skeleton.num_joints)
    assert len(list(tmp_path.glob("*.npy"))) == 2


def test_heat_prior_alone_is_floored_bone_heat():
    from viprig.baselines import bone_heat_weights, prior_weights, skinning_prior
    from viprig.baselines.priors import HEAT_FLOOR

    mesh, sk = _capsule_rig()
    d = skinning_prior(mesh.vertices, mesh.faces, sk, "heat")
    w = bone_heat_weights(mesh.vertices, mesh.faces, sk).astype(np.float64)
    assert (d >= 0).all() and np.all(d[w == 1.0] == 0)
    # the backbone's bias at init, −d / σ, is ln(w + floor) up to a constant per vertex: its softmax is bone heat
    want = (w + HEAT_FLOOR) / (w + HEAT_FLOOR).sum(1, keepdims=True)
    np.testing.assert_allclose(prior_weights(d, SIGMA), want, rtol=0, atol=1e-6)  # prior_weights is float32
    with pytest.raises(ValueError, match="unknown prior kind"):
        skinning_prior(mesh.vertices, mesh.faces, sk, "voxels")


def test_prior_kind_is_checked_keys_the_cache_and_reaches_the_rigger(tmp_path):
    from viprig.baselines import skinning_prior
    from viprig.pipeline import Rigger, _shape_latents
    from viprig.train.skin_data import cached_prior, prior_tag

    with pytest.raises(ValueError, match="prior_kind"):
        SkinningBackboneConfig(prior_kind="voxels")
    assert prior_tag("geodesic") == "geodesic_prior/v1"  # the geodesic caches written before kinds existed stay valid
    s = fake_samples(1)[0]
    heat, geo = cached_prior(tmp_path, "heat")(s), cached_prior(tmp_path)(s)
    assert len(list(tmp_path.glob("*.npy"))) == 2  # one file per kind
    np.testing.assert_array_equal(heat, skinning_prior(s.mesh.vertices, s.mesh.faces, s.skeleton, "heat"))
    assert not np.allclose(heat, geo)
    mesh, sk = _capsule_rig()
    _, on = backbones()
    on.config.prior_kind = "heat"
    v, n = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.vertex_normals, np.float32)
    with torch.no_grad():
        lat = _shape_latents(on, mesh)[0]
    rigger = Rigger(skinning_model=on)
    want = predict_weights(on, v, n, sk, lat, prior=skinning_prior(v, mesh.faces, sk, "heat"),
                           prune=rigger.config.skin_prune)  # fmt: skip
    np.testing.assert_allclose(rigger.predict_skinning(mesh, sk), want, atol=1e-6, rtol=0)


def test_the_rigger_reuses_the_prior_while_the_mesh_and_skeleton_stay_the_same(monkeypatch):
    import viprig.baselines
    from viprig.pipeline import Rigger

    calls = []
    real = viprig.baselines.skinning_prior
    monkeypatch.setattr(viprig.baselines, "skinning_prior", lambda *a: calls.append(1) or real(*a))
    mesh, sk = _capsule_rig()
    _, on = backbones()
    rigger = Rigger(skinning_model=on)
    first = rigger.predict_skinning(mesh, sk)
    np.testing.assert_array_equal(rigger.predict_skinning(mesh, sk), first)  # a repaint: the same prior, reused
    assert len(calls) == 1
    kept = rigger._prior_memo[1]
    moved = Skeleton(sk.joints + np.float32([0.0, 0.05, 0.0]), sk.parents)
    rigger.predict_skinning(mesh, moved)  # another skeleton: computed again, and kept instead
    assert len(calls) == 2
    v = np.asarray(mesh.vertices, np.float32)
    want = np.asarray(real(v, np.asarray(mesh.faces), moved, "geodesic"), np.float32)  # kept as the network reads it
    np.testing.assert_array_equal(rigger._prior_memo[1], want)
    assert not np.array_equal(rigger._prior_memo[1], kept)
    on.config.prior_kind = "heat"  # the kind is part of the key
    rigger.predict_skinning(mesh, moved)
    assert len(calls) == 3
    assert not rigger._prior_memo[1].flags.writeable  # nothing downstream can change the kept prior


def test_gamma_calibration_scans_restores_and_keeps_the_lowest_l1():
    from viprig.baselines import bone_heat_weights
    from viprig.bench.cases import Case
    from viprig.train.skin_temperature import best_factor, temperature_table

    rows = [{"factor": 1.0, "l1": 0.6}, {"factor": 0.5, "l1": 0.55}, {"factor": 0.25, "l1": 0.55}]
    assert best_factor(rows) == 0.5  # a tie goes to the larger factor: the trained γ changed least
    mesh, sk = _capsule_rig()
    net, _ = backbones()  # without the prior, so the network's term is all there is and γ must show
    case = Case("capsule", mesh, sk, bone_heat_weights(mesh.vertices, mesh.faces, sk), [sk], 0, kind="humanoid")
    g0 = float(net.gamma.detach())
    table = temperature_table(net, [case], [1.0, 0.05])
    assert [r["factor"] for r in table] == [1.0, 0.05] and set(table[0]["per_kind"]) == {"humanoid"}
    assert math.isclose(table[1]["gamma"], 0.05 * g0, rel_tol=1e-6)
    assert float(net.gamma.detach()) == g0  # restored
    assert table[0]["l1"] != table[1]["l1"]  # the factor reaches the head


def test_real_example_count_is_the_fraction():
    from viprig.train.common import real_example_count

    assert real_example_count(100, 0.0) == 0
    assert real_example_count(100, 0.5) == 100
    assert real_example_count(90, 0.25) == 30
    with pytest.raises(ValueError):
        real_example_count(100, 1.0)


def _real_rigs(n: int = 2):
    from viprig.real_rigs import REAL_TRAIN, load_real_rigs

    if not (REAL_TRAIN / "manifest.json").is_file():
        pytest.skip("../shared/real-rigs-train is not here")
    return load_real_rigs(split="train", rigid=False, limit=n)


def test_real_examples_are_augmented_exactly_and_carry_their_prior():
    from viprig.real_rigs import augment
    from viprig.train.skin_data import RealExamples, cached_prior

    rigs = _real_rigs()
    ex = RealExamples(rigs, 4, 64, 32, seed=0, first=10, prior=cached_prior(None))
    a, b = ex.example(1), ex.example(1)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)  # a pure function of (seed, k)
    assert not np.array_equal(ex.example(3)["points"], a["points"])  # same rig, another augmentation
    rig = augment(rigs[1], 11)  # example 1 is rig 1 with the seed of global example 11
    v = np.random.default_rng([0, 11]).choice(len(rig.mesh.vertices), 64, replace=len(rig.mesh.vertices) < 64)
    np.testing.assert_array_equal(a["prior"], geodesic_prior(rig.mesh.vertices, rig.mesh.faces, rig.skeleton)[v])
    np.testing.assert_array_equal(a["target"], rig.weights[v])
    assert a["joints"].shape == (rig.skeleton.num_joints, 9) and a["surface"].shape == (32, 6)


def test_backbone_job_trains_with_the_prior_and_real_rigs_and_resumes(tmp_path):
    from viprig.hub import load_pretrained
    from viprig.train.skinning import SkinningBackboneJob, train_backbone

    rigs = _real_rigs()
    bb = replace(tiny_config().backbone, prior=True)

    def job(out, **kw):
        return SkinningBackboneJob(model=bb, train=tiny_train(4, **kw), out=str(out), num_points=32,
                                   subsets_per_sample=1, real_fraction=0.5)  # fmt: skip

    summary = train_backbone(job(tmp_path / "a"), fake_samples(2), real=rigs)
    assert summary["num_examples"] == 4 and summary["steps"] == 4
    assert any((tmp_path / "a" / "prior-cache").glob("*.npy"))
    m = load_pretrained(SkinningBackbone, tmp_path / "a")
    assert m.config.prior and float(m.prior_scale.detach()) != pytest.approx(1 / SIGMA)  # the scale trained
    train_backbone(job(tmp_path / "b", stop_at=2), fake_samples(2), real=rigs)
    train_backbone(job(tmp_path / "b"), fake_samples(2), real=rigs, resume=True)
    resumed = load_pretrained(SkinningBackbone, tmp_path / "b")
    for (k, p), q in zip(m.state_dict().items(), resumed.state_dict().values()):
        torch.testing.assert_close(p, q, atol=1e-5, rtol=1e-4, msg=k)


# ---------------------------------------------------------------------------------- the adapter job


def _adapter_parts(tmp_path, prior: bool) -> tuple[str, str]:
    """A tiny frozen backbone (with or without the prior) and visual encoder saved under ``tmp_path``."""
    from viprig.hub import save_pretrained
    from viprig.models.visual_encoder import VisualEncoder, VisualEncoderConfig

    torch.manual_seed(0)
    bb = SkinningBackbone((prior_config() if prior else tiny_config()).backbone)
    vis = VisualEncoder(VisualEncoderConfig(image_size=32, patch_size=8, hidden_size=VIS_DIM, num_layers=1, heads=2))
    save_pretrained(bb, bb.config, tmp_path / "bb")
    save_pretrained(vis, vis.config, tmp_path / "vis")
    return str(tmp_path / "bb"), str(tmp_path / "vis")


def _fake_prompts(s, view, seeds, repaint_seeds):
    """Seeded random images; each repaint makes the upper half of the mesh rigid."""
    images = [torch.rand(3, 32, 32, generator=torch.Generator().manual_seed(k)) for k in [*seeds, *repaint_seeds]]
    region = np.asarray(s.mesh.vertices)[:, 1] > 0
    return torch.stack(images), np.stack([region] * len(repaint_seeds))


def _adapter_job(parts: tuple[str, str], out, **kw):
    from viprig.train.skinning import SkinningAdaptersJob

    backbone, visual = parts
    return SkinningAdaptersJob(
        model=tiny_config("explicit", spatial=True, pixel_read=True), train=tiny_train(2), backbone=backbone,
        visual=visual, out=str(out), max_samples=0, num_points=32, prompts_per_sample=1, repaints_per_sample=1,
        points_per_step=16, **kw,
    )  # fmt: skip


def _first_loss(out) -> float:
    return json.loads((out / "log.jsonl").read_text().splitlines()[0])["loss"]


def test_adapter_job_caches_and_trains_with_the_prior(tmp_path):
    from viprig.train.loop import Dist
    from viprig.train.skinning_adapters import train_adapters

    samples = fake_samples(2)
    parts = _adapter_parts(tmp_path, prior=True)
    summary = train_adapters(_adapter_job(parts, tmp_path / "a"), samples, d=Dist(), prompt_fn=_fake_prompts)
    assert summary["steps"] == 2 and np.isfinite(summary["final_loss"])
    assert len(list((tmp_path / "a" / "prior-cache").glob("*.npy"))) == 2
    feats = torch.load(tmp_path / "a" / "features.pt", weights_only=False)
    assert feats["stamp"]["prior"] == "geodesic_prior/v1"
    for i, s in enumerate(samples):  # the prior of the whole mesh at the cached vertex subset
        verts = np.random.default_rng([0, i]).choice(len(s.mesh.vertices), 32, replace=len(s.mesh.vertices) < 32)
        want = geodesic_prior(s.mesh.vertices, s.mesh.faces, s.skeleton)[verts]
        np.testing.assert_array_equal(feats["prior"][i].numpy(), want.astype(np.float32))

    # the cached prior reaches the loss: the same cache gives the same first loss, a changed prior another
    for name, scale in (("same", 1.0), ("changed", 0.0)):
        (tmp_path / name).mkdir()
        changed = {**feats, "prior": [p * scale for p in feats["prior"]]}
        torch.save(changed, tmp_path / name / "features.pt")
        train_adapters(_adapter_job(parts, tmp_path / name), samples, d=Dist(), prompt_fn=_fake_prompts)
    assert _first_loss(tmp_path / "same") == _first_loss(tmp_path / "a")
    assert _first_loss(tmp_path / "changed") != pytest.approx(_first_loss(tmp_path / "a"))


def test_adapter_job_without_the_prior_keeps_its_cache_stamp(tmp_path):
    from viprig.train.loop import Dist
    from viprig.train.skinning_adapters import train_adapters

    parts = _adapter_parts(tmp_path, prior=False)
    train_adapters(_adapter_job(parts, tmp_path / "a"), fake_samples(2), d=Dist(), prompt_fn=_fake_prompts)
    feats = torch.load(tmp_path / "a" / "features.pt", weights_only=False)
    assert feats["stamp"] == {"backbone": parts[0], "visual": parts[1], "data": "data/synthrig", "n": 2, "seed": 0,
                              "prompts": 1, "points": 32, "repaints": 1, "format": 3}  # fmt: skip
    assert "prior" not in feats and not (tmp_path / "a" / "prior-cache").exists()


def test_adapter_job_adds_augmented_real_rigs(tmp_path):
    from viprig.train.loop import Dist
    from viprig.train.skinning_adapters import train_adapters

    rigs = _real_rigs()
    parts = _adapter_parts(tmp_path, prior=True)
    job = _adapter_job(parts, tmp_path / "a", real_fraction=0.5)
    summary = train_adapters(job, fake_samples(2), d=Dist(), prompt_fn=_fake_prompts, real=rigs)
    assert summary["num_examples"] == (2 + 2) * 2 and summary["steps"] == 2
    feats = torch.load(tmp_path / "a" / "features.pt", weights_only=False)
    assert feats["stamp"]["real"] == {"root": "", "rigs": 2, "count": 2} and len(feats["prior"]) == 4
    assert feats["f_j"][3].shape[0] == rigs[1].skeleton.num_joints  # sample 3 is an augmentation of rig 1
