"""Skeleton backbone (UniRig, Zhang et al. 2025): a decoder-only transformer over skeleton-tree tokens.

The shape encoder's latent set, projected to the model width, is a prefix in front of the token
sequence (UniRig passes it as ``inputs_embeds``, not through cross-attention). Learned positions index
the tokens only, so anything put in front of them (the prompt tokens of the "prefix" fusion ablation)
does not shift the positions the backbone was trained with. Attention is causal over the whole
sequence, which lets decoding keep one KV cache per layer. Trained geometry-only, then frozen.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from .layers import Block
from .shape_encoder import ShapeEncoder, ShapeEncoderConfig

Hook = Callable[[int, torch.Tensor], torch.Tensor]


@dataclass
class SkeletonBackboneConfig:
    """Sizes and vocabulary of the skeleton backbone.

    Attributes:
        shape: the shape encoder trained jointly with the backbone.
        vocab_size: tokenizer vocabulary (UniRig: 256 bins + branch, BOS, EOS, PAD, ...).
        bos_id: begin-of-sequence token.
        eos_id: end-of-sequence token.
        pad_id: padding token, ignored by the loss.
        dim: model width.
        depth: transformer layers.
        heads: attention heads.
        ff_mult: feed-forward expansion.
        max_tokens: longest token sequence (BOS … EOS) the position table covers.
    """

    shape: ShapeEncoderConfig = field(default_factory=ShapeEncoderConfig)
    vocab_size: int = 267
    bos_id: int = 257
    eos_id: int = 258
    pad_id: int = 259
    dim: int = 192
    depth: int = 8
    heads: int = 6
    ff_mult: int = 4
    max_tokens: int = 1024


class SkeletonBackbone(nn.Module):
    """Shape encoder + prefix projection + causal transformer + next-token head.

    Args:
        config: see `SkeletonBackboneConfig`.
    """

    kind = "skeleton-backbone"
    config_class = SkeletonBackboneConfig

    def __init__(self, config: SkeletonBackboneConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.shape_encoder = ShapeEncoder(c.shape)
        self.prefix_proj = nn.Linear(c.shape.dim, c.dim)
        self.tok_embed = nn.Embedding(c.vocab_size, c.dim)
        self.pos_embed = nn.Embedding(c.max_tokens, c.dim)
        self.blocks = nn.ModuleList(Block(dim=c.dim, heads=c.heads, ff_mult=c.ff_mult) for _ in range(c.depth))
        self.norm = nn.LayerNorm(c.dim)
        self.head = nn.Linear(c.dim, c.vocab_size, bias=False)
        nn.init.normal_(self.tok_embed.weight, std=0.02)
        nn.init.normal_(self.pos_embed.weight, std=0.02)

    def encode_shape(self, points: torch.Tensor, *, generator: torch.Generator | None = None) -> torch.Tensor:
        """(B, N, 6) surface samples → (B, L, Ds) shape latents F_G."""
        return self.shape_encoder(points, generator=generator)

    def embed_prefix(self, shape_latents: torch.Tensor) -> torch.Tensor:
        """(B, L, Ds) shape latents → (B, L, D) prefix embeddings."""
        return self.prefix_proj(shape_latents)

    def embed_tokens(self, tokens: torch.Tensor, pos_offset: int = 0) -> torch.Tensor:
        """(B, T) token ids at positions ``pos_offset …`` → (B, T, D)."""
        T = tokens.shape[1]
        if pos_offset + T > self.config.max_tokens:
            raise ValueError(f"token sequence of {pos_offset + T} exceeds max_tokens={self.config.max_tokens}")
        pos = torch.arange(pos_offset, pos_offset + T, device=tokens.device)
        return self.tok_embed(tokens) + self.pos_embed(pos)[None]

    def embed_token(self, token: int, pos: int) -> torch.Tensor:
        """`embed_tokens` of one token id at position ``pos`` → (1, 1, D), by indexing the tables (decoding)."""
        if pos >= self.config.max_tokens:
            raise ValueError(f"token sequence of {pos + 1} exceeds max_tokens={self.config.max_tokens}")
        return (self.tok_embed.weight[token] + self.pos_embed.weight[pos])[None, None]

    def run(self, x: torch.Tensor, *, caches: list[dict] | None = None, hook: Hook | None = None) -> torch.Tensor:
        """Run the transformer layers.

        Args:
            x: (B, S, D) embeddings; with caches, only the positions after those already cached.
            caches: one dict per layer, filled and extended in place (KV-cache decoding).
            hook: ``hook(layer, h) -> h`` applied after each layer; the skeleton adapters go here.

        Returns:
            (B, S, D) final hidden states (normalized).
        """
        if caches is not None and x.shape[1] == 1:  # one decoding step: the lean path, the same numbers
            return self._step(x, caches, hook)
        for i, block in enumerate(self.blocks):
            x = block(x, causal=True, cache=None if caches is None else caches[i])
            if hook is not None:
                x = hook(i, x)
        return self.norm(x)

    def _step(self, x: torch.Tensor, caches: list[dict], hook: Hook | None) -> torch.Tensor:
        """`run` of one new position (B, 1, D) with the caches, through each block's `Block.stepper`.

        A layer's cache is its decoding state: the keys and values so far, and the step with the weights bound
        at the first step of this decode.
        """
        for i, (block, cache) in enumerate(zip(self.blocks, caches)):
            if "step" not in cache:
                cache["step"] = block.stepper()
            x = cache["step"](x, cache)
            if hook is not None:
                x = hook(i, x)
        n = self.norm
        return F.layer_norm(x, n.normalized_shape, n.weight, n.bias, n.eps)

    def logits(self, h: torch.Tensor) -> torch.Tensor:
        """(B, T, D) hidden states → (B, T, V) next-token logits."""
        return self.head(h)

    def forward(self, shape_latents: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        """Teacher-forced logits.

        Args:
            shape_latents: (B, L, Ds) from `encode_shape`.
            tokens: (B, T) input tokens (BOS …), PAD-padded at the end.

        Returns:
            (B, T, V) logits; position t predicts token t + 1.
        """
        prefix = self.embed_prefix(shape_latents)  # (B, L, D)
        h = self.run(torch.cat([prefix, self.embed_tokens(tokens)], dim=1))  # (B, L + T, D)
        return self.logits(h[:, prefix.shape[1] :])


def next_token_loss(logits: torch.Tensor, targets: torch.Tensor, pad_id: int) -> torch.Tensor:
    """Mean cross-entropy over non-PAD targets; logits (B, T, V), targets (B, T)."""
    return F.cross_entropy(logits.flatten(0, 1).float(), targets.flatten(), ignore_index=pad_id)
