"""Stage-2 training jobs (paper §3.2): ``skinning-backbone`` and ``skinning-adapters``.

- ``skinning-backbone``: the Puppeteer-style `SkinningBackbone` (γ learnable) trained with KL(q‖w) on
  ground-truth skeletons and weights, geometry only. Its shape encoder trains jointly by default; with
  ``shape_from=DIR`` (a trained `SkeletonBackbone`) the stage-1 shape encoder is copied in and frozen, and
  its latents are computed once. Either way the saved backbone carries its own shape encoder, so stage 2
  is self-contained (the pipeline calls ``backbone.encode_shape``).
- ``skinning-adapters`` (trained by `viprig.train.skinning_adapters`): backbone (shape encoder and γ
  included) and `E_vis` frozen; only `R_skin` and the variant's adapters (or the explicit γ head) train.
  The prompt of each example is the rigidity prompt of its own ground-truth weights, so it reveals the
  hidden rigidity style. The frozen outputs (point and joint stream features of a fixed vertex subset per
  sample, and the `E_vis` tokens) are computed once and cached in ``out/features.pt`` (point features
  stored as float16 to halve the cache), together with each point's and joint's position in the prompt
  view (`prompt_positions`, for ``spatial`` models).
- **Local repaints (beyond the paper, issue #6):** besides the ``prompts_per_sample`` perturbed GT prompts,
  each sample gets ``repaints_per_sample`` prompts in which one random region of the visible surface is
  repainted rigid; the target of those examples is the GT with the region's rows made one-hot, everything
  else unchanged (at the ground truth's strongest joint, or with ``repaint_target="current"`` at the
  frozen backbone's). This is what a user's "make this rigid" edit asks for, and it teaches the adapters
  that a local edit has a local effect.

Each example is ``num_points`` vertices of one sample (a seeded subset per example, drawn with
replacement when the mesh has fewer), so all examples of a batch have the same point count; joints are
padded per batch with a mask.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..hub import config_to_dict, load_pretrained, save_pretrained
from ..models.sampling import surface_features
from ..models.skinning_backbone import SkinningBackbone, SkinningBackboneConfig, joint_hops, joint_inputs, kl_loss
from ..models.skinning_predictor import SkinningPredictorConfig
from .loop import Dist, TrainConfig, barrier, fit, init_distributed, job_config, seed_everything_for_job
from .skeleton import _card

# (sample, view, seeds, repaint_seeds) -> (images (P + R, 3, H, W) in [0, 1], repainted regions (R, V) bool)
PromptFn = Callable[[object, object, list[int], list[int]], tuple[torch.Tensor, np.ndarray]]
_SEED_MIX = 1_000_003


@dataclass
class SkinningBackboneJob:
    """``python -m viprig.train skinning-backbone``.

    Attributes:
        model: backbone (and shape encoder) sizes.
        train: optimization.
        shape_from: folder of a trained `SkeletonBackbone` whose shape encoder is copied and frozen
            ("" = train the shape encoder jointly).
        data: SynthRig folder.
        out: output folder (checkpoint, log, final model).
        split: data split to train on.
        max_samples: use only the first n samples (0: all).
        num_points: query vertices per example.
        subsets_per_sample: distinct seeded vertex subsets (examples) per sample.
    """

    model: SkinningBackboneConfig = field(default_factory=SkinningBackboneConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(lr=5e-4))
    shape_from: str = ""
    data: str = "data/synthrig"
    out: str = "runs/skinning-backbone"
    split: str = "train"
    max_samples: int = 0
    num_points: int = 2048
    subsets_per_sample: int = 8


@dataclass
class SkinningAdaptersJob:
    """``python -m viprig.train skinning-adapters``.

    Attributes:
        model: predictor config (variant, prompt sizes); its ``backbone`` part is replaced by the loaded one.
        train: optimization.
        backbone: folder of the trained `SkinningBackbone`.
        visual: folder of the trained `VisualEncoder` (its config selects the embedded or DINOv2 backend).
        data: SynthRig folder.
        out: output folder.
        split: data split.
        max_samples: use only the first n samples (0: all).
        num_points: query vertices cached per sample (one fixed seeded subset).
        prompts_per_sample: perturbed rigidity prompts cached per sample (same weights, different noise).
        repaints_per_sample: prompts per sample with one random region repainted rigid (module docstring).
        points_per_step: cached points each example uses in a step (a seeded subset per batch; 0 = all),
            to halve the cost of a step without shrinking the cache.
        repaint_weight: loss weight of a repainted point relative to the others (the regions are small).
        repaint_target: where a repainted row becomes one-hot: ``truth`` (the ground truth's strongest joint)
            or ``current`` (the frozen backbone's, i.e. the current result an explicit model can only sharpen;
            against ``truth`` such a model learns to hedge wherever the two disagree).
    """

    model: SkinningPredictorConfig = field(
        default_factory=lambda: SkinningPredictorConfig(spatial=True, num_queries=64)
    )
    train: TrainConfig = field(default_factory=lambda: TrainConfig(lr=2e-3))
    backbone: str = "assets/checkpoints/skinning-backbone"
    visual: str = "assets/checkpoints/visual-encoder"
    data: str = "data/synthrig"
    out: str = "runs/skinning-adapters"
    split: str = "train"
    max_samples: int = 0
    num_points: int = 2048
    prompts_per_sample: int = 2
    repaints_per_sample: int = 2
    points_per_step: int = 1024
    repaint_weight: float = 4.0
    repaint_target: str = "truth"


# --------------------------------------------------------------------------------------------- data


def load_skin_samples(data: str, split: str, max_samples: int = 0) -> list:
    """SynthRig samples of one split: ``DATA/SPLIT`` when that folder exists, else ``DATA`` filtered by seed."""
    from ..synth.character import split_of_seed
    from ..synth.dataset import load_samples

    root = Path(data) / split
    if root.is_dir():
        samples = load_samples(root)
    else:
        samples = [s for s in load_samples(data) if split_of_seed(int(s.character)) == split]
    return samples[:max_samples] if max_samples > 0 else samples


class SkinExamples:
    """Per-sample arrays and the seeded vertex subset of every example (numpy, CPU).

    Samples that share a vertex array (variants and styles of one character) share one point array,
    and weights stay in their sparse top-k form when the sample has one (``weight_index`` /
    ``weight_value``, as `SynthSample`), so memory grows with characters, not with samples × joints.

    Args:
        samples: objects with ``.mesh`` (or ``.vertices``), ``.skeleton``, ``.weights`` (V, J) and
            optionally ``.normals`` (V, 3), in the [-1, 1] frame.
        num_points: query vertices per example.
        subsets: examples per sample.
        seed: seeds the subsets.
    """

    def __init__(self, samples: Sequence, num_points: int, subsets: int, seed: int) -> None:
        shared: dict[int, np.ndarray] = {}
        self.points: list[np.ndarray] = []  # (V, 6) xyz + normal each
        self.weights: list = []  # (V, J) dense, or ((V, k) index, (V, k) value)
        for s in samples:
            verts = getattr(s, "vertices", None)
            verts = s.mesh.vertices if verts is None else verts
            if id(verts) not in shared:
                normals = getattr(s, "normals", None)
                normals = s.mesh.vertex_normals if normals is None else normals
                shared[id(verts)] = np.concatenate([np.asarray(verts), np.asarray(normals)], 1).astype(np.float32)
            self.points.append(shared[id(verts)])
            if hasattr(s, "weight_index") and hasattr(s, "weight_value"):
                self.weights.append((np.asarray(s.weight_index), np.asarray(s.weight_value, np.float32)))
            else:
                self.weights.append(np.asarray(s.weights, np.float32))
        self.joints = [joint_inputs(s.skeleton) for s in samples]
        self.hops = [joint_hops(s.skeleton) for s in samples]
        self.num_points, self.subsets, self.seed = num_points, subsets, seed

    def __len__(self) -> int:
        return len(self.points) * self.subsets

    def vertex_subset(self, example: int) -> tuple[int, np.ndarray]:
        """(sample index, (num_points,) vertex indices) of an example; a pure function of the seed."""
        s = example // self.subsets
        V = len(self.points[s])
        rng = np.random.default_rng([self.seed, example])
        return s, rng.choice(V, self.num_points, replace=V < self.num_points)

    def joint_batch(self, sample_ids: Sequence[int]) -> dict[str, torch.Tensor]:
        """Padded joints (B, J, 9), hops (B, J, J) and mask (B, J)."""
        J = max(len(self.joints[s]) for s in sample_ids)
        B = len(sample_ids)
        joints = np.zeros((B, J, 9), np.float32)
        hops = np.zeros((B, J, J), np.int64)
        mask = np.zeros((B, J), bool)
        for b, s in enumerate(sample_ids):
            n = len(self.joints[s])
            joints[b, :n], hops[b, :n, :n], mask[b, :n] = self.joints[s], self.hops[s], True
        return {"joints": torch.from_numpy(joints), "hops": torch.from_numpy(hops), "mask": torch.from_numpy(mask)}

    def target(self, s: int, verts: np.ndarray, J: int) -> np.ndarray:
        """(N, J) ground-truth rows, zero-padded to J joints."""
        q = np.zeros((len(verts), J), np.float32)
        w = self.weights[s]
        if isinstance(w, tuple):
            np.add.at(q, (np.arange(len(verts))[:, None], w[0][verts]), w[1][verts])
        else:
            q[:, : w.shape[1]] = w[verts]
        return q


def _batched(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, batch_size: int = 8) -> torch.Tensor:
    return torch.cat([fn(x[i : i + batch_size]) for i in range(0, len(x), batch_size)])


# ---------------------------------------------------------------------------------------- backbone


class BackboneLoss(nn.Module):
    """KL of the backbone's weights against the targets; the module DDP wraps."""

    def __init__(self, backbone: SkinningBackbone) -> None:
        super().__init__()
        self.backbone = backbone

    def forward(
        self,
        points: torch.Tensor,  # (B, N, 6)
        joints: torch.Tensor,  # (B, J, 9)
        hops: torch.Tensor,  # (B, J, J)
        mask: torch.Tensor,  # (B, J)
        target: torch.Tensor,  # (B, N, J)
        surface: torch.Tensor | None = None,  # (B, Ns, 6) when the shape encoder trains
        latents: torch.Tensor | None = None,  # (B, L, D) when it is frozen and cached
    ) -> torch.Tensor:
        if latents is None:
            latents = self.backbone.encode_shape(surface)
        return kl_loss(self.backbone(points, joints, hops, mask, latents, log=True), target, mask)


def train_backbone(job: SkinningBackboneJob, samples: Sequence, *, resume: bool = False, d: Dist | None = None) -> dict:
    """Train a `SkinningBackbone` and save it to ``job.out``.

    Args:
        job: the job config.
        samples: see `SkinExamples`.
        resume: continue from ``job.out/checkpoint.pt``.
        d: distributed context (default: from the environment).

    Returns:
        The training summary of `fit` plus ``num_examples``.
    """
    d = d or init_distributed()
    seed_everything_for_job(job.train.seed)
    if job.shape_from:
        from ..models.skeleton_backbone import SkeletonBackbone

        skel = load_pretrained(SkeletonBackbone, job.shape_from)
        job.model.shape = skel.config.shape
    backbone = SkinningBackbone(job.model)
    n_surf = job.model.shape.num_points
    surface = np.stack(
        [surface_features(s.mesh, n_surf, job.train.seed * _SEED_MIX + i) for i, s in enumerate(samples)]
    )
    surface = torch.from_numpy(surface)  # (S, Ns, 6)
    latents = None
    if job.shape_from:
        backbone.shape_encoder.load_state_dict(skel.shape_encoder.state_dict())
        backbone.shape_encoder.requires_grad_(False)
        with torch.no_grad():
            latents = _batched(backbone.encode_shape, surface)  # (S, L, D), frozen: computed once
    ex = SkinExamples(samples, job.num_points, job.subsets_per_sample, job.train.seed)

    def make_batch(idx: list[int]) -> dict[str, torch.Tensor]:
        picks = [ex.vertex_subset(i) for i in idx]
        sids = [s for s, _ in picks]
        batch = ex.joint_batch(sids)
        J = batch["mask"].shape[1]
        batch["points"] = torch.from_numpy(np.stack([ex.points[s][v] for s, v in picks]))
        batch["target"] = torch.from_numpy(np.stack([ex.target(s, v, J) for s, v in picks]))
        if latents is None:
            batch["surface"] = surface[sids]
        else:
            batch["latents"] = latents[sids]
        return batch

    params = [p for p in backbone.parameters() if p.requires_grad]
    summary = fit(
        BackboneLoss(backbone), params, make_batch, len(ex), job.train, job.out, d=d, resume=resume,
        job=config_to_dict(job),
    )  # fmt: skip
    summary["num_examples"] = len(ex)
    if d.main:
        card = _card(job, summary, len(ex))
        card["sources"] = {
            "shape_encoder": job.shape_from or "trained jointly",
            "gamma": float(backbone.gamma.detach()),
        }
        save_pretrained(backbone.cpu(), job.model, job.out, card)
    barrier(d)
    return summary


def main(job: str, args: argparse.Namespace | Sequence[str]) -> dict:
    """CLI entry for both skinning jobs (see ``python -m viprig.train -h``); also accepts an argv list."""
    if not isinstance(args, argparse.Namespace):
        from .__main__ import build_parser

        args = build_parser().parse_args([job, *args])
    cls = SkinningBackboneJob if job == "skinning-backbone" else SkinningAdaptersJob
    cfg = job_config(cls, args.config, args.set or (), data=args.data, out=args.out)
    samples = load_skin_samples(cfg.data, cfg.split, cfg.max_samples)
    if job == "skinning-backbone":
        return train_backbone(cfg, samples, resume=args.resume)
    from .skinning_adapters import train_adapters  # it builds on this module's jobs and examples

    return train_adapters(cfg, samples, resume=args.resume)
