"""Invariants of the stage-1 models (timm-style, tiny configs, CPU): identity at init, frozen parts,
gradients, valid decoding, KV cache = recompute, save → load, determinism, encoder invariances."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from _tiny_models import MEDIA_DIM, tiny_backbone_config, tiny_generator

from viprig.errors import RigError
from viprig.hub import config_from_dict, config_to_dict, load_pretrained, read_config, save_pretrained
from viprig.models.sampling import sample_surface
from viprig.models.shape_encoder import ShapeEncoder, ShapeEncoderConfig, farthest_point_sample
from viprig.models.skeleton_backbone import SkeletonBackbone
from viprig.models.skeleton_decoding import sub_bin_offset
from viprig.models.skeleton_generator import FUSIONS, SkeletonGenerator, SkeletonGeneratorConfig, adapter_layers
from viprig.models.visual_encoder import VisualEncoder, VisualEncoderConfig, patchify
from viprig.skeleton import Skeleton
from viprig.tokenizer import BOS, EOS, SkeletonTokenizer, anchor_points

torch.set_num_threads(1)


def inputs(seed: int = 0, B: int = 2, T: int = 12):
    g = torch.Generator().manual_seed(seed)
    points = torch.randn(B, 128, 6, generator=g)
    tokens = torch.randint(0, 256, (B, T), generator=g)
    tokens[:, 0] = BOS
    prompt = torch.randn(B, 9, MEDIA_DIM, generator=g)
    return points, tokens, prompt


@pytest.mark.exact
@pytest.mark.parametrize("fusion", ["full", "ca2", "ca4"])
def test_fresh_adapters_are_exactly_the_backbone(fusion):
    gen = tiny_generator(fusion)
    points, tokens, prompt = inputs()
    lat = gen.backbone.encode_shape(points)
    with torch.no_grad():
        assert torch.equal(gen(lat, tokens, prompt), gen.backbone(lat, tokens))
        assert torch.equal(gen(lat, tokens, None), gen.backbone(lat, tokens))


def test_adapter_placement():
    assert adapter_layers("full", 8) == list(range(8))
    assert adapter_layers("ca2", 8) == [1, 3, 5, 7]
    assert adapter_layers("ca4", 8) == [3, 7]
    assert adapter_layers("prefix", 8) == []
    with pytest.raises(RigError):
        adapter_layers("bogus", 8)


@pytest.mark.exact
def test_prefix_variant_trains_only_the_resampler():
    # Prefix changes the sequence the frozen backbone sees, so no identity at init; what must hold is that
    # no prompt means exactly the backbone, and that the resampler is the only trainable part.
    gen = tiny_generator("prefix").freeze_backbone()
    assert len(gen.adapters) == 0
    assert {id(p) for p in gen.trainable_parameters()} == {id(p) for p in gen.resampler.parameters()}
    points, tokens, prompt = inputs()
    lat = gen.backbone.encode_shape(points)
    with torch.no_grad():
        assert torch.equal(gen(lat, tokens, None), gen.backbone(lat, tokens))
        assert gen(lat, tokens, prompt).shape == gen.backbone(lat, tokens).shape


@pytest.mark.parametrize("fusion", FUSIONS)
def test_trainable_parameters_and_gradients(fusion):
    gen = tiny_generator(fusion).freeze_backbone().train()
    trainable = {id(p) for p in gen.trainable_parameters()}
    expect = {id(p) for m in (gen.resampler, gen.adapters) for p in m.parameters()}
    assert trainable == expect
    assert trainable == {id(p) for p in gen.parameters() if p.requires_grad}
    for adapter in gen.adapters.values():  # open the gates so every adapter weight is on the gradient path
        adapter.alpha.data.fill_(0.5)
        adapter.beta.data.fill_(0.5)
    points, tokens, prompt = inputs()
    tokens[:, -3:] = EOS
    with torch.no_grad():
        lat = gen.backbone.encode_shape(points)
    gen.loss(lat, tokens, prompt).backward()
    for name, p in gen.named_parameters():
        if id(p) in trainable:
            assert p.grad is not None and torch.isfinite(p.grad).all(), name
            assert p.grad.abs().sum() > 0, name
        else:
            assert p.grad is None, name


def test_closed_gates_still_receive_gradient():
    gen = tiny_generator("full").freeze_backbone().train()
    points, tokens, prompt = inputs()
    gen.loss(gen.backbone.encode_shape(points), tokens, prompt).backward()
    for adapter in gen.adapters.values():
        assert adapter.alpha.grad is not None and adapter.alpha.grad.abs() > 0


@pytest.mark.parametrize("fusion", ["full", "prefix"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_decoding_always_yields_a_valid_tree(fusion, seed):
    gen = tiny_generator(fusion, seed=seed)
    points, _, prompt = inputs(seed, B=1)
    lat = gen.backbone.encode_shape(points)
    for kw in ({"greedy": True}, {"greedy": False}, {"greedy": False, "top_k": 5, "top_p": 0.9, "temperature": 1.5}):
        for p in (None, prompt):
            sk = gen.generate(lat, p, seed=seed, max_joints=12, **kw)
            assert isinstance(sk, Skeleton) and 1 <= sk.num_joints <= 12
            assert np.isfinite(sk.joints).all() and (np.abs(sk.joints) <= 1).all()


def test_sub_bin_offset_is_the_local_mean_bin():
    logits = torch.full((267,), -1e9)
    logits[10], logits[11], logits[14] = 0.0, np.log(3.0), 5.0  # bin 14 lies outside the window of 11
    mask = torch.ones(267, dtype=torch.bool)
    assert sub_bin_offset(logits, mask, 11) == pytest.approx(-0.25)  # (1 * -1 + 3 * 0) / 4
    assert sub_bin_offset(logits, mask, 11, radius=3) == pytest.approx((-1 + 3 * np.exp(5.0)) / (4 + np.exp(5.0)))
    mask[10] = False  # a bin the grammar forbids carries no mass
    assert sub_bin_offset(logits, mask, 11) == pytest.approx(0.0, abs=1e-6)
    assert sub_bin_offset(logits, mask, EOS) == 0.0 and sub_bin_offset(logits, mask, 0) <= 2


def test_generated_joints_sit_at_their_tokens_sub_bin_offsets():
    gen = tiny_generator("full", seed=2)
    points, _, prompt = inputs(2, B=1)
    lat = gen.backbone.encode_shape(points)
    offsets = []
    toks = gen.generate_tokens(lat, prompt, greedy=True, max_joints=12, offsets=offsets)
    assert len(offsets) == len(toks) and all(o == 0 for t, o in zip(toks, offsets) if t >= 256)
    sk, plain = gen.generate(lat, prompt, greedy=True, max_joints=12), SkeletonTokenizer().decode(toks)
    np.testing.assert_array_equal(sk.parents, plain.parents)
    np.testing.assert_allclose(sk.joints, SkeletonTokenizer().decode(toks, offsets).joints)
    assert 0 < np.abs(sk.joints - plain.joints).max() <= 2 / 128 + 1e-6  # within the ±2-bin window


def test_decoding_never_repeats_a_joint():
    # A random backbone is the worst case for loops; every decoded joint must sit in its own bin.
    gen = tiny_generator("full", seed=1)
    points, _, _ = inputs(1, B=1)
    toks = gen.generate_tokens(gen.backbone.encode_shape(points), None, greedy=True, max_joints=40)
    joints = SkeletonTokenizer().decode(toks).joints
    assert len(np.unique(np.round(joints, 5), axis=0)) == len(joints)


def test_token_budget_closes_the_tree():
    torch.manual_seed(0)
    gen = SkeletonGenerator(SkeletonGeneratorConfig(backbone=tiny_backbone_config(max_tokens=24), media_dim=MEDIA_DIM))
    points, _, prompt = inputs(B=1)
    toks = gen.generate_tokens(gen.backbone.encode_shape(points), prompt, greedy=False, seed=3)
    assert toks[0] == BOS and toks[-1] == EOS and len(toks) <= 24
    SkeletonTokenizer().decode(toks)


@pytest.mark.parametrize("fusion", ["full", "ca4", "prefix"])
def test_kv_cache_matches_recompute(fusion):
    gen = tiny_generator(fusion, seed=5).double()
    points, _, prompt = inputs(B=1)
    lat = gen.backbone.encode_shape(points.double())
    for greedy in (True, False):
        kw = {"greedy": greedy, "seed": 7, "max_joints": 15}
        a = gen.generate_tokens(lat, prompt.double(), use_cache=True, **kw)
        b = gen.generate_tokens(lat, prompt.double(), use_cache=False, **kw)
        assert a == b


@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-12), (torch.float32, 2e-5)])
def test_decoding_step_matches_the_generic_cached_path(dtype, tol):
    # `SkeletonBackbone.run` takes one new position with caches through `Block.stepper` (fused, pre-transposed
    # products): the blocks' forward with the same caches to float rounding, step after step and past the caches'
    # first growth (64)
    torch.manual_seed(0)
    bb = SkeletonBackbone(tiny_backbone_config()).eval().to(dtype)
    with torch.no_grad():
        for p in bb.parameters():  # LayerNorm starts at 1 / 0: make every weight count
            p.normal_(0, 0.3)
        lean, generic = [{} for _ in bb.blocks], [{} for _ in bb.blocks]
        prefix = torch.randn(1, 17, 32, dtype=dtype)
        assert torch.equal(bb.run(prefix, caches=lean), bb.run(prefix, caches=generic))  # no step: the same path
        for _ in range(60):
            x = torch.randn(1, 1, 32, dtype=dtype)
            h = x
            for block, cache in zip(bb.blocks, generic):
                h = block(h, causal=True, cache=cache)
            torch.testing.assert_close(bb.run(x, caches=lean), bb.norm(h), rtol=tol, atol=tol)


@pytest.mark.exact
def test_same_seed_same_skeleton():
    gen = tiny_generator()
    points, _, prompt = inputs(B=1)
    lat = gen.backbone.encode_shape(points)
    a = gen.generate(lat, prompt, greedy=False, seed=11, max_joints=10)
    b = gen.generate(lat, prompt, greedy=False, seed=11, max_joints=10)
    assert np.array_equal(a.joints, b.joints) and np.array_equal(a.parents, b.parents)


def test_generate_rejects_bad_arguments():
    gen = tiny_generator()
    points, _, _ = inputs(B=2)
    lat = gen.backbone.encode_shape(points)
    with pytest.raises(RigError):
        gen.generate(lat)  # batch of 2
    with pytest.raises(RigError):
        gen.generate(lat[:1], max_joints=0)
    with pytest.raises(RigError):
        gen.generate(lat[:1], greedy=False, temperature=0.0)


@pytest.mark.exact
@pytest.mark.parametrize("cls", ["generator", "backbone", "visual"])
def test_save_load_gives_identical_output(tmp_path, cls):
    points, tokens, prompt = inputs()
    if cls == "visual":
        model = VisualEncoder(VisualEncoderConfig(image_size=32, patch_size=8, hidden_size=16, num_layers=1, heads=2))
        x = (torch.rand(2, 3, 32, 32),)
    elif cls == "backbone":
        model = SkeletonBackbone(tiny_backbone_config())
        x = (model.encode_shape(points), tokens)
    else:
        model = tiny_generator("ca2")
        for a in model.adapters.values():
            a.alpha.data.fill_(0.3)
        x = (model.backbone.encode_shape(points), tokens, prompt)
    model.eval()
    save_pretrained(model, model.config, tmp_path, card={"steps": 3, "metrics": {"loss": 1.5}})
    assert {"config.json", "model.safetensors", "README.md"} <= {p.name for p in tmp_path.iterdir()}
    assert read_config(tmp_path)["kind"] == model.kind
    loaded = load_pretrained(type(model), tmp_path)
    assert loaded.config == model.config
    with torch.no_grad():
        assert torch.equal(loaded(*x), model(*x))
    with pytest.raises(RigError):
        load_pretrained(ShapeEncoderHolder, tmp_path)


class ShapeEncoderHolder(ShapeEncoder):
    kind = "not-this-kind"
    config_class = ShapeEncoderConfig


def test_config_roundtrip_keeps_types():
    cfg = SkeletonGeneratorConfig(backbone=tiny_backbone_config(), fusion="ca4")
    assert config_from_dict(SkeletonGeneratorConfig, config_to_dict(cfg)) == cfg
    v = config_from_dict(VisualEncoderConfig, config_to_dict(VisualEncoderConfig()))
    assert isinstance(v.mean, tuple) and v == VisualEncoderConfig()
    with pytest.raises(RigError):
        config_from_dict(VisualEncoderConfig, {"no_such_field": 1})


def test_configs_of_earlier_versions_load_without_their_retired_fields():
    """Inference options moved to the pipeline config are dropped; a retired variant that was on is refused."""
    data = config_to_dict(SkeletonGeneratorConfig(backbone=tiny_backbone_config()))
    old = {**data, "sketch_guidance": True, "guide_sigma_uv": 0.7, "coverage": False, "resample_shape": False}
    assert config_from_dict(SkeletonGeneratorConfig, old) == config_from_dict(SkeletonGeneratorConfig, data)
    with pytest.raises(RigError, match="coverage"):
        config_from_dict(SkeletonGeneratorConfig, {**data, "coverage": True})


@pytest.mark.exact
def test_shape_encoder_is_deterministic_and_permutation_invariant():
    torch.manual_seed(0)
    enc = ShapeEncoder(ShapeEncoderConfig(num_latents=16, dim=32, depth=1, heads=2)).eval()
    points = torch.randn(2, 200, 6, dtype=torch.float64)
    enc = enc.double()
    perm = torch.randperm(200)
    with torch.no_grad():
        a, b, c = enc(points), enc(points), enc(points[:, perm])
    assert a.shape == (2, 16, 32)
    assert torch.equal(a, b)
    # the latent set is the same set, in the same FPS order, whatever the input order
    assert torch.allclose(a, c, atol=1e-10)


def test_farthest_point_sampling():
    xyz = torch.randn(3, 100, 3)
    idx = farthest_point_sample(xyz, 20)
    assert idx.shape == (3, 20)
    assert all(len(set(row.tolist())) == 20 for row in idx)
    far = ((xyz - xyz.mean(1, keepdim=True)) ** 2).sum(-1).argmax(1)
    assert torch.equal(idx[:, 0], far)
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    assert torch.equal(farthest_point_sample(xyz, 20, generator=g1), farthest_point_sample(xyz, 20, generator=g2))


def test_sample_surface_is_seeded_and_on_the_surface():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    p1, n1 = sample_surface(mesh, 500, seed=3)
    p2, n2 = sample_surface(mesh, 500, seed=3)
    p3, _ = sample_surface(mesh, 500, seed=4)
    assert p1.shape == n1.shape == (500, 3) and p1.dtype == np.float32
    assert np.array_equal(p1, p2) and np.array_equal(n1, n2) and not np.array_equal(p1, p3)
    r = np.linalg.norm(p1, axis=1)
    assert (r <= 0.5 + 1e-5).all() and (r > 0.45).all()
    assert np.allclose(np.linalg.norm(n1, axis=1), 1, atol=1e-5)
    assert ((n1 * p1).sum(1) > 0).all()  # outward
    with pytest.raises(RigError):
        sample_surface(np.zeros((3, 3)), 10, faces=np.array([[0, 1, 2]]))


def test_visual_encoder_embedded_shapes():
    enc = VisualEncoder(VisualEncoderConfig(image_size=56, patch_size=14, hidden_size=16, num_layers=1, heads=2))
    tok = enc.encode(torch.rand(2, 3, 80, 80))  # resized to 56 → 4×4 patches + CLS
    assert tok.shape == (2, 17, 16) and enc.dim == 16 and enc.grid == 4
    with pytest.raises(RigError):
        enc.encode(torch.rand(2, 1, 56, 56))
    with pytest.raises(RigError):
        VisualEncoder(VisualEncoderConfig(backend="clip"))


def test_visual_encoder_dinov2_backend_from_local_folder(tmp_path):
    from transformers import Dinov2Config, Dinov2Model

    hf = Dinov2Config(
        hidden_size=32, num_hidden_layers=2, num_attention_heads=2, mlp_ratio=2, patch_size=14, image_size=56
    )
    Dinov2Model(hf).save_pretrained(tmp_path / "dino")
    enc = VisualEncoder(VisualEncoderConfig(backend="dinov2", dinov2_path=str(tmp_path / "dino"), image_size=56)).eval()
    with torch.no_grad():
        tok = enc.encode(torch.rand(1, 3, 56, 56))
    assert tok.shape == (1, 17, 32) and enc.dim == 32
    with pytest.raises(RigError):
        VisualEncoder(VisualEncoderConfig(backend="dinov2", dinov2_path=str(tmp_path / "missing")))


def test_patchify_matches_vit_order():
    img = torch.arange(2 * 3 * 8 * 8, dtype=torch.float32).view(2, 3, 8, 8)
    p = patchify(img, 4)
    assert p.shape == (2, 4, 48)
    assert torch.equal(p[0, 1].view(4, 4, 3).permute(2, 0, 1), img[0, :, 0:4, 4:8])


def test_decoding_hook_equals_adapter_forward():
    gen = tiny_generator("full")
    for a in gen.adapters.values():
        a.alpha.data.fill_(0.7)
        a.beta.data.fill_(-0.4)
    _, _, prompt = inputs()
    z = gen.encode_prompt(prompt)
    h = torch.randn(2, 5, 32)
    plain, cached = gen._hook(z), gen._hook(z, cached=True)
    cached.at(None)  # decoding moves the rows between calls
    with torch.no_grad():
        for i in range(4):
            assert torch.allclose(plain(i, h), cached(i, h), atol=1e-6)
    assert gen._hook(None, cached=True) is None


@pytest.mark.exact
def test_from_backbone_copies_weights():
    torch.manual_seed(1)
    bb = SkeletonBackbone(tiny_backbone_config()).eval()
    gen = SkeletonGenerator.from_backbone(bb, media_dim=MEDIA_DIM, fusion="ca2").eval()
    points, tokens, prompt = inputs()
    with torch.no_grad():
        lat = bb.encode_shape(points)
        assert torch.equal(gen(lat, tokens, prompt), bb(lat, tokens))


# ------------------------------------------------------------------------------ spatial anchors (issue #5)


def _project(points: np.ndarray) -> np.ndarray:
    """A front orthographic view of the [-1, 1] cube: u = x, v = -y, visible inside the frame."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    uv = np.stack([p[:, 0], -p[:, 1]], 1) * 1.2
    return np.concatenate([uv, (np.abs(uv) <= 1).all(1, keepdims=True)], 1).astype(np.float32)


