"""Leaf building blocks shared by every model: attention, feed-forward, Fourier features.

Keyword-only constructors (flamingo-pytorch style); shapes in comments use B batch, N/M sequence
lengths, D width, H heads.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn


class Attention(nn.Module):
    """Multi-head attention from `x` to `context` (self-attention when context is None).

    Supports an additive bias (B, H, N, M) and a key padding mask (B, M) with True = keep, plus a
    KV cache for autoregressive decoding.
    """

    def __init__(self, *, dim: int, heads: int = 4, context_dim: int | None = None, qkv_bias: bool = False) -> None:
        super().__init__()
        assert dim % heads == 0, "dim must be divisible by heads"
        self.heads = heads
        context_dim = context_dim or dim
        self.to_q = nn.Linear(dim, dim, bias=qkv_bias)
        self.to_kv = nn.Linear(context_dim, 2 * dim, bias=qkv_bias)
        self.to_out = nn.Linear(dim, dim)

    def forward(
        self,
        x: torch.Tensor,  # (B, N, D)
        context: torch.Tensor | None = None,  # (B, M, Dc)
        *,
        bias: torch.Tensor | None = None,  # (B, H, N, M) additive
        key_mask: torch.Tensor | None = None,  # (B, M) bool, True = attend
        causal: bool = False,
        cache: dict | None = None,
        kv: tuple[torch.Tensor, torch.Tensor] | None = None,  # `context_kv(context)`, reused across calls
    ) -> torch.Tensor:
        B, N, D = x.shape
        q = self.to_q(x).view(B, N, self.heads, -1).transpose(1, 2)  # (B, H, N, d)
        k, v = kv if kv is not None else self.context_kv(x if context is None else context)  # (B, H, M, d)
        if cache is not None:
            k, v = _append_to_cache(cache, torch.stack((k, v)))
        mask = None
        if bias is not None:
            mask = bias
        if key_mask is not None:
            km = torch.zeros(key_mask.shape, dtype=q.dtype, device=q.device).masked_fill(~key_mask, -math.inf)
            km = km[:, None, None, :]
            mask = km if mask is None else mask + km
        if causal and N > 1:  # one query at the end of the sequence may see every key: no mask needed
            M = k.shape[2]
            # queries are the last N positions of the M keys (prefix or cache sits before them)
            idx_q = torch.arange(M - N, M, device=x.device)[:, None]
            idx_k = torch.arange(M, device=x.device)[None, :]
            cm = torch.zeros(N, M, dtype=q.dtype, device=x.device).masked_fill(idx_k > idx_q, -math.inf)
            mask = cm if mask is None else mask + cm
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)  # (B, H, N, d)
        return self.to_out(out.transpose(1, 2).reshape(B, N, D))

    def context_kv(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys and values (B, H, M, d) of a context (B, M, Dc): cross-attention decoding computes them once."""
        k, v = self.to_kv(context).chunk(2, dim=-1)
        B, M = context.shape[:2]
        return tuple(t.view(B, M, self.heads, -1).transpose(1, 2) for t in (k, v))


