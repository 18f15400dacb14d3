"""Stage-1 training jobs (paper §3.1): ``skeleton-backbone`` and ``skeleton-adapters``.

- ``skeleton-backbone``: shape encoder + decoder trained geometry-only with next-token cross-entropy on
  SynthRig skeletons (every rig variant of a mesh is a target, so the backbone learns their mixture).
- ``skeleton-adapters``: the backbone, its shape encoder and `E_vis` are frozen; only `R_skel` and the
  gated adapters train. The prompt of each example is the skeletal prompt of the very variant the loss
  trains on, so the prompt is what disambiguates the variants of one mesh. The frozen outputs (shape
  latents, E_vis tokens) are computed once and cached in ``out/features.pt``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from ..hub import config_to_dict, load_pretrained, save_pretrained
from ..models.sampling import surface_features
from ..models.skeleton_backbone import SkeletonBackbone, SkeletonBackboneConfig, next_token_loss
from ..models.skeleton_generator import SkeletonGenerator, SkeletonGeneratorConfig
from ..models.visual_encoder import VisualEncoder
from ..tokenizer import PAD, SkeletonTokenizer
from .loop import Dist, TrainConfig, barrier, fit, hardware, init_distributed, job_config, seed_everything_for_job

PromptFn = Callable[[object, list[int]], torch.Tensor]  # (sample, seeds) -> (P, 3, H, W) float in [0, 1]
ViewFn = Callable[[object], object]  # sample -> the `View` its prompts are drawn in


@dataclass
class SkeletonBackboneJob:
    """``python -m viprig.train skeleton-backbone``.

    Attributes:
        model: backbone (and shape encoder) sizes.
        train: optimization.
        data: SynthRig folder.
        out: output folder (checkpoint, log, final model).
        split: data split to train on.
        max_samples: use only the first n samples (0: all).
    """

    model: SkeletonBackboneConfig = field(default_factory=SkeletonBackboneConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    data: str = "data/synthrig"
    out: str = "runs/skeleton-backbone"
    split: str = "train"
    max_samples: int = 0


@dataclass
class SkeletonAdaptersJob:
    """``python -m viprig.train skeleton-adapters``.

    Attributes:
        model: generator config; its ``backbone`` and ``media_dim`` are taken from the loaded backbone and
            visual encoder.
        train: optimization.
        backbone: folder of the trained `SkeletonBackbone`.
        visual: folder of the trained `VisualEncoder` (its config selects the embedded or DINOv2 backend).
        data: SynthRig folder.
        out: output folder.
        split: data split.
        max_samples: use only the first n samples (0: all).
        prompts_per_sample: perturbed prompts cached per sample (different drawing noise, same variant).
    """

    model: SkeletonGeneratorConfig = field(default_factory=SkeletonGeneratorConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(lr=1e-3))
    backbone: str = "assets/checkpoints/skeleton-backbone"
    visual: str = "assets/checkpoints/visual-encoder"
    data: str = "data/synthrig"
    out: str = "runs/skeleton-adapters"
    split: str = "train"
    max_samples: int = 0
    prompts_per_sample: int = 2


# --------------------------------------------------------------------------------------------- data


def load_synth(data: str, split: str, max_samples: int = 0, *, one_per_variant: bool = True) -> list:
    """SynthRig samples of one split: ``data/split`` when that folder exists, else all of ``data``.

    Args:
        data: the folder given to ``python -m viprig.synth --out``, or its parent holding one folder per split.
        split: ``train``, ``val``, ``test`` or ``zeroshot``.
        max_samples: keep the first n (0: all).
        one_per_variant: keep one sample per (character, variant): the rigidity styles of a variant share
            mesh and skeleton, so for the skeleton stage they would only repeat examples.
    """
    from ..synth.dataset import load_samples  # lazy: the data generator is another package

    root = Path(data) / split if (Path(data) / split).is_dir() else Path(data)
    samples = load_samples(root)
    if one_per_variant:
        seen, unique = set(), []
        for s in samples:
            key = (getattr(s, "character", id(s)), getattr(s, "variant", 0))
            if key not in seen:
                seen.add(key)
                unique.append(s)
        samples = unique
    if not samples:
        raise FileNotFoundError(f"no SynthRig shards under {root}; make some with python -m viprig.synth --out {root}")
    return samples[:max_samples] if max_samples > 0 else samples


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
        sd = seed * 1_000_003 + i
        # SynthRig samples hold the arrays: sampling them directly skips building a trimesh per sample
        if hasattr(s, "vertices") and hasattr(s, "faces"):
            feats.append(surface_features(s.vertices, num_points, sd, faces=s.faces))
        else:
            feats.append(surface_features(s.mesh, num_points, sd))
    return torch.from_numpy(np.stack(feats))


def image_tensor(img) -> torch.Tensor:
    """PIL image or (H, W, 3) uint8 array → (3, H, W) float in [0, 1]."""
    arr = np.asarray(img.convert("RGB") if hasattr(img, "convert") else img)
    return torch.from_numpy(arr[..., :3].astype(np.float32) / 255.0).permute(2, 0, 1).contiguous()


def default_prompt_view(sample):
    """The view a training prompt is drawn in: `select_view` for the target variant (as the benchmark does)."""
    from ..view import select_view

    return select_view(sample.mesh, sample.skeleton)[0]


def default_skeleton_prompt(sample, seeds: list[int]) -> torch.Tensor:
    """The training prompts: the target variant's skeleton drawn over its selected view, one per perturbation seed."""
    from ..prompts import skeleton_prompt
    from ..render import render_buffers

    mesh = sample.mesh
    view = default_prompt_view(sample)
    buffers = render_buffers(mesh, view)  # render once, draw every perturbation on it
    imgs = [skeleton_prompt(mesh, sample.skeleton, view, s, buffers=buffers) for s in seeds]
    return torch.stack([image_tensor(im) for im in imgs])


