"""Visual-prompt conditioning: the Perceiver Resampler and the zero-initialized gated adapter (paper §3).

Both follow Flamingo: resampler queries attend to ``cat(media, latents)``; adapters add
``tanh(α)·CrossAttn`` then ``tanh(β)·FFN`` with α = β = 0, so fresh adapters are the identity.
"""

from __future__ import annotations

import torch
from torch import nn

from .layers import Attention, FeedForward


class PerceiverResampler(nn.Module):
    """K learnable queries → K tokens summarizing a variable number of media tokens."""

    def __init__(self, *, dim: int, media_dim: int, num_queries: int = 32, depth: int = 2, heads: int = 4) -> None:
        super().__init__()
        self.media_proj = nn.Linear(media_dim, dim)
        self.queries = nn.Parameter(torch.randn(num_queries, dim) * 0.02)
        self.layers = nn.ModuleList()
        for _ in range(depth):
            self.layers.append(
                nn.ModuleDict(
                    {
                        "norm_media": nn.LayerNorm(dim),
                        "norm_q": nn.LayerNorm(dim),
                        "attn": Attention(dim=dim, heads=heads),
                        "ff": FeedForward(dim=dim),
                    }
                )
            )
        self.norm = nn.LayerNorm(dim)

    def forward(self, media: torch.Tensor, media_mask: torch.Tensor | None = None) -> torch.Tensor:
        """media (B, M, media_dim), optional mask (B, M) True = keep → (B, K, dim)."""
        B = media.shape[0]
        media = self.media_proj(media)  # (B, M, D)
        lat = self.queries.expand(B, -1, -1)  # (B, K, D)
        for layer in self.layers:
            q = layer["norm_q"](lat)
            kv = torch.cat([layer["norm_media"](media), q], dim=1)  # Flamingo: keys from media ⊕ latents
            key_mask = None
            if media_mask is not None:
                key_mask = torch.cat([media_mask, torch.ones(B, lat.shape[1], dtype=torch.bool, device=lat.device)], 1)
            lat = lat + layer["attn"](q, kv, key_mask=key_mask)
            lat = lat + layer["ff"](lat)
        return self.norm(lat)


class GatedAdapter(nn.Module):
    """``H + tanh(α)·CrossAttn(H, Z, Z)`` then ``+ tanh(β)·FFN(·)``, α = β = 0 at init."""

    def __init__(self, *, dim: int, context_dim: int | None = None, heads: int = 4, ff_mult: int = 2) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.attn = Attention(dim=dim, heads=heads, context_dim=context_dim)
        self.ff = FeedForward(dim=dim, mult=ff_mult)
        self.alpha = nn.Parameter(torch.zeros(1))
        self.beta = nn.Parameter(torch.zeros(1))

    def forward(self, h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """h (B, N, dim) hidden states, z (B, K, context_dim) prompt tokens → (B, N, dim)."""
        h = h + self.alpha.tanh() * self.attn(self.norm(h), z)
        return h + self.beta.tanh() * self.ff(h)