def _anchors(tokens: torch.Tensor) -> torch.Tensor:
    rows = []
    for seq in tokens.tolist():
        points, known = anchor_points(seq)
        rows.append(torch.from_numpy(_project(points) * known[:, None]))
    return torch.stack(rows).to(tokens.device)  # (B, T, 3)


def spatial_generator(seed: int = 0, open_gates: bool = False, sketch_read: bool = False) -> SkeletonGenerator:
    gen = tiny_generator("full", seed=seed, spatial=True, sketch_read=sketch_read, read_size=3)
    if open_gates:
        for a in gen.adapters.values():
            a.alpha.data.fill_(0.6)
            a.beta.data.fill_(-0.5)
    return gen


def sketch_images(B: int = 2, seed: int = 5) -> torch.Tensor:
    return torch.rand(B, 3, 32, 32, generator=torch.Generator().manual_seed(seed))


MODES = [{}, {"sketch_read": True}]


@pytest.mark.exact
@pytest.mark.parametrize("mode", MODES)
def test_fresh_spatial_adapters_are_exactly_the_backbone(mode):
    gen = spatial_generator(**mode)
    points, tokens, prompt = inputs()
    lat = gen.backbone.encode_shape(points)
    with torch.no_grad():
        assert torch.equal(gen(lat, tokens, prompt, _anchors(tokens), sketch_images()), gen.backbone(lat, tokens))


