"""Visual encoder `E_vis` (paper §3.1): prompt image → dense visual tokens, frozen in the prompt stages.

Two backends behind one interface, both a Hugging Face `Dinov2Model`:

- ``embedded``: a small ViT built from `VisualEncoderConfig` sizes and pretrained in this project
  without labels (masked-image reconstruction on renderings and prompts, `viprig.train.visual`),
  small enough to ship in ``assets/``.
- ``dinov2``: real DINOv2 (Oquab et al. 2023, e.g. ViT-S/14) read from a local folder; nothing is
  downloaded.

`encode` takes images in [0, 1], normalizes them with the config's mean/std, resizes to the
configured size, and returns the last hidden state (CLS token first, then the patch grid).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn
from transformers import Dinov2Config, Dinov2Model

from ..errors import RigError
from .layers import Block

BACKENDS = ("embedded", "dinov2")


@dataclass
class VisualEncoderConfig:
    """Backend and sizes of `E_vis`.

    Attributes:
        backend: ``"embedded"`` (built from the sizes below) or ``"dinov2"`` (loaded from ``dinov2_path``).
        dinov2_path: local folder with a `Dinov2Model` (``config.json`` + weights); ``dinov2`` only.
        image_size: side the input is resized to.
        patch_size: ViT patch side (embedded only; DINOv2 uses its own).
        hidden_size: token width C (embedded only).
        num_layers: transformer layers (embedded only).
        heads: attention heads (embedded only).
        mlp_ratio: feed-forward expansion (embedded only).
        mean: per-channel normalization mean (ImageNet, as DINOv2 was trained with).
        std: per-channel normalization std.
    """

    backend: str = "embedded"
    dinov2_path: str = ""
    image_size: int = 224
    patch_size: int = 16
    hidden_size: int = 128
    num_layers: int = 4
    heads: int = 4
    mlp_ratio: int = 2
    mean: tuple[float, float, float] = field(default=(0.485, 0.456, 0.406))
    std: tuple[float, float, float] = field(default=(0.229, 0.224, 0.225))


class VisualEncoder(nn.Module):
    """`E_vis`: ``encode(images (B, 3, H, W) in [0, 1]) -> tokens (B, M, C)``.

    Args:
        config: see `VisualEncoderConfig`.

    Raises:
        RigError: for an unknown backend, or a ``dinov2`` folder that cannot be loaded.
    """

    kind = "visual-encoder"
    config_class = VisualEncoderConfig

    def __init__(self, config: VisualEncoderConfig) -> None:
        super().__init__()
        self.config = config
        if config.backend == "embedded":
            hf = Dinov2Config(
                hidden_size=config.hidden_size,
                num_hidden_layers=config.num_layers,
                num_attention_heads=config.heads,
                mlp_ratio=config.mlp_ratio,
                patch_size=config.patch_size,
                image_size=config.image_size,
            )
            self.vit = Dinov2Model(hf)
        elif config.backend == "dinov2":
            try:
                self.vit = Dinov2Model.from_pretrained(config.dinov2_path, local_files_only=True)
            except (OSError, ValueError) as err:
                raise RigError(
                    f"Could not load DINOv2 from {config.dinov2_path!r}: {err}. Point dinov2_path at a local "
                    "folder holding a Dinov2Model (config.json + model.safetensors)."
                ) from err
        else:
            raise RigError(f"Unknown visual encoder backend {config.backend!r}; choose one of {BACKENDS}.")
        self.register_buffer("mean", torch.tensor(config.mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(config.std).view(1, 3, 1, 1), persistent=False)

    @property
    def dim(self) -> int:
        """Token width C."""
        return int(self.vit.config.hidden_size)

    @property
    def patch_size(self) -> int:
        return int(self.vit.config.patch_size)

    @property
    def grid(self) -> int:
        """Patches per side at the configured image size."""
        return self.config.image_size // self.patch_size

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) in [0, 1] → (B, 3, S, S) normalized, S = image_size."""
        if images.ndim != 4 or images.shape[1] != 3:
            raise RigError(f"Visual encoder expects images of shape (B, 3, H, W); got {tuple(images.shape)}.")
        S = self.config.image_size
        if images.shape[-2:] != (S, S):
            images = F.interpolate(images, size=(S, S), mode="bilinear", align_corners=False, antialias=True)
        return (images - self.mean) / self.std

    def forward(self, images: torch.Tensor, bool_masked_pos: torch.Tensor | None = None) -> torch.Tensor:
        """Dense tokens of images in [0, 1].

        Args:
            images: (B, 3, H, W) float in [0, 1].
            bool_masked_pos: (B, grid²) patches to replace by the mask token (pretraining only).

        Returns:
            (B, 1 + grid², C) last hidden state, CLS first.
        """
        pixel_values = self.preprocess(images.to(self.mean.dtype))
        return self.vit(pixel_values=pixel_values, bool_masked_pos=bool_masked_pos).last_hidden_state

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """The frozen-encoder interface: ``(B, 3, H, W)`` in [0, 1] → ``(B, M, C)`` tokens."""
        return self.forward(images)


class PixelDecoder(nn.Module):
    """Light decoder for masked-image pretraining: patch tokens → normalized pixels of each patch.

    Args:
        dim: encoder token width.
        patch_size: pixels per patch side.
        depth: transformer layers (one is enough: the encoder does the work, as in MAE).
        heads: attention heads.
    """

    def __init__(self, *, dim: int, patch_size: int, depth: int = 1, heads: int = 4) -> None:
        super().__init__()
        self.layers = nn.ModuleList(Block(dim=dim, heads=heads, ff_mult=2) for _ in range(depth))
        self.norm = nn.LayerNorm(dim)
        self.out = nn.Linear(dim, patch_size * patch_size * 3)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """(B, 1 + P, C) encoder tokens → (B, P, p²·3) predicted pixels (CLS dropped)."""
        x = tokens
        for layer in self.layers:
            x = layer(x)
        return self.out(self.norm(x))[:, 1:]


def patchify(images: torch.Tensor, patch_size: int) -> torch.Tensor:
    """(B, 3, H, W) → (B, (H/p)·(W/p), p·p·3), patches in row-major order like the ViT's tokens."""
    B, C, H, W = images.shape
    p = patch_size
    x = images.reshape(B, C, H // p, p, W // p, p)
    return x.permute(0, 2, 4, 3, 5, 1).reshape(B, (H // p) * (W // p), p * p * C)
