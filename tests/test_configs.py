"""Every recipe in ``configs/``: it loads strictly, and its model, built at tiny size, trains what it should.

timm-style: for each file the job's model is built with its architecture flags as written and its widths
and depths overridden to tiny values (``--set`` strings, so the override paths are checked too); one
forward + backward through the job's own loss module must give every trainable parameter a gradient and
every frozen one none.
"""

from __future__ import annotations

import json

import pytest
import torch

from viprig.hub import config_to_dict
from viprig.skeleton import Skeleton
from viprig.tokenizer import SkeletonTokenizer
from viprig.train import JOBS
from viprig.train.loop import RECIPE_KEYS
from viprig.train.recipes import job_kinds, load_job, recipe_files

torch.set_num_threads(1)
RECIPES = recipe_files()
TINY_SHAPE = ["model.shape.num_points=64", "model.shape.num_latents=8", "model.shape.dim=16", "model.shape.depth=1",
              "model.shape.heads=2", "model.shape.num_freqs=2"]  # fmt: skip
# widths and depths only: every flag that picks a variant stays as the recipe has it (4 layers, so ca4 has an adapter)
TINY = {
    "visual-encoder": ["model.image_size=32", "model.patch_size=8", "model.hidden_size=16", "model.num_layers=1",
                       "model.heads=2"],
    "skeleton-backbone": [*TINY_SHAPE, "model.dim=32", "model.depth=4", "model.heads=2", "model.max_tokens=64"],
    "skeleton-adapters": ["model.num_queries=4", "model.resampler_depth=1", "model.resampler_heads=2",
                          "model.adapter_heads=2", "model.read_size=3"],
    "skinning-backbone": [*TINY_SHAPE, "model.dim=16", "model.heads=2", "model.joint_depth=1", "model.hop_embed_dim=8"],
    "skinning-adapters": ["model.vis_dim=16", "model.prompt_dim=16", "model.num_queries=4", "model.resampler_depth=1",
                          "model.heads=2", "model.gamma_hidden=8"],
    "skeleton-pointer": ["hidden=4"],
}  # fmt: skip
MEDIA = 16  # width of the tiny visual encoder's tokens
SHIPPED = {  # the recipe each job's defaults must equal
    "visual-encoder": "visual-encoder",
    "skeleton-backbone": "skeleton-backbone-6k",
    "skeleton-adapters": "skeleton-generator",
    "skinning-backbone": "skinning-backbone",
    "skinning-adapters": "skinning-predictor",
    "skeleton-pointer": "skeleton-pointer",
}


def _tokens(B: int = 2) -> torch.Tensor:
    """(B, T) token sequences of a small branching skeleton, BOS … EOS."""
    sk = Skeleton(torch.tensor([[0, 0, 0], [0, 0.4, 0], [0.3, 0.6, 0], [-0.3, 0.6, 0.1]]).numpy(), [-1, 0, 1, 1])
    return torch.tensor([SkeletonTokenizer().encode(sk)] * B)


def _skeleton_backbone():
    from viprig.models.skeleton_backbone import SkeletonBackbone

    _, cfg = load_job(job="skeleton-backbone", overrides=TINY["skeleton-backbone"])
    return SkeletonBackbone(cfg.model)


def _skinning_backbone(prior: bool = False):
    from viprig.models.skinning_backbone import SkinningBackbone

    _, cfg = load_job(job="skinning-backbone", overrides=TINY["skinning-backbone"])
    cfg.model.prior = prior
    return SkinningBackbone(cfg.model)


def _backbone_has_prior(folder: str) -> bool:
    """Whether the backbone recipe that writes ``folder`` has the geometric prior (the adapters inherit it)."""
    for p in RECIPES:
        raw = json.loads(p.read_text())
        if raw["job"] == "skinning-backbone" and raw.get("out") == folder:
            return bool(raw["model"].get("prior", False))
    return False


def _skin_inputs(B: int = 2, N: int = 24, J: int = 5) -> dict:
    g = torch.Generator().manual_seed(0)
    mask = torch.ones(B, J, dtype=torch.bool)
    mask[1, -2:] = False
    return {
        "points": torch.rand(B, N, 6, generator=g) * 2 - 1,
        "joints": torch.rand(B, J, 9, generator=g) * 2 - 1,
        "hops": torch.randint(0, 6, (B, J, J), generator=g),
        "mask": mask,
        "target": torch.softmax(torch.randn(B, N, J, generator=g), -1) * mask[:, None],
        "surface": torch.rand(B, 64, 6, generator=g) * 2 - 1,
    }


