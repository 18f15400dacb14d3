"""Stage-1 training jobs (paper §3.1): ``skeleton-backbone`` here, ``skeleton-adapters`` in `skeleton_adapters`.

- ``skeleton-backbone``: shape encoder + decoder trained geometry-only with next-token cross-entropy on
  SynthRig skeletons (every rig variant of a mesh is a target, so the backbone learns their mixture). With
  ``real_fraction > 0`` (issue 19) that share of the examples are augmented artist rigs of the real-train
  ``train`` split (`viprig.real_rigs`; rotation about +Y, stretch, pose jitter), each drawn once from its own
  seed when the job starts; ``init_from`` fine-tunes a trained backbone instead of starting from scratch.
- ``skeleton-adapters``: the backbone, its shape encoder and `E_vis` are frozen; only `R_skel` and the
  gated adapters train. The prompt of each example is the skeletal prompt of the very variant the loss
  trains on, so the prompt is what disambiguates the variants of one mesh.

Both job configs live here; their defaults are the shipped recipe (``configs/skeleton-backbone-6k.json``
and ``configs/skeleton-generator.json``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from ..models.sampling import surface_features
from ..models.skeleton_backbone import SkeletonBackbone, SkeletonBackboneConfig, next_token_loss
from ..models.skeleton_generator import SkeletonGeneratorConfig
from ..tokenizer import PAD, SkeletonTokenizer
from .adapters import AdapterJob
from .common import augmented_rigs, fit_and_save, load_synth, real_example_count, sample_seed, train_rigs
from .loop import Dist, TrainConfig, init_distributed, seed_everything_for_job


@dataclass
class SkeletonBackboneJob:
    """``python -m viprig.train skeleton-backbone``; the defaults train the shipped 6,000-step backbone.

    Attributes:
        model: backbone (and shape encoder) sizes.
        train: optimization.
        data: SynthRig folder.
        out: output folder (checkpoint, log, final model).
        split: data split to train on.
        max_samples: use only the first n samples (0: all).
        real_fraction: share of the examples that are augmented real rigs (0 = SynthRig only; < 1).
        real_root: the real-rigs-train folder ("" = `viprig.real_rigs.REAL_TRAIN`); its ``train`` split is used.
        init_from: folder of a trained `SkeletonBackbone` or `SkeletonGenerator` whose backbone weights start
            this one ("" = random init); its architecture must equal ``model``.
    """

    model: SkeletonBackboneConfig = field(default_factory=SkeletonBackboneConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(steps=6000, lr=6e-4))
    data: str = "data/synthrig"
    out: str = "runs/skeleton-backbone-6k"
    split: str = "train"
    max_samples: int = 0
    real_fraction: float = 0.0
    real_root: str = ""
    init_from: str = ""


@dataclass
class SkeletonAdaptersJob(AdapterJob):
    """``python -m viprig.train skeleton-adapters``; the defaults train the shipped generator.

    The shipped generator is full fusion with two deviations from the paper, spatial anchors and the
    sketch read (docs/RESULTS.md), with K = 64 queries, 1,500 steps on 1,200 samples over the 6,000-step
    backbone. ``model.backbone`` and ``model.media_dim`` are taken from the loaded backbone and visual
    encoder, so a recipe need not repeat them. Other fields: `AdapterJob`.
    """

    model: SkeletonGeneratorConfig = field(
        default_factory=lambda: SkeletonGeneratorConfig(spatial=True, sketch_read=True, num_queries=64)
    )
    train: TrainConfig = field(default_factory=lambda: TrainConfig(steps=1500, lr=1e-3))
    backbone: str = "runs/skeleton-backbone-6k"
    out: str = "runs/skeleton-generator"
    max_samples: int = 1200


# --------------------------------------------------------------------------------------------- data


def pad_tokens(seqs: Sequence[torch.Tensor], pad_id: int = PAD) -> torch.Tensor:
    """1-D long tensors → (B, T_max), PAD at the end."""
    out = torch.full((len(seqs), max(len(s) for s in seqs)), pad_id, dtype=torch.long)
    for i, s in enumerate(seqs):
        out[i, : len(s)] = s
    return out


def token_examples(samples: Sequence, max_tokens: int) -> tuple[list[int], list[torch.Tensor]]:
    """Indices of the samples whose token sequence fits ``max_tokens``, and those sequences."""
    tok = SkeletonTokenizer()
    keep, seqs = [], []
    for i, s in enumerate(samples):
        t = tok.encode(s.skeleton)
        if len(t) <= max_tokens:
            keep.append(i)
            seqs.append(torch.tensor(t, dtype=torch.long))
    return keep, seqs


def point_features(samples: Sequence, num_points: int, seed: int) -> torch.Tensor:
    """(S, N, 6) surface samples, seeded per sample so every run sees the same points."""
    feats = []
    for i, s in enumerate(samples):
        sd = sample_seed(seed, i)
        # SynthRig samples hold the arrays: sampling them directly skips building a trimesh per sample
        if hasattr(s, "vertices") and hasattr(s, "faces"):
            feats.append(surface_features(s.vertices, num_points, sd, faces=s.faces))
        else:
            feats.append(surface_features(s.mesh, num_points, sd))
    return torch.from_numpy(np.stack(feats))


def real_samples(rigs: Sequence, count: int, seed: int, first: int) -> list:
    """`augmented_rigs` (example k is `augment` of rig ``k mod R``) as SynthRig-like samples for token training.

    Returns:
        `viprig.synth.dataset.SynthSample` list (``.vertices``, ``.faces``, ``.skeleton``).
    """
    return [rig.sample() for rig in augmented_rigs(rigs, count, seed, first)]


def init_backbone(backbone: SkeletonBackbone, directory: str) -> None:
    """Load the weights of a saved backbone (or a generator's backbone) into ``backbone``, strictly.

    Raises:
        ValueError: the saved backbone has another architecture.
    """
    from ..hub import load_pretrained, read_config
    from ..models.skeleton_generator import SkeletonGenerator

    if read_config(directory)["kind"] == SkeletonGenerator.kind:
        src = load_pretrained(SkeletonGenerator, directory).backbone
    else:
        src = load_pretrained(SkeletonBackbone, directory)
    if src.config != backbone.config:
        raise ValueError(f"init_from {directory}: its backbone is {src.config}, this one {backbone.config}")
    backbone.load_state_dict(src.state_dict())


# ---------------------------------------------------------------------------------------- backbone


class BackboneLoss(nn.Module):
    """``(points, tokens) -> CE``, the module DDP wraps for backbone training."""

    def __init__(self, backbone: SkeletonBackbone) -> None:
        super().__init__()
        self.backbone = backbone

    def forward(self, points: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        logits = self.backbone(self.backbone.encode_shape(points), tokens[:, :-1])
        return next_token_loss(logits, tokens[:, 1:], self.backbone.config.pad_id)


def train_backbone(
    job: SkeletonBackboneJob, samples: Sequence, *, resume: bool = False, d: Dist | None = None,
    real: Sequence | None = None,
) -> dict:  # fmt: skip
    """Train a `SkeletonBackbone` and save it to ``job.out``.

    Args:
        job: the job config.
        samples: objects with ``.mesh`` (vertices/faces) and ``.skeleton`` in the [-1, 1] frame.
        resume: continue from ``job.out/checkpoint.pt``.
        d: distributed context (default: from the environment).
        real: `RealRig` list for ``job.real_fraction > 0`` (default: every model of the ``train`` split of
            ``job.real_root``; rigid-skinned ones too, their skeletons are as good as any).

    Returns:
        The training summary of `fit` plus ``num_examples``.
    """
    d = d or init_distributed()
    seed_everything_for_job(job.train.seed)
    t_prep = time.perf_counter()
    samples = list(samples)
    n_real = real_example_count(len(samples), job.real_fraction)
    if n_real and real is None:
        real = train_rigs(job.real_root)
    synth = len(samples)
    samples += real_samples(real or [], n_real, job.train.seed, synth)
    keep, seqs = token_examples(samples, job.model.max_tokens)
    if not keep:
        raise ValueError("no sample fits max_tokens")
    points = point_features([samples[i] for i in keep], job.model.shape.num_points, job.train.seed)
    backbone = SkeletonBackbone(job.model)
    if job.init_from:
        init_backbone(backbone, job.init_from)
    prepare_s = time.perf_counter() - t_prep
    card = {"sources": {"init_from": job.init_from or "random init"}}
    if n_real:
        n_kept = sum(i >= synth for i in keep)
        card["sources"]["real_rigs"] = f"{len(real)} rigs, {n_real} augmented examples ({n_kept} fit max_tokens)"

    def make_batch(idx: list[int]) -> dict[str, torch.Tensor]:
        return {"points": points[idx], "tokens": pad_tokens([seqs[i] for i in idx], job.model.pad_id)}

    return fit_and_save(
        job, BackboneLoss(backbone), list(backbone.parameters()), make_batch, len(keep), backbone, job.model,
        d=d, resume=resume, prepare_s=prepare_s, card=card,
    )  # fmt: skip


def run(job: SkeletonBackboneJob, *, resume: bool = False) -> dict:
    """The ``skeleton-backbone`` job: read ``job.data`` and train (see `train_backbone`)."""
    return train_backbone(job, load_synth(job.data, job.split, job.max_samples), resume=resume)