@pytest.mark.parametrize("mode", MODES)
def test_spatial_trainable_parameters_all_get_gradients(mode):
    gen = spatial_generator(open_gates=True, **mode).freeze_backbone().train()
    points, tokens, prompt = inputs()
    tokens[:, -3:] = EOS
    with torch.no_grad():
        lat = gen.backbone.encode_shape(points)
    prompt = prompt.repeat(1, 2, 1)[:, :17]  # 1 CLS + 4x4 patches
    gen.loss(lat, tokens, prompt, _anchors(tokens), sketch_images()).backward()
    trainable = {id(p) for p in gen.trainable_parameters()}
    assert trainable == {id(p) for p in gen.parameters() if p.requires_grad}
    for name, p in gen.named_parameters():
        if id(p) in trainable:
            assert p.grad is not None and p.grad.abs().sum() > 0, name
        else:
            assert p.grad is None, name
    assert any("log_tau" in n for n, _ in gen.named_parameters())
    assert mode.get("sketch_read", False) == any("image_read" in n for n, _ in gen.named_parameters())


def test_spatial_anchors_change_the_output():
    gen = spatial_generator(open_gates=True)
    points, tokens, prompt = inputs()
    lat = gen.backbone.encode_shape(points)
    a = _anchors(tokens)
    with torch.no_grad():
        moved = a.clone()
        moved[..., :2] = moved[..., :2].flip(-1)
        assert not torch.allclose(gen(lat, tokens, prompt, a), gen(lat, tokens, prompt, moved))