def build(name: str, cfg) -> tuple[torch.nn.Module, list[torch.nn.Parameter], dict]:
    """The job's loss module at tiny size, the parameters the job optimizes, and one batch for it."""
    g = torch.Generator().manual_seed(1)
    if name == "visual-encoder":
        from viprig.models.visual_encoder import PixelDecoder, VisualEncoder
        from viprig.train.visual import MaskedImageLoss, random_masks

        enc = VisualEncoder(cfg.model)
        loss = MaskedImageLoss(enc, PixelDecoder(dim=enc.dim, patch_size=enc.patch_size, depth=cfg.decoder_depth))
        batch = {"images": torch.rand(2, 3, 32, 32, generator=g), "mask": random_masks([0, 1], enc.grid**2, 0.6, 0)}
        return loss, list(loss.parameters()), batch
    if name == "skeleton-backbone":
        from viprig.train.skeleton import BackboneLoss

        loss = BackboneLoss(_skeleton_backbone())
        return loss, list(loss.parameters()), {"points": torch.rand(2, 64, 6, generator=g) * 2 - 1, "tokens": _tokens()}
    if name == "skeleton-adapters":
        from viprig.train.skeleton_adapters import AdapterLoss, build_generator

        backbone = _skeleton_backbone()
        gen = build_generator(cfg, backbone, MEDIA)
        tokens = _tokens()
        with torch.no_grad():  # cached by the job: the frozen shape encoder's latents
            latents = backbone.encode_shape(torch.rand(2, 64, 6, generator=g) * 2 - 1)
        batch = {"latents": latents, "tokens": tokens, "prompt": torch.randn(2, 17, MEDIA, generator=g)}
        if gen.config.spatial:
            batch["anchors"] = torch.rand(2, tokens.shape[1], 3, generator=g) * 2 - 1
        if gen.config.sketch_read:
            batch["image"] = torch.rand(2, 3, 32, 32, generator=g)
        return AdapterLoss(gen), gen.trainable_parameters(), batch
    if name == "skeleton-pointer":
        from viprig.models.skeleton_generator import SkeletonGenerator, SkeletonGeneratorConfig
        from viprig.models.sketch_pointer import PointerState, sequence_inputs
        from viprig.train.pointer_fit import Example, PointerLoss, batch_of, set_trainable, trainable_parameters

        bb = _skeleton_backbone().config
        gen = SkeletonGenerator(SkeletonGeneratorConfig(backbone=bb, media_dim=MEDIA, pointer=True,
                                                        pointer_hidden=cfg.hidden))  # fmt: skip
        set_trainable(gen, cfg.trainable)  # the recipe's: every pointer parameter, or its boundary head alone
        tokens = _tokens(1)[0].tolist()
        sk = SkeletonTokenizer().decode(tokens)
        edges = [(j, int(p)) for j, p in enumerate(sk.parents) if p >= 0]
        state = PointerState(sk.joints + 0.01, edges, [[0.0, 0.0, -1.0]] * sk.num_joints)
        logp = torch.log_softmax(torch.randn(len(tokens) - 1, bb.vocab_size, generator=g), -1)
        ex = Example(logp, torch.tensor(tokens[1:]), sequence_inputs(state, tokens))
        return PointerLoss(gen), trainable_parameters(gen), batch_of([ex, ex])
    if name == "skinning-backbone":
        from viprig.models.skinning_backbone import SkinningBackbone
        from viprig.train.skinning import BackboneLoss

        loss = BackboneLoss(SkinningBackbone(cfg.model))  # the recipe's own flags (the geometric prior)
        batch = _skin_inputs()
        if cfg.model.prior:
            batch["prior"] = torch.rand(*batch["target"].shape, generator=g) * 0.4
        return loss, [p for p in loss.parameters() if p.requires_grad], batch
    if name == "skinning-adapters":
        from viprig.train.skinning_adapters import AdapterLoss, build_predictor

        pred = build_predictor(cfg, _skinning_backbone(prior=_backbone_has_prior(cfg.backbone)))
        x = _skin_inputs()
        with torch.no_grad():  # cached by the job: the frozen streams' features
            lat = pred.backbone.encode_shape(x["surface"])
            f_p = pred.backbone.point_stream(x["points"], lat)
            f_j = pred.backbone.joint_stream(x["joints"], x["hops"], x["mask"], lat)
        batch = {"f_p": f_p, "f_j": f_j, "mask": x["mask"], "target": x["target"],
                 "prompt": torch.randn(2, 17, cfg.model.vis_dim, generator=g)}  # fmt: skip
        if pred.config.spatial:
            pos_dim = pred.config.pos_dim
            batch["point_pos"] = torch.rand(2, f_p.shape[1], pos_dim, generator=g) * 2 - 1
            batch["joint_pos"] = torch.rand(2, f_j.shape[1], pos_dim, generator=g) * 2 - 1
        if cfg.repaint_weight != 1.0:
            batch["point_weight"] = 1 + torch.rand(2, f_p.shape[1], generator=g)
        if pred.backbone.config.prior:  # cached by the job for a prior backbone: each point's distances
            batch["prior"] = torch.rand(*x["target"].shape, generator=g) * 0.4
        return AdapterLoss(pred), pred.trainable_parameters(), batch
    raise AssertionError(f"no tiny builder for job {name!r}")


