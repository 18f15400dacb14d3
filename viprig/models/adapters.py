"""Visual-prompt conditioning (paper §3): the Perceiver Resampler and the zero-initialized gated adapter.

Both follow Flamingo: resampler queries attend to ``cat(media, latents)``; a `GatedAdapter` adds
``tanh(α)·CrossAttn`` then ``tanh(β)·FFN`` with α = β = 0, so fresh adapters are the identity.

Around that block sit our two deviations (why and what was measured: docs/DEVIATIONS.md):
*spatial* queries (`SpatialQuery`, `SpatialAdapter`; a spatial resampler), so a point or joint attends to
the prompt near its own place in the view, and an *image read* (`ImageRead`), the prompt's pixels around
each query, for strokes thinner than a patch token. Both stay under the adapter's zero gate.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .layers import Attention, FeedForward, FourierEmbed

POS_DIM = 3  # (u, v, visible): u, v in [-1, 1] (image x right, y down), visible in {0, 1}
PIXEL_POS_DIM = POS_DIM + 3  # (u, v, visible, r, g, b): with the prompt's colour under the point (pixel read)


def prompt_grid(num_tokens: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Image positions of a ViT's tokens: ``(pos (M, 2) in [-1, 1], is_patch (M,) bool)``.

    A square patch grid in row-major order, optionally preceded by one CLS token (which has no position).

    Raises:
        ValueError: when ``num_tokens`` is neither g² nor 1 + g².
    """
    for lead in (1, 0):
        g = math.isqrt(num_tokens - lead)
        if g > 0 and g * g == num_tokens - lead:
            c = (torch.arange(g, dtype=torch.float32) + 0.5) / g * 2 - 1
            yy, xx = torch.meshgrid(c, c, indexing="ij")
            pos = torch.cat([torch.zeros(lead, 2), torch.stack([xx, yy], -1).reshape(-1, 2)])
            is_patch = torch.cat([torch.zeros(lead, dtype=torch.bool), torch.ones(g * g, dtype=torch.bool)])
            return pos, is_patch
    raise ValueError(f"{num_tokens} visual tokens are not a square patch grid (with or without a CLS token)")