@pytest.mark.parametrize("mode", MODES)
def test_spatial_decoding_sees_the_anchors_teacher_forcing_trains_on(monkeypatch, mode):
    # The logits of every decoding step must be the teacher-forced logits of the decoded sequence with
    # the anchors `anchor_points` gives it: training and decoding read the same positions.
    from viprig.models import skeleton_decoding as sd

    gen = spatial_generator(seed=3, open_gates=True, **mode).double()
    points, _, prompt = inputs(B=1)
    img = sketch_images(B=1).double()
    lat = gen.backbone.encode_shape(points.double())
    seen, pick = [], sd.pick_token
    monkeypatch.setattr(sd, "pick_token", lambda logits, mask, **kw: seen.append(logits) or pick(logits, mask, **kw))
    for use_cache in (True, False):
        seen.clear()
        toks = gen.generate_tokens(
            lat, prompt.double(), max_joints=8, project=_project, use_cache=use_cache, prompt_image=img
        )
        t = torch.tensor([toks])
        with torch.no_grad():
            forced = gen(lat, t[:, :-1], prompt.double(), _anchors(t)[:, :-1].double(), img)[0]  # (T-1, V)
        assert len(seen) == len(toks) - 1
        assert torch.allclose(torch.stack(seen), forced.float(), atol=1e-5)