def test_there_is_a_recipe_for_every_job_and_every_bench_variant():
    from viprig.bench.__main__ import FUSIONS, INJECTIONS

    names = {p.stem for p in RECIPES}
    assert set(SHIPPED.values()) <= names
    retired = {"coverage", "local_gamma", "map_read"}  # measured, not shipped, no longer built
    assert {f"skeleton-{f}" for f in FUSIONS if f not in retired} <= names
    assert {f"skinning-{v}" for v in INJECTIONS if v not in retired} <= names


@pytest.mark.parametrize("path", RECIPES, ids=[p.stem for p in RECIPES])
def test_recipe_loads_strictly_and_writes_where_the_bench_reads(path):
    raw = json.loads(path.read_text())
    assert raw["job"] in JOBS and raw["about"].strip()
    kind, cfg = load_job(path)
    # nothing in the file is lost or defaulted differently: loading and dumping gives the file back
    dumped = config_to_dict(cfg)
    for key, value in raw.items():
        if key not in RECIPE_KEYS:
            assert value == ({k: dumped[key][k] for k in value} if isinstance(value, dict) else dumped[key]), key
    parts = cfg.out.split("/")
    if parts[:2] in (["runs", "ablations"], ["runs", "ablations-6k"]):  # `bench --ablations DIR` reads DIR/STAGE-NAME
        assert parts[2] == path.stem.removesuffix("-6k") and len(parts) == 3
        assert parts[2].startswith("skeleton-" if kind.name == "skeleton-adapters" else "skinning-")


@pytest.mark.parametrize("job", sorted(SHIPPED))
def test_job_defaults_are_the_shipped_recipe(job):
    from viprig.train.recipes import CONFIGS

    kind = job_kinds()[job]
    _, shipped = load_job(CONFIGS / f"{SHIPPED[job]}.json")
    assert shipped == kind.config()


@pytest.mark.parametrize("path", RECIPES, ids=[p.stem for p in RECIPES])
def test_recipe_model_at_tiny_size_trains_exactly_its_trainable_parameters(path):
    name = json.loads(path.read_text())["job"]
    _, cfg = load_job(path, TINY[name])
    torch.manual_seed(0)
    loss_module, params, batch = build(name, cfg)
    trainable = {id(p) for p in params}
    assert trainable == {id(p) for p in loss_module.parameters() if p.requires_grad}  # the optimizer sees all of them
    with torch.no_grad():  # leave the identity init (zero gates, zero last layers) so every path carries gradient
        for p in params:
            if not p.any():
                p.normal_(0.0, 0.5)
    loss = loss_module(**batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    named = dict(loss_module.named_parameters())
    no_grad = [n for n, p in named.items() if id(p) in trainable and (p.grad is None or not p.grad.any())]
    assert not no_grad, f"trainable parameters without a gradient: {no_grad}"
    leaked = [n for n, p in named.items() if id(p) not in trainable and p.grad is not None]
    assert not leaked, f"frozen parameters with a gradient: {leaked}"
