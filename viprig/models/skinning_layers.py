"""Layers of the skinning backbone's joint stream and its Joint–Point Cross-Attention (Puppeteer), the joint
stream's inputs, and `Spread` (point features handed from a subsample to every vertex).

Keyword-only building blocks; `viprig.models.skinning_backbone` stacks them. Shapes: B batch, J joints,
n points in a chunk, D width, H heads.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .layers import Attention, Block, FeedForward

MAX_HOP = 9  # hop distances are clamped to 0..MAX_HOP (Puppeteer)


def joint_inputs(skeleton) -> np.ndarray:
    """Per-joint input features of a `viprig.Skeleton`.

    Args:
        skeleton: the joint tree (model frame).

    Returns:
        (J, 9) float32: parent xyz (the root's parent is itself), joint xyz, and the mean offset
        from the joint to its children (zeros for a leaf).
    """
    joints = skeleton.joints.astype(np.float32)
    parents = skeleton.parents
    par = joints[np.where(parents >= 0, parents, np.arange(len(parents)))]
    child_sum = np.zeros_like(joints)
    count = np.zeros(len(joints), np.float32)
    for p, c in skeleton.bones:
        child_sum[p] += joints[c] - joints[p]
        count[p] += 1
    child_mean = child_sum / np.maximum(count, 1)[:, None]
    return np.concatenate([par, joints, child_mean], axis=1).astype(np.float32)


def joint_hops(skeleton) -> np.ndarray:
    """(J, J) int64 graph-hop distances clamped to 0..9 (the topology-bias input)."""
    return np.clip(skeleton.hop_distances(), 0, MAX_HOP).astype(np.int64)


class HopBias(nn.Module):
    """Graph-hop distance → additive per-head attention bias, times a learnable scale."""

    def __init__(self, *, heads: int, embed_dim: int, scale_init: float) -> None:
        super().__init__()
        self.embed = nn.Embedding(MAX_HOP + 1, embed_dim)
        self.proj = nn.Linear(embed_dim, heads)
        self.scale = nn.Parameter(torch.tensor(float(scale_init)))

    def forward(self, hops: torch.Tensor) -> torch.Tensor:  # (B, J, J) long -> (B, H, J, J)
        b = self.proj(self.embed(hops.clamp(0, MAX_HOP)))  # (B, J, J, H)
        return self.scale * b.permute(0, 3, 1, 2)


class JointLayer(nn.Module):
    """Hop-biased joint self-attention then joint→shape cross-attention (each with its FFN).

    Args:
        dim: joint width; heads: attention heads; shape_dim: width of the shape latents; ff_mult: FFN expansion;
        hop_embed_dim, hop_scale_init: the `HopBias`.
    """

    def __init__(
        self, *, dim: int, heads: int, shape_dim: int, ff_mult: int, hop_embed_dim: int, hop_scale_init: float
    ) -> None:
        super().__init__()
        self.hop = HopBias(heads=heads, embed_dim=hop_embed_dim, scale_init=hop_scale_init)
        self.self_block = Block(dim=dim, heads=heads, ff_mult=ff_mult)
        self.shape_block = Block(dim=dim, heads=heads, context_dim=shape_dim, ff_mult=ff_mult)

    def forward(self, f_j: torch.Tensor, hops: torch.Tensor, mask: torch.Tensor, latents: torch.Tensor) -> torch.Tensor:
        f_j = self.self_block(f_j, bias=self.hop(hops), key_mask=mask)
        return self.shape_block(f_j, latents)


class JPCALayer(nn.Module):
    """One Joint–Point Cross-Attention step: joints read all points, then points read the joints.

    Args:
        dim: width of both streams; heads: attention heads; ff_mult: FFN expansion.
    """

    def __init__(self, *, dim: int, heads: int, ff_mult: int) -> None:
        super().__init__()
        self.heads = heads
        self.j_norm = nn.LayerNorm(dim)
        self.p_ctx_norm = nn.LayerNorm(dim)
        self.j2p = Attention(dim=dim, heads=heads)
        self.j_ff = FeedForward(dim=dim, mult=ff_mult)
        self.p2j = Block(dim=dim, heads=heads, context_dim=dim, ff_mult=ff_mult)

    def joints_from_points(self, f_j: torch.Tensor, point_chunks: Iterator[torch.Tensor]) -> torch.Tensor:
        """Joint→point attention with an online softmax over point chunks (exact for any chunking).

        Args:
            f_j: (B, J, D) joint features.
            point_chunks: iterator of (B, n, D) point-feature chunks covering the context set.

        Returns:
            (B, J, D) updated joint features.
        """
        B, J, D = f_j.shape
        H = self.heads
        q = self.j2p.to_q(self.j_norm(f_j)).view(B, J, H, -1).transpose(1, 2)  # (B, H, J, d)
        q = q * q.shape[-1] ** -0.5
        m = torch.full((B, H, J, 1), -torch.inf, dtype=q.dtype, device=q.device)  # running max
        denom = torch.zeros_like(m)
        acc = torch.zeros_like(q)  # (B, H, J, d)
        for f_p in point_chunks:
            k, v = self.j2p.context_kv(self.p_ctx_norm(f_p))  # (B, H, n, d)
            s = q @ k.transpose(-1, -2)  # (B, H, J, n)
            m_new = torch.maximum(m, s.amax(-1, keepdim=True))
            p = torch.exp(s - m_new)
            corr = torch.exp(m - m_new)
            denom = denom * corr + p.sum(-1, keepdim=True)
            acc = acc * corr + p @ v
            m = m_new
        out = (acc / denom).transpose(1, 2).reshape(B, J, D)
        f_j = f_j + self.j2p.to_out(out)
        return f_j + self.j_ff(f_j)

    def points_from_joints(self, f_p: torch.Tensor, f_j: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(B, n, D) points attend to (B, J, D) joints (padding masked) → (B, n, D)."""
        return self.p2j(f_p, f_j, key_mask=mask)


@dataclass
class Spread:
    """Point features computed at M query rows, handed to N output rows before the head.

    A dense mesh's vertices need no network pass each: the point features are a smooth function of a point's
    position and normal (each point reads only the latents and the joints), so `predict_weights` computes them
    at a subsample and blends the nearest ones (PointNet++'s feature propagation). The head, with the prior, the
    positions and γ of every output row, still runs per row, so the prior's boundaries stay sharp.

    Attributes:
        index: (N, k) long, the query rows each output row blends.
        weight: (N, k) float, their weights (rows sum to 1).
        pos: (B, N, pos_dim) prompt-view positions of the output rows, or None (the γ head reads them).
    """

    index: torch.Tensor
    weight: torch.Tensor
    pos: torch.Tensor | None = None

    def rows(self, h: torch.Tensor, sl: slice) -> torch.Tensor:
        """(B, M, D) query-row features → (B, n, D) features of output rows ``sl``."""
        return (h[:, self.index[sl]] * self.weight[sl, :, None]).sum(-2)