def test_image_read_samples_the_pixels_around_each_position():
    from viprig.models.adapters import ImageRead

    read = ImageRead(dim=8, size=3, radii=(0.5,))  # offsets of half an image: one pixel of a 4x4 image each
    img = torch.zeros(1, 3, 4, 4)
    img[0, :, 1, 2] = torch.tensor([1.0, 0.5, 0.0])  # pixel (row 1, col 2): centre (u, v) = (0.25, -0.25)
    pos = torch.tensor([[[0.25, -0.25, 1.0], [-0.25, 0.25, 1.0], [0.25, -0.25, 0.0]]])
    px = read.sample(img, pos).view(1, 3, 3, 9)  # (B, N, channel, grid)
    assert torch.allclose(px[0, 0, :, 4], torch.tensor([0.5, 0.0, -0.5]))  # centre sample: the pixel, centred
    assert torch.allclose(px[0, 1, :, 2], torch.tensor([0.5, 0.0, -0.5]))  # its top-right neighbour sees it
    assert torch.equal(px[0, 2], torch.zeros(3, 9)) and torch.equal(read(img, pos)[0, 2], torch.zeros(8))
    assert px[0, 0, 0, 0] == -0.5  # a black pixel reads -0.5
    two = ImageRead(dim=8, size=3, radii=(0.5, 1.0))  # the second grid reads the 2x2-pooled image
    assert torch.equal(two.sample(img, pos)[..., :27], read.sample(img, pos))
    coarse = two.sample(img, torch.tensor([[[0.5, -0.5, 1.0]]]))[0, 0, 27:].view(3, 9)  # a pooled pixel's centre
    assert torch.allclose(coarse[:, 4], torch.tensor([1.0, 0.5, 0.0]) / 4 - 0.5)  # the pixel, averaged over 4