def sq_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(..., N, 2), (..., M, 2) → (..., N, M) squared distances."""
    return ((a[..., :, None, :] - b[..., None, :, :]) ** 2).sum(-1)


class PerceiverResampler(nn.Module):
    """K learnable queries → K tokens summarizing a variable number of media tokens.

    Args:
        dim: token width; media_dim: input width; num_queries: K; depth: layers; heads: attention heads.
        spatial: positional encodings and the locality prior described in the module docstring.
        pos_freqs: Fourier octaves of the position encodings (spatial only).
    """

    def __init__(
        self, *, dim: int, media_dim: int, num_queries: int = 32, depth: int = 2, heads: int = 4,
        spatial: bool = False, pos_freqs: int = 4,
    ) -> None:  # fmt: skip
        super().__init__()
        self.spatial = spatial
        self.media_proj = nn.Linear(media_dim, dim)
        self.queries = nn.Parameter(torch.randn(num_queries, dim) * 0.02)
        if spatial:
            self.pos_embed = FourierEmbed(in_dim=2, dim=dim, num_freqs=pos_freqs)
            g = math.ceil(math.sqrt(num_queries))
            self.query_pos = nn.Parameter(prompt_grid(g * g)[0][:num_queries].clone())  # the patch-centre layout
            self.log_sigma = nn.Parameter(torch.tensor(math.log(2.0 / g)))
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

    def token_positions(self) -> torch.Tensor | None:
        """(K, 2) image positions of the resampled tokens (None unless spatial)."""
        return self.query_pos if self.spatial else None

    def forward(self, media: torch.Tensor, media_mask: torch.Tensor | None = None) -> torch.Tensor:
        """media (B, M, media_dim), optional mask (B, M) True = keep → (B, K, dim)."""
        B, M = media.shape[:2]
        media = self.media_proj(media)  # (B, M, D)
        lat = self.queries.expand(B, -1, -1)  # (B, K, D)
        bias = None
        if self.spatial:
            pos, is_patch = (t.to(media.device) for t in prompt_grid(M))
            media = media + self.pos_embed(pos).to(media.dtype) * is_patch[:, None].to(media.dtype)
            lat = lat + self.pos_embed(self.query_pos)
            prior = -sq_dist(self.query_pos, pos) / (2 * self.log_sigma.exp() ** 2)  # (K, M)
            prior = prior.masked_fill(~is_patch[None], 0.0)
            bias = torch.cat([prior, prior.new_zeros(prior.shape[0], prior.shape[0])], 1)[None, None].to(media.dtype)
        for layer in self.layers:
            q = layer["norm_q"](lat)
            kv = torch.cat([layer["norm_media"](media), q], dim=1)  # Flamingo: keys from media ⊕ latents
            key_mask = None
            if media_mask is not None:
                key_mask = torch.cat([media_mask, torch.ones(B, lat.shape[1], dtype=torch.bool, device=lat.device)], 1)
            lat = lat + layer["attn"](q, kv, bias=bias, key_mask=key_mask)
            lat = lat + layer["ff"](lat)
        return self.norm(lat)


class SpatialQuery(nn.Module):
    """Position terms of a spatial cross-attention query (see the module docstring).

    ``embed(pos)`` (B, n, dim) is added to the normalized query; ``bias(pos, token_pos)`` (B, H, n, K) is the
    per-head locality prior, zero for points hidden in the prompt view. ``pos_dim`` is `POS_DIM`, or
    `PIXEL_POS_DIM` when each row also carries the prompt's colour at the point (only embedded).
    """

    def __init__(
        self, *, dim: int, heads: int, pos_freqs: int = 4, tau_range: tuple[float, float] = (0.1, 1.0),
        pos_dim: int = POS_DIM,
    ) -> None:  # fmt: skip
        super().__init__()
        self.embed = FourierEmbed(in_dim=pos_dim, dim=dim, num_freqs=pos_freqs)
        lo, hi = math.log(tau_range[0]), math.log(tau_range[1])
        self.log_tau = nn.Parameter(torch.linspace(lo, hi, heads) if heads > 1 else torch.tensor([lo]))

    def query(
        self, q: torch.Tensor, pos: torch.Tensor | None, token_pos: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The normalized query (B, n, dim) with its position added, and the attention bias (None without positions)."""
        if pos is None or token_pos is None:
            return q, None
        pos = pos.to(q.dtype)
        return q + self.embed(pos), self.bias(pos, token_pos)

    def bias(self, pos: torch.Tensor, token_pos: torch.Tensor) -> torch.Tensor:
        d2 = sq_dist(pos[..., :2], token_pos.to(pos.dtype))  # (B, n, K)
        tau2 = (2 * self.log_tau.exp() ** 2).to(pos.dtype)
        return -(d2[:, None] / tau2[None, :, None, None]) * pos[:, None, :, 2:3]  # (B, H, n, K)