# ---------------------------------------------------------------------------------------- backbone


class BackboneLoss(nn.Module):
    """``(points, tokens) -> CE``, the module DDP wraps for backbone training."""

    def __init__(self, backbone: SkeletonBackbone) -> None:
        super().__init__()
        self.backbone = backbone

    def forward(self, points: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        logits = self.backbone(self.backbone.encode_shape(points), tokens[:, :-1])
        return next_token_loss(logits, tokens[:, 1:], self.backbone.config.pad_id)


def train_backbone(job: SkeletonBackboneJob, samples: Sequence, *, resume: bool = False, d: Dist | None = None) -> dict:
    """Train a `SkeletonBackbone` and save it to ``job.out``.

    Args:
        job: the job config.
        samples: objects with ``.mesh`` (vertices/faces) and ``.skeleton`` in the [-1, 1] frame.
        resume: continue from ``job.out/checkpoint.pt``.
        d: distributed context (default: from the environment).

    Returns:
        The training summary of `fit` plus ``num_examples``.
    """
    d = d or init_distributed()
    seed_everything_for_job(job.train.seed)
    t_prep = time.perf_counter()
    keep, seqs = token_examples(samples, job.model.max_tokens)
    if not keep:
        raise ValueError("no sample fits max_tokens")
    points = point_features([samples[i] for i in keep], job.model.shape.num_points, job.train.seed)
    backbone = SkeletonBackbone(job.model)
    prepare_s = time.perf_counter() - t_prep

    def make_batch(idx: list[int]) -> dict[str, torch.Tensor]:
        return {"points": points[idx], "tokens": pad_tokens([seqs[i] for i in idx], job.model.pad_id)}

    summary = fit(
        BackboneLoss(backbone), list(backbone.parameters()), make_batch, len(keep), job.train, job.out,
        d=d, resume=resume, job=config_to_dict(job),
    )  # fmt: skip
    summary.update(num_examples=len(keep), prepare_s=prepare_s)
    if d.main:
        save_pretrained(backbone.cpu(), job.model, job.out, _card(job, summary, len(keep)))
    barrier(d)
    return summary


# ---------------------------------------------------------------------------------------- adapters


class AdapterLoss(nn.Module):
    """``(latents, tokens, prompt) -> CE`` with cached frozen features, the module DDP wraps."""

    def __init__(self, generator: SkeletonGenerator) -> None:
        super().__init__()
        self.generator = generator

    def forward(
        self,
        latents: torch.Tensor,
        tokens: torch.Tensor,
        prompt: torch.Tensor,
        anchors: torch.Tensor | None = None,
        image: torch.Tensor | None = None,  # (B, 3, H, W) prompt images, for sketch_read
    ) -> torch.Tensor:
        return self.generator.loss(latents, tokens, prompt, anchors, image)


def build_generator(job: SkeletonAdaptersJob, backbone: SkeletonBackbone, media_dim: int) -> SkeletonGenerator:
    """A generator around a copy of the trained backbone, frozen, with fresh resampler and adapters.

    The backbone config and ``media_dim`` come from the loaded parts, so the job config need not repeat them.
    """
    fields = {k: v for k, v in vars(job.model).items() if k != "backbone"}
    return SkeletonGenerator.from_backbone(backbone, **{**fields, "media_dim": media_dim}).freeze_backbone()


@torch.no_grad()
def adapter_features(
    samples: Sequence,
    backbone: SkeletonBackbone,
    visual: VisualEncoder,
    *,
    num_points: int,
    prompts_per_sample: int,
    seed: int,
    prompt_fn: PromptFn = default_skeleton_prompt,
    batch_size: int = 8,
    seqs: Sequence[torch.Tensor] | None = None,
    view_fn: ViewFn = default_prompt_view,
    keep_images: bool = False,
) -> dict[str, torch.Tensor]:
    """Frozen outputs computed once: shape latents (S, L, Ds), E_vis tokens (S, P, M, C) and, when the
    token sequences ``seqs`` are given (spatial models), their anchors' positions in the prompt view
    (S, T_max, 3), from ``view_fn`` (which must return the view ``prompt_fn`` draws in). With
    ``keep_images`` (sketch-reading models) also the prompt images themselves, (S, P, 3, H, W) uint8."""
    from ..prompts.positions import anchor_positions

    points = point_features(samples, num_points, seed)
    latents = torch.cat([backbone.encode_shape(points[i : i + batch_size]) for i in range(0, len(points), batch_size)])
    prompts, images = [], []
    for i, s in enumerate(tqdm(samples, desc="skeletal prompts", leave=False)):
        seeds = [seed * 1_000_003 + i * prompts_per_sample + k for k in range(prompts_per_sample)]
        imgs = prompt_fn(s, seeds)  # (P, 3, H, W) in [0, 1]
        prompts.append(visual.encode(imgs))  # (P, M, C)
        if keep_images:
            images.append((imgs * 255).round().to(torch.uint8))
    out = {"latents": latents, "prompts": torch.stack(prompts)}
    if keep_images:
        out["images"] = torch.stack(images)
    if seqs is not None:
        anchors = torch.zeros(len(samples), max(len(t) for t in seqs), 3)
        for i, (s, t) in enumerate(zip(samples, seqs, strict=True)):
            anchors[i, : len(t)] = torch.from_numpy(anchor_positions(view_fn(s), t.tolist()))
        out["anchors"] = anchors
    return out


def train_adapters(
    job: SkeletonAdaptersJob,
    samples: Sequence,
    *,
    resume: bool = False,
    d: Dist | None = None,
    prompt_fn: PromptFn = default_skeleton_prompt,
    view_fn: ViewFn = default_prompt_view,
) -> dict:
    """Train `R_skel` + adapters on a frozen backbone and save the whole generator to ``job.out``.

    Args:
        job: the job config.
        samples: objects with ``.mesh`` and ``.skeleton`` (the target variant).
        resume: continue from ``job.out/checkpoint.pt`` (features are re-read from ``features.pt``).
        d: distributed context (default: from the environment).
        prompt_fn: ``(sample, seeds) -> (P, 3, H, W)`` prompt images; the default renders skeletal prompts.
        view_fn: ``sample -> View`` the prompts are drawn in (read by ``spatial`` models only).

    Returns:
        The training summary of `fit` plus ``num_examples``.
    """
    d = d or init_distributed()
    seed_everything_for_job(job.train.seed)
    t_prep = time.perf_counter()
    backbone = load_pretrained(SkeletonBackbone, job.backbone)
    visual = load_pretrained(VisualEncoder, job.visual).requires_grad_(False)
    gen = build_generator(job, backbone, visual.dim)
    keep, seqs = token_examples(samples, backbone.config.max_tokens)
    kept = [samples[i] for i in keep]
    cache = Path(job.out) / "features.pt"
    stamp = {"backbone": str(job.backbone), "visual": str(job.visual), "data": str(job.data), "n": len(kept),
             "seed": job.train.seed, "prompts": job.prompts_per_sample, "spatial": gen.config.spatial}  # fmt: skip
    reads = gen.config.sketch_read
    if reads:
        stamp["images"] = True  # older caches (no key) have no images
    if d.main:
        cached = torch.load(cache, weights_only=False) if cache.is_file() else None
        if cached is None or cached["stamp"] != stamp:
            feats = adapter_features(
                kept, backbone, visual, num_points=backbone.config.shape.num_points,
                prompts_per_sample=job.prompts_per_sample, seed=job.train.seed, prompt_fn=prompt_fn,
                seqs=seqs if gen.config.spatial else None, view_fn=view_fn, keep_images=reads,
            )  # fmt: skip
            cache.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"stamp": stamp, **feats}, cache)
    barrier(d)
    feats = torch.load(cache, weights_only=False)
    latents, prompts, anchors, P = feats["latents"], feats["prompts"], feats.get("anchors"), job.prompts_per_sample
    prepare_s = time.perf_counter() - t_prep

    def make_batch(idx: list[int]) -> dict[str, torch.Tensor]:
        s = [i // P for i in idx]  # example = (sample, prompt variant)
        tokens = pad_tokens([seqs[i] for i in s], backbone.config.pad_id)
        batch = {"latents": latents[s], "tokens": tokens, "prompt": prompts[s, [i % P for i in idx]]}
        if anchors is not None:
            batch["anchors"] = anchors[s, : tokens.shape[1]]
        if reads:
            batch["image"] = feats["images"][s, [i % P for i in idx]].float() / 255.0
        return batch

    summary = fit(
        AdapterLoss(gen), gen.trainable_parameters(), make_batch, len(kept) * P, job.train, job.out,
        d=d, resume=resume, job=config_to_dict(job),
    )  # fmt: skip
    summary.update(num_examples=len(kept) * P, prepare_s=prepare_s)
    if d.main:
        card = _card(job, summary, len(kept) * P)
        card["sources"] = {"backbone": job.backbone, "visual_encoder": job.visual, "fusion": gen.config.fusion}
        save_pretrained(gen.cpu(), gen.config, job.out, card)
    barrier(d)
    return summary


def _card(job, summary: dict, n: int) -> dict:
    return {
        "job": type(job).__name__,
        "data": f"{job.data} (split {job.split}, {n} examples)",
        "steps": summary["steps"],
        "batch": f"{job.train.batch_size} x {summary['world']} processes",
        "wall_time_s": round(summary["wall_s"], 1),
        "prepare_s": round(summary.get("prepare_s", 0.0), 1),
        "s_per_step": round(summary["s_per_step"], 4),
        "hardware": hardware(),
        "metrics": {"final_train_loss": summary["final_loss"]},
    }


def main(job: str, args: argparse.Namespace) -> dict:
    """CLI entry for both stage-1 skeleton jobs (see ``python -m viprig.train -h``)."""
    cls = SkeletonBackboneJob if job == "skeleton-backbone" else SkeletonAdaptersJob
    cfg = job_config(cls, args.config, args.set or (), data=args.data, out=args.out)
    samples = load_synth(cfg.data, cfg.split, cfg.max_samples)
    if job == "skeleton-backbone":
        return train_backbone(cfg, samples, resume=args.resume)
    return train_adapters(cfg, samples, resume=args.resume)