def test_spatial_generator_needs_the_view():
    gen = spatial_generator()
    points, _, prompt = inputs(B=1)
    lat = gen.backbone.encode_shape(points)
    with pytest.raises(RigError, match="projection"):
        gen.generate(lat, prompt)
    with pytest.raises(RigError, match="prompt image"):
        spatial_generator(sketch_read=True).generate(lat, prompt, project=_project)
    with pytest.raises(RigError, match="spatial"):
        tiny_generator("full", sketch_read=True)
    assert gen.generate(lat, None, max_joints=4).num_joints >= 1  # no prompt: the backbone, no view needed


def test_pipeline_gives_a_sketch_reading_generator_the_prompt_image(monkeypatch):
    """`Rigger.generate_skeleton` hands a sketch-reading model the prompt image it encoded, in [0, 1]."""
    from viprig.models.adapters import ImageRead
    from viprig.models.visual_encoder import VisualEncoder, VisualEncoderConfig
    from viprig.pipeline import Rigger
    from viprig.prompts import skeleton_prompt
    from viprig.view_select import select_view

    mesh = trimesh.creation.capsule(height=1.0, radius=0.2)
    sk = Skeleton(np.stack([np.zeros(3), np.linspace(-0.5, 0.5, 3), np.zeros(3)], 1), np.arange(3) - 1)
    gen = spatial_generator(open_gates=True, sketch_read=True)
    vis = VisualEncoder(VisualEncoderConfig(hidden_size=MEDIA_DIM, num_layers=1, heads=2)).eval()
    seen = []
    real = ImageRead.forward
    monkeypatch.setattr(ImageRead, "forward", lambda self, img, pos, *a: seen.append(img) or real(self, img, pos, *a))
    view = select_view(mesh, sk)[0]
    out = Rigger(skeleton_model=gen, visual_encoder=vis).generate_skeleton(
        mesh, skeleton_prompt(mesh, sk, view), view, max_joints=6
    )
    assert isinstance(out, Skeleton) and seen
    img = seen[0]
    assert img.shape == (1, 3, view.size, view.size) and 0 <= img.min() and img.max() <= 1 and img.std() > 0


