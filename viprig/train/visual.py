"""``visual-encoder`` job: pretrain the embedded `E_vis` without labels by masked-image reconstruction.

Images are what the encoder will see in use: shaded renderings and skeletal / rigidity prompts of
SynthRig samples. A random subset of patches is replaced by the ViT's mask token (SimMIM-style, so the
encoder keeps its full token grid, as it is used downstream) and a light decoder predicts the pixels of
the masked patches, normalized per patch as in MAE. Only the encoder is saved; it is frozen afterwards.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..models.visual_encoder import PixelDecoder, VisualEncoder, VisualEncoderConfig, patchify
from .common import cached_features, default_view, fit_and_save, image_tensor, load_synth, sample_seed
from .loop import Dist, TrainConfig, init_distributed, seed_everything_for_job

ImagesFn = Callable[[object, int], torch.Tensor]  # (sample, seed) -> (K, 3, H, W) float in [0, 1]


@dataclass
class VisualEncoderJob:
    """``python -m viprig.train visual-encoder``; the defaults train the shipped `E_vis` (800 steps, 300 samples).

    Attributes:
        model: the embedded encoder's sizes (backend must be ``embedded``).
        train: optimization.
        data: SynthRig folder.
        out: output folder.
        split: data split.
        max_samples: use only the first n samples (0: all); every rigidity style is a sample here.
        mask_ratio: fraction of patches masked per image.
        decoder_depth: transformer layers of the pixel decoder.
        norm_pix: predict per-patch normalized pixels (MAE's better target).
    """

    model: VisualEncoderConfig = field(default_factory=VisualEncoderConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(steps=800, lr=5e-4, batch_size=16))
    data: str = "data/synthrig"
    out: str = "runs/visual-encoder"
    split: str = "train"
    max_samples: int = 300
    mask_ratio: float = 0.6
    decoder_depth: int = 1
    norm_pix: bool = True


def default_images(sample, seed: int) -> torch.Tensor:
    """A sample's shaded rendering plus its perturbed skeletal and rigidity prompts, in its selected view."""
    from ..prompts import rigidity_prompt, skeleton_prompt
    from ..render import render_buffers

    mesh = sample.mesh
    view = default_view(sample)
    buf = render_buffers(mesh, view)  # one rendering under all three images
    skel = skeleton_prompt(mesh, sample.skeleton, view, seed, buffers=buf)
    rig = rigidity_prompt(mesh, sample.weights, view, seed, buffers=buf)
    return torch.stack([image_tensor(im) for im in (buf.color, skel, rig)])


class MaskedImageLoss(nn.Module):
    """``(images, mask) -> MSE`` on the masked patches.

    Args:
        encoder: the ViT being pretrained.
        decoder: its pixel decoder.
        norm_pix: normalize each target patch by its own mean and std.
    """

    def __init__(self, encoder: VisualEncoder, decoder: PixelDecoder, norm_pix: bool = True) -> None:
        super().__init__()
        self.encoder, self.decoder, self.norm_pix = encoder, decoder, norm_pix

    def forward(self, images: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """images (B, 3, S, S) in [0, 1], mask (B, grid²) bool True = hidden → scalar loss."""
        pred = self.decoder(self.encoder(images, bool_masked_pos=mask))  # (B, P, p²·3)
        target = patchify(self.encoder.preprocess(images), self.encoder.patch_size)  # (B, P, p²·3)
        if self.norm_pix:
            mu, var = target.mean(-1, keepdim=True), target.var(-1, keepdim=True)
            target = (target - mu) / (var + 1e-6).sqrt()
        err = ((pred.float() - target) ** 2).mean(-1)  # (B, P)
        m = mask.float()
        return (err * m).sum() / m.sum().clamp(min=1)


def random_masks(idx: Sequence[int], num_patches: int, ratio: float, seed: int) -> torch.Tensor:
    """(B, num_patches) masks with ``round(ratio · P)`` patches hidden, a pure function of (seed, indices)."""
    rng = np.random.default_rng([seed, *idx])
    k = max(1, int(round(ratio * num_patches)))
    out = np.zeros((len(idx), num_patches), dtype=bool)
    for row in out:
        row[rng.choice(num_patches, size=k, replace=False)] = True
    return torch.from_numpy(out)


def train_visual(
    job: VisualEncoderJob,
    samples: Sequence,
    *,
    resume: bool = False,
    d: Dist | None = None,
    images_fn: ImagesFn = default_images,
) -> dict:
    """Pretrain the embedded `VisualEncoder` and save it to ``job.out``.

    Args:
        job: the job config.
        samples: SynthRig samples (``.mesh``, ``.skeleton``, ``.weights``).
        resume: continue from ``job.out/checkpoint.pt`` (images are re-read from ``images.pt``).
        d: distributed context (default: from the environment).
        images_fn: ``(sample, seed) -> (K, 3, H, W)`` training images of one sample.

    Returns:
        The training summary of `fit` plus ``num_examples``.
    """
    if job.model.backend != "embedded":
        raise ValueError("only the embedded backend is pretrained here; DINOv2 comes pretrained")
    d = d or init_distributed()
    seed_everything_for_job(job.train.seed)
    t_prep = time.perf_counter()
    encoder = VisualEncoder(job.model)
    decoder = PixelDecoder(dim=encoder.dim, patch_size=encoder.patch_size, depth=job.decoder_depth)
    stamp = {"data": str(job.data), "n": len(samples), "seed": job.train.seed, "size": job.model.image_size}

    def render() -> dict:
        imgs = []
        for i, s in enumerate(samples):
            x = images_fn(s, sample_seed(job.train.seed, i))
            x = encoder.preprocess(x) * encoder.std + encoder.mean  # resize once, back to [0, 1]
            imgs.append((x.clamp(0, 1) * 255).round().to(torch.uint8))
        return {"images": torch.cat(imgs)}

    images = cached_features(Path(job.out) / "images.pt", stamp, render, d)["images"]  # (S·K, 3, S, S) uint8
    num_patches = encoder.grid**2
    prepare_s = time.perf_counter() - t_prep

    def make_batch(idx: list[int]) -> dict[str, torch.Tensor]:
        return {
            "images": images[idx].float() / 255.0,
            "mask": random_masks(idx, num_patches, job.mask_ratio, job.train.seed),
        }

    module = MaskedImageLoss(encoder, decoder, job.norm_pix)
    card = {"pretraining": {"objective": "masked-image reconstruction", "mask_ratio": job.mask_ratio}}
    return fit_and_save(
        job, module, list(module.parameters()), make_batch, len(images), encoder, job.model, d=d, resume=resume,
        prepare_s=prepare_s, card=card,
    )  # fmt: skip


def run(job: VisualEncoderJob, *, resume: bool = False) -> dict:
    """The ``visual-encoder`` job: read ``job.data`` and train (see `train_visual`)."""
    # every rigidity style is a different prompt image, so keep them all
    samples = load_synth(job.data, job.split, job.max_samples, one_per_variant=False)
    return train_visual(job, samples, resume=resume)
