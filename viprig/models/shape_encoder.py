"""Shape encoder (3DShape2VecSet, Zhang et al. 2023): surface samples → a set of latent vectors `F_G`.

Farthest-point sampling picks L of the N surface samples as queries; the queries cross-attend to all N
samples (Fourier-embedded position + normal), then self-attention layers mix the latent set. The latent
set is the geometry condition of both stages: the skeleton backbone takes it as a prefix and the skinning
backbone's point stream attends to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .layers import Block, FourierEmbed


@dataclass
class ShapeEncoderConfig:
    """Sizes of the shape encoder.

    Attributes:
        num_points: surface samples per mesh the encoder is trained with (the sampler's default).
        num_latents: L, queries chosen by farthest-point sampling.
        dim: D, width of the latent set.
        depth: self-attention layers after the cross-attention.
        heads: attention heads.
        num_freqs: Fourier octaves for the point embedding.
        ff_mult: feed-forward expansion.
    """

    num_points: int = 2048
    num_latents: int = 128
    dim: int = 128
    depth: int = 2
    heads: int = 4
    num_freqs: int = 8
    ff_mult: int = 4


def farthest_point_sample(
    xyz: torch.Tensor,  # (B, N, 3)
    num_samples: int,
    *,
    start: torch.Tensor | None = None,  # (B,) long
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Indices of `num_samples` points chosen greedily, each the farthest from those chosen so far.

    Args:
        xyz: point positions.
        num_samples: how many to choose (≤ N).
        start: first index per batch item. When None and no generator is given, the point farthest
            from the centroid is used, which makes the choice independent of the input order (up to
            exact distance ties). With a generator, the start is drawn uniformly from it.
        generator: seeds a random start (no global RNG is touched).

    Returns:
        (B, num_samples) long indices into N.
    """
    B, N, _ = xyz.shape
    if num_samples > N:
        raise ValueError(f"cannot choose {num_samples} of {N} points")
    if start is None:
        if generator is not None:
            start = torch.randint(N, (B,), generator=generator, device=generator.device).to(xyz.device)
        else:
            centroid = xyz.mean(dim=1, keepdim=True)  # (B, 1, 3)
            start = ((xyz - centroid) ** 2).sum(-1).argmax(dim=1)  # (B,)
    idx = torch.empty(B, num_samples, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=xyz.device)
    batch = torch.arange(B, device=xyz.device)
    cur = start
    for i in range(num_samples):
        idx[:, i] = cur
        d = ((xyz - xyz[batch, cur][:, None, :]) ** 2).sum(-1)  # (B, N)
        dist = torch.minimum(dist, d)
        cur = dist.argmax(dim=1)
    return idx


class ShapeEncoder(nn.Module):
    """Point cloud with normals → latent set.

    Args:
        config: sizes; see `ShapeEncoderConfig`.
    """

    def __init__(self, config: ShapeEncoderConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.embed = FourierEmbed(in_dim=6, dim=c.dim, num_freqs=c.num_freqs)
        self.cross = Block(dim=c.dim, heads=c.heads, context_dim=c.dim, ff_mult=c.ff_mult)
        self.layers = nn.ModuleList(Block(dim=c.dim, heads=c.heads, ff_mult=c.ff_mult) for _ in range(c.depth))
        self.norm = nn.LayerNorm(c.dim)

    def forward(
        self,
        points: torch.Tensor,  # (B, N, 6) xyz + normal
        *,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Encode surface samples.

        Args:
            points: positions in [-1, 1] and unit normals, concatenated.
            generator: optional; randomizes the FPS start (training-time variety). None is deterministic.

        Returns:
            (B, L, D) latent set F_G.
        """
        B, N, _ = points.shape
        L = min(self.config.num_latents, N)
        feats = self.embed(points)  # (B, N, D)
        idx = farthest_point_sample(points[..., :3].detach(), L, generator=generator)  # (B, L)
        queries = torch.gather(feats, 1, idx[..., None].expand(-1, -1, feats.shape[-1]))  # (B, L, D)
        x = self.cross(queries, feats)  # queries read the whole surface, not only their own sample
        for layer in self.layers:
            x = layer(x)
        return self.norm(x)
