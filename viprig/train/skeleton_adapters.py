"""Stage-1 adapter training (``skeleton-adapters``): frozen backbone and `E_vis`, trainable `R_skel` + adapters.

The job config (`SkeletonAdaptersJob`) lives in `viprig.train.skeleton`, the steps both adapter stages
share in `viprig.train.adapters`. The frozen outputs (shape latents, `E_vis` tokens of every prompt, and
for ``spatial`` models each token's anchor in the prompt view, for ``sketch_read`` models the prompt
images) are computed once and cached in ``out/features.pt``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from torch import nn
from tqdm.auto import tqdm

from ..models.skeleton_backbone import SkeletonBackbone
from ..models.skeleton_generator import SkeletonGenerator
from .adapters import feature_stamp, load_frozen, sources
from .common import cached_features, default_view, fit_and_save, image_tensor, load_synth, sample_seed
from .loop import Dist, init_distributed, seed_everything_for_job
from .skeleton import SkeletonAdaptersJob, pad_tokens, point_features, token_examples

PromptFn = Callable[[object, list[int]], torch.Tensor]  # (sample, seeds) -> (P, 3, H, W) float in [0, 1]
ViewFn = Callable[[object], object]  # sample -> the `View` its prompts are drawn in


def default_skeleton_prompt(sample, seeds: list[int]) -> torch.Tensor:
    """The training prompts: the target variant's skeleton drawn over its selected view, one per perturbation seed."""
    from ..prompts import skeleton_prompt
    from ..render import render_buffers

    mesh = sample.mesh
    view = default_view(sample)
    buffers = render_buffers(mesh, view)  # render once, draw every perturbation on it
    imgs = [skeleton_prompt(mesh, sample.skeleton, view, s, buffers=buffers) for s in seeds]
    return torch.stack([image_tensor(im) for im in imgs])


class AdapterLoss(nn.Module):
    """``(latents, tokens, prompt) -> CE`` with cached frozen features, the module DDP wraps."""

    def __init__(self, generator: SkeletonGenerator) -> None:
        super().__init__()
        self.generator = generator

    def forward(
        self,
        latents: torch.Tensor,  # (B, L, Ds) cached shape latents
        tokens: torch.Tensor,  # (B, T) BOS … EOS PAD…
        prompt: torch.Tensor,  # (B, M, C) cached E_vis tokens
        anchors: torch.Tensor | None = None,  # (B, T, 3) spatial models
        image: torch.Tensor | None = None,  # (B, 3, H, W) prompt images, for sketch_read
    ) -> torch.Tensor:
        return self.generator.loss(latents, tokens, prompt, anchors, image)


def build_generator(job: SkeletonAdaptersJob, backbone: SkeletonBackbone, media_dim: int) -> SkeletonGenerator:
    """A generator around a copy of the trained backbone, frozen, with fresh resampler and adapters.

    Args:
        job: the job config (its ``model`` fields but ``backbone``).
        backbone: the trained backbone; its config replaces ``job.model.backbone``.
        media_dim: the visual encoder's width; it replaces ``job.model.media_dim``.

    Returns:
        The generator, backbone frozen.
    """
    fields = {k: v for k, v in vars(job.model).items() if k != "backbone"}
    return SkeletonGenerator.from_backbone(backbone, **{**fields, "media_dim": media_dim}).freeze_backbone()


@torch.no_grad()
def adapter_features(
    samples: Sequence,
    backbone: SkeletonBackbone,
    visual: nn.Module,
    *,
    num_points: int,
    prompts_per_sample: int,
    seed: int,
    prompt_fn: PromptFn = default_skeleton_prompt,
    batch_size: int = 8,
    seqs: Sequence[torch.Tensor] | None = None,
    view_fn: ViewFn = default_view,
    keep_images: bool = False,
) -> dict[str, torch.Tensor]:
    """The frozen outputs of stage 1, computed once.

    Args:
        samples: objects with ``.mesh`` and ``.skeleton``.
        backbone: the frozen backbone (its shape encoder makes the latents).
        visual: the frozen `VisualEncoder`.
        num_points: surface samples per mesh.
        prompts_per_sample: P, prompts per sample.
        seed: the run seed (`sample_seed` of each sample seeds its points and prompts).
        prompt_fn: ``(sample, seeds) -> (P, 3, H, W)`` prompt images.
        batch_size: meshes per shape-encoder call.
        seqs: the samples' token sequences; given (spatial models), their anchors are cached too.
        view_fn: ``sample -> View``, the view ``prompt_fn`` draws in.
        keep_images: also keep the prompt images (sketch-reading models).

    Returns:
        ``{"latents": (S, L, Ds), "prompts": (S, P, M, C)}``, plus ``"anchors": (S, T_max, 3)`` with
        ``seqs`` and ``"images": (S, P, 3, H, W) uint8`` with ``keep_images``.
    """
    from ..prompts.positions import anchor_positions

    points = point_features(samples, num_points, seed)
    latents = torch.cat([backbone.encode_shape(points[i : i + batch_size]) for i in range(0, len(points), batch_size)])
    prompts, images = [], []
    for i, s in enumerate(tqdm(samples, desc="skeletal prompts", leave=False)):
        seeds = [sample_seed(seed, i * prompts_per_sample + k) for k in range(prompts_per_sample)]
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
    view_fn: ViewFn = default_view,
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
        The training summary of `fit` plus ``num_examples`` and ``prepare_s``.
    """
    d = d or init_distributed()
    seed_everything_for_job(job.train.seed)
    t_prep = time.perf_counter()
    backbone, visual = load_frozen(job, SkeletonBackbone)
    gen = build_generator(job, backbone, visual.dim)
    keep, seqs = token_examples(samples, backbone.config.max_tokens)
    kept = [samples[i] for i in keep]
    P, reads, spatial = job.prompts_per_sample, gen.config.sketch_read, gen.config.spatial
    stamp = feature_stamp(job, len(kept), spatial=spatial, **({"images": True} if reads else {}))
    feats = cached_features(
        Path(job.out) / "features.pt", stamp,
        lambda: adapter_features(
            kept, backbone, visual, num_points=backbone.config.shape.num_points, prompts_per_sample=P,
            seed=job.train.seed, prompt_fn=prompt_fn, seqs=seqs if spatial else None, view_fn=view_fn,
            keep_images=reads,
        ),
        d,
    )  # fmt: skip
    latents, prompts, anchors = feats["latents"], feats["prompts"], feats.get("anchors")

    def make_batch(idx: list[int]) -> dict[str, torch.Tensor]:
        s, k = [i // P for i in idx], [i % P for i in idx]  # example = (sample, prompt perturbation)
        tokens = pad_tokens([seqs[i] for i in s], backbone.config.pad_id)
        batch = {"latents": latents[s], "tokens": tokens, "prompt": prompts[s, k]}
        if anchors is not None:
            batch["anchors"] = anchors[s, : tokens.shape[1]]
        if reads:
            batch["image"] = feats["images"][s, k].float() / 255.0
        return batch

    return fit_and_save(
        job, AdapterLoss(gen), gen.trainable_parameters(), make_batch, len(kept) * P, gen, gen.config, d=d,
        resume=resume, prepare_s=time.perf_counter() - t_prep, card=sources(job, fusion=gen.config.fusion),
    )  # fmt: skip


def run(job: SkeletonAdaptersJob, *, resume: bool = False) -> dict:
    """The ``skeleton-adapters`` job: read ``job.data`` and train (see `train_adapters`)."""
    return train_adapters(job, load_synth(job.data, job.split, job.max_samples), resume=resume)