@pytest.mark.exact
def test_image_read_from_a_pooled_pyramid_is_the_same_read():
    """Decoding pools the prompt once (`ImageRead.pyramid`); reading from it matches pooling at every call."""
    from viprig.models.adapters import ImageRead

    torch.manual_seed(0)
    read = ImageRead(dim=16, size=5, radii=(0.08, 0.3), hidden=8).eval()
    image = torch.rand(1, 3, 64, 64)
    pos = torch.cat([torch.rand(1, 7, 2) * 2 - 1, (torch.rand(1, 7, 1) > 0.3).float()], -1)
    assert torch.equal(read(image, pos), read(image, pos, read.pyramid(image)))


def test_load_reads_decoding_options_an_older_generator_config_carried(tmp_path):
    """A weights folder without pipeline.json takes the inference options its model config still has."""
    import json

    from viprig.pipeline import PipelineConfig, load

    gen = tiny_generator("full")
    d = save_pretrained(gen, gen.config, tmp_path / "skeleton-generator")
    meta = json.loads((d / "config.json").read_text())
    meta["config"].update(sketch_guidance=False, guide_eps=1e-4)
    (d / "config.json").write_text(json.dumps(meta))
    rigger = load(tmp_path)
    assert rigger.config == PipelineConfig(sketch_guidance=False, guide_eps=1e-4)
    assert isinstance(rigger.skeleton_model, SkeletonGenerator)