class ImageRead(nn.Module):
    """Pixels of the prompt image around each query's position, embedded: (B, N, dim).

    For each radius r, an ``size × size`` bilinear grid of half-width r (in the [-1, 1] image frame, u right,
    v down) centred on each ``(u, v)``, read from the image average-pooled to about the grid's spacing so a
    thin stroke between two samples still shows (a fovea: fine near the query, coarse around it). Queries
    with ``visible = 0`` (hidden, or no position) read zeros.

    Args:
        dim: output width; size: grid samples per side; radii: grid half-widths; hidden: MLP width.
    """

    def __init__(self, *, dim: int, size: int = 9, radii: tuple[float, ...] = (0.08, 0.3), hidden: int = 128) -> None:
        super().__init__()
        self.radii = tuple(float(r) for r in radii)
        c = torch.linspace(-1.0, 1.0, size)
        yy, xx = torch.meshgrid(c, c, indexing="ij")
        self.register_buffer("offsets", torch.stack([xx, yy], -1).reshape(-1, 2), persistent=False)  # (R², 2)
        self.mlp = nn.Sequential(
            nn.Linear(3 * size * size * len(self.radii), hidden), nn.GELU(), nn.Linear(hidden, dim)
        )

    def pyramid(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """image (B, 3, H, W) → one copy per radius, average-pooled to that grid's spacing, centred on 0.

        A decoder reads the same prompt at every step: it pools once and passes the result to `sample`.
        """
        size = math.isqrt(self.offsets.shape[0])
        out = []
        for r in self.radii:
            pool = max(1, int(r * image.shape[-1] / max(size - 1, 1)))  # grid spacing in pixels
            out.append((F.avg_pool2d(image, pool) if pool > 1 else image) - 0.5)
        return tuple(out)

    def sample(
        self, image: torch.Tensor, pos: torch.Tensor, pyramid: tuple[torch.Tensor, ...] | None = None
    ) -> torch.Tensor:
        """image (B, 3, H, W) in [0, 1], pos (B, N, 3) → (B, N, 3·R²·len(radii)) centred pixels (0 if not visible)."""
        B, N = pos.shape[:2]
        reads = []
        for r, img in zip(self.radii, pyramid if pyramid is not None else self.pyramid(image), strict=True):
            grid = pos[..., None, :2].to(image.dtype) + r * self.offsets.to(image.dtype)  # (B, N, R², 2)
            px = F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
            reads.append(px.permute(0, 2, 1, 3).reshape(B, N, -1))  # (B, N, 3R²)
        return torch.cat(reads, -1) * pos[..., 2:3].to(image.dtype)

    def forward(
        self, image: torch.Tensor, pos: torch.Tensor, pyramid: tuple[torch.Tensor, ...] | None = None
    ) -> torch.Tensor:
        return self.mlp(self.sample(image, pos, pyramid)) * pos[..., 2:3].to(image.dtype)  # (B, N, dim)


class GatedAdapter(nn.Module):
    """The paper's block: ``H + tanh(α)·CrossAttn(LN(H), Z, Z)`` then ``+ tanh(β)·FFN(·)``, α = β = 0 at init.

    Args:
        dim: width of the hidden states; context_dim: width of the prompt tokens (default ``dim``);
        heads: attention heads; ff_mult: feed-forward expansion.
    """

    def __init__(self, *, dim: int, context_dim: int | None = None, heads: int = 4, ff_mult: int = 2) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.attn = Attention(dim=dim, heads=heads, context_dim=context_dim)
        self.ff = FeedForward(dim=dim, mult=ff_mult)
        self.alpha = nn.Parameter(torch.zeros(1))
        self.beta = nn.Parameter(torch.zeros(1))

    def forward(
        self, h: torch.Tensor, z: torch.Tensor, *, kv: tuple[torch.Tensor, torch.Tensor] | None = None
    ) -> torch.Tensor:
        """h (B, N, dim) hidden states, z (B, K, context_dim) prompt tokens → (B, N, dim).

        ``kv`` is ``self.attn.context_kv(z)`` when the caller reuses it over many calls (token-by-token decoding).
        """
        return self.gated(h, self.attn(self.norm(h), z, kv=kv))

    def gated(self, h: torch.Tensor, read: torch.Tensor) -> torch.Tensor:
        """The two gated residuals around what the cross-attention ``read`` (B, N, dim) returned."""
        h = h + self.alpha.tanh() * read
        return h + self.beta.tanh() * self.ff(h)


class SpatialAdapter(GatedAdapter):
    """A `GatedAdapter` whose query knows where it is in the prompt view (deviation; module docstring).

    The normalized query gets the Fourier encoding of its ``(u, v, visible)`` and a per-head locality prior
    towards the tokens near it (`SpatialQuery`). With ``local=True`` the caller may also pass ``local``
    (B, N, dim), an `ImageRead` of the prompt around each query: it is added to the query and, projected, to
    the attention's output. Everything stays under the α gate, so a fresh adapter is still the identity.

    Args:
        dim, context_dim, heads, ff_mult: as `GatedAdapter`; pos_freqs: Fourier octaves of the positions;
        pos_dim: columns of a position row (`POS_DIM`, or `PIXEL_POS_DIM` with the colour under the point);
        local: build the projection of an image read.
    """

    def __init__(
        self, *, dim: int, context_dim: int | None = None, heads: int = 4, ff_mult: int = 2, pos_freqs: int = 4,
        pos_dim: int = POS_DIM, local: bool = False,
    ) -> None:  # fmt: skip
        super().__init__(dim=dim, context_dim=context_dim, heads=heads, ff_mult=ff_mult)
        self.spatial = SpatialQuery(dim=dim, heads=heads, pos_freqs=pos_freqs, pos_dim=pos_dim)
        self.local_out = nn.Linear(dim, dim) if local else None

    def forward(
        self,
        h: torch.Tensor,
        z: torch.Tensor,
        *,
        kv: tuple[torch.Tensor, torch.Tensor] | None = None,
        pos: torch.Tensor | None = None,
        token_pos: torch.Tensor | None = None,
        local: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """As `GatedAdapter.forward`, plus ``pos`` (B, N, pos_dim) of the queries, ``token_pos`` (K, 2) of the
        tokens (without both it attends by content alone) and ``local`` (B, N, dim) for a ``local`` adapter."""
        q, bias = self.spatial.query(self.norm(h), pos, token_pos)
        reads = local is not None and self.local_out is not None
        if reads:
            q = q + local
        att = self.attn(q, z, bias=bias, kv=kv)
        if reads:
            att = att + self.local_out(local)
        return self.gated(h, att)
