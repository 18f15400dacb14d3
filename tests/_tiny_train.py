"""Stand-ins for the training tests: fake SynthRig samples and tiny job configs (also used by the DDP script)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from viprig.models.shape_encoder import ShapeEncoderConfig
from viprig.models.skeleton_backbone import SkeletonBackboneConfig
from viprig.skeleton import Skeleton
from viprig.train.loop import TrainConfig


@dataclass
class FakeSample:
    """Stand-in for a SynthRig sample: a capsule with a random chain-and-branch skeleton."""

    mesh: trimesh.Trimesh
    skeleton: Skeleton
    weights: np.ndarray


def fake_samples(n: int = 4) -> list[FakeSample]:
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        mesh = trimesh.creation.capsule(height=1.0 + 0.1 * i, radius=0.3, count=[8, 8])
        J = 3 + i
        joints = rng.uniform(-0.8, 0.8, (J, 3))
        parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, J)])
        w = rng.random((len(mesh.vertices), J))
        out.append(FakeSample(mesh, Skeleton(joints, parents), w / w.sum(1, keepdims=True)))
    return out


def tiny_backbone_config() -> SkeletonBackboneConfig:
    shape = ShapeEncoderConfig(num_points=64, num_latents=8, dim=16, depth=1, heads=2, num_freqs=4)
    return SkeletonBackboneConfig(shape=shape, dim=32, depth=2, heads=2, max_tokens=64)


def tiny_train(steps: int = 3, **kw) -> TrainConfig:
    return TrainConfig(**{"steps": steps, "batch_size": 2, "log_every": 1, "ckpt_every": 2, "progress": False, **kw})
