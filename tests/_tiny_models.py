"""Tiny model configs and random inputs shared by the model tests (CPU, a few thousand parameters)."""

from __future__ import annotations

import torch

from viprig.models.shape_encoder import ShapeEncoderConfig
from viprig.models.skeleton_backbone import SkeletonBackboneConfig
from viprig.models.skeleton_generator import SkeletonGenerator, SkeletonGeneratorConfig
from viprig.models.skinning_backbone import SkinningBackboneConfig
from viprig.models.skinning_predictor import SkinningPredictorConfig

# ---------------------------------------------------------------------------------------------- stage 1
MEDIA_DIM = 24


def tiny_backbone_config(**kw) -> SkeletonBackboneConfig:
    shape = ShapeEncoderConfig(num_points=128, num_latents=16, dim=32, depth=1, heads=2, num_freqs=4)
    return SkeletonBackboneConfig(**{"shape": shape, "dim": 32, "depth": 4, "heads": 2, "max_tokens": 160, **kw})


def tiny_generator(fusion: str = "full", seed: int = 0, **kw) -> SkeletonGenerator:
    torch.manual_seed(seed)
    cfg = SkeletonGeneratorConfig(
        backbone=tiny_backbone_config(), fusion=fusion, media_dim=MEDIA_DIM, num_queries=4, resampler_depth=1, **kw
    )
    return SkeletonGenerator(cfg).eval()


# ---------------------------------------------------------------------------------------------- stage 2
VIS_DIM = 24


def tiny_config(variant: str = "full", jpca_depth: int = 2, spatial: bool = False, **kw) -> SkinningPredictorConfig:
    shape = ShapeEncoderConfig(num_points=64, num_latents=8, dim=16, depth=1, heads=2, num_freqs=2)
    bb = SkinningBackboneConfig(shape=shape, dim=32, heads=2, joint_depth=1, jpca_depth=jpca_depth, hop_embed_dim=8)
    return SkinningPredictorConfig(
        backbone=bb, variant=variant, vis_dim=VIS_DIM, prompt_dim=16, num_queries=kw.pop("num_queries", 4),
        resampler_depth=1, heads=2, gamma_hidden=8, spatial=spatial, pos_freqs=2, **kw,
    )  # fmt: skip


def batch(seed: int = 0, B: int = 2, N: int = 150, J: int = 6):
    """Random inputs with the second sample's last two joints padded."""
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(B, N, 6, generator=g) * 2 - 1
    joints = torch.rand(B, J, 9, generator=g) * 2 - 1
    hops = torch.randint(0, 12, (B, J, J), generator=g)
    mask = torch.ones(B, J, dtype=torch.bool)
    mask[1, J - 2 :] = False
    lat = torch.randn(B, 8, 16, generator=g)
    tokens = torch.randn(B, 10, VIS_DIM, generator=g)  # 1 + 3x3: a CLS token and a patch grid
    return pts, joints, hops, mask, lat, tokens