def _append_to_cache(cache: dict, kv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Self-attention decoding: append new keys and values (2, B, H, N, d) to the earlier steps' and return all.

    Keys and values share one buffer (one copy per step). It grows by doubling, so a T-token decode copies
    O(T) values in all instead of re-concatenating the whole cache at every step.
    """
    n0, N = cache.get("n", 0), kv.shape[3]
    buf = cache.get("kv")
    if buf is None or n0 + N > buf.shape[3]:
        new = kv.new_empty(*kv.shape[:3], max(2 * (n0 + N), 64), kv.shape[4])
        if n0:
            new[:, :, :, :n0] = buf[:, :, :, :n0]
        cache["kv"] = buf = new
    buf[:, :, :, n0 : n0 + N] = kv
    cache["n"] = n0 + N
    return buf[0, :, :, : n0 + N], buf[1, :, :, : n0 + N]


class FeedForward(nn.Module):
    """Pre-norm GELU MLP with expansion `mult`."""

    def __init__(self, *, dim: int, mult: int = 4) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim * mult), nn.GELU(), nn.Linear(dim * mult, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class Block(nn.Module):
    """Pre-norm transformer block: (self- or cross-) attention then feed-forward, both residual."""

    def __init__(self, *, dim: int, heads: int = 4, context_dim: int | None = None, ff_mult: int = 4) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.context_norm = nn.LayerNorm(context_dim or dim) if context_dim is not None else None
        self.attn = Attention(dim=dim, heads=heads, context_dim=context_dim)
        self.ff = FeedForward(dim=dim, mult=ff_mult)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None, **attn_kwargs) -> torch.Tensor:
        if context is not None and self.context_norm is not None:
            context = self.context_norm(context)
        x = x + self.attn(self.norm(x), context, **attn_kwargs)
        return x + self.ff(x)

    def stepper(self) -> Callable[[torch.Tensor, dict], torch.Tensor]:
        """``step(x, cache)``: ``forward(x, causal=True, cache=cache)`` of a self-attention block for one new position.

        Decoding runs every layer once per token on a (B, 1, D) input: a handful of one-row products, where nn.Module
        calls, attribute lookups and per-call overhead dominate on CPU. The step binds the weights once (call this once
        per decode), the query, key and value projections as one pre-transposed (D, 3D) matrix and the others
        pre-transposed too, which makes a 60-joint decode about a tenth faster. The one query sees every cached key,
        so there is no mask, and its key and value go into the cache in one copy. The products are summed in another
        order than ``forward``'s, so the numbers agree to float rounding, not to the bit.
        """
        assert self.context_norm is None, "the decoding step is the self-attention block's"
        n1, attn, (n2, up, act, down) = self.norm, self.attn, self.ff.net
        heads, approximate, D = attn.heads, act.approximate, n1.normalized_shape[0]
        ln1 = n1.normalized_shape, n1.weight, n1.bias, n1.eps
        ln2 = n2.normalized_shape, n2.weight, n2.bias, n2.eps
        w_qkv = torch.cat([attn.to_q.weight, attn.to_kv.weight]).t().contiguous()  # (D, 3D)
        b_qkv = None if attn.to_q.bias is None else torch.cat([attn.to_q.bias, attn.to_kv.bias])
        (wo, bo), (wu, bu), (wd, bd) = ((m.weight.t().contiguous(), m.bias) for m in (attn.to_out, up, down))

        def linear(h: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None) -> torch.Tensor:  # (B, i) @ (i, o)
            return torch.mm(h, w) if b is None else torch.addmm(b, h, w)

        def step(x: torch.Tensor, cache: dict) -> torch.Tensor:  # (B, 1, D) -> (B, 1, D)
            B = x.shape[0]
            qkv = linear(F.layer_norm(x, *ln1).view(B, D), w_qkv, b_qkv)  # (B, 3D)
            q = qkv[:, :D].view(B, 1, heads, -1).transpose(1, 2)  # (B, H, 1, d)
            k, v = _append_to_cache(cache, qkv[:, D:].view(B, 1, 2, heads, -1).permute(2, 0, 3, 1, 4))
            a = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(B, D)
            x = x + linear(a, wo, bo).view(B, 1, D)
            u = F.gelu(linear(F.layer_norm(x, *ln2).view(B, D), wu, bu), approximate=approximate)
            return x + linear(u, wd, bd).view(B, 1, D)

        return step


class FourierEmbed(nn.Module):
    """Fixed sin/cos features of coordinates at octave frequencies, concatenated with the input, then a Linear."""

    def __init__(self, *, in_dim: int, dim: int, num_freqs: int = 8) -> None:
        super().__init__()
        self.register_buffer("freqs", (2.0 ** torch.arange(num_freqs)) * math.pi, persistent=False)
        self.proj = nn.Linear(in_dim * (2 * num_freqs + 1), dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (..., in_dim) -> (..., dim)
        ang = x[..., None] * self.freqs  # (..., in_dim, F)
        feats = torch.cat([x, ang.sin().flatten(-2), ang.cos().flatten(-2)], dim=-1)
        return self.proj(feats)
