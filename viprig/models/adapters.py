"""Visual-prompt conditioning: the Perceiver Resampler and the zero-initialized gated adapter (paper §3).

Both follow Flamingo: resampler queries attend to ``cat(media, latents)``; adapters add
``tanh(α)·CrossAttn`` then ``tanh(β)·FFN`` with α = β = 0, so fresh adapters are the identity.

**Spatial correspondence (deviation from the paper, ``spatial=True``; issue #6).** The paper's adapters
read K global tokens and have no way to know which image region belongs to the point or joint that
queries them, so a local repaint changes everything a little and nothing much. With ``spatial=True``:

- the media (patch) tokens get a 2-D Fourier encoding of their image position added before the
  resampler (`prompt_grid` gives the positions; a CLS token gets none);
- each resampler query owns a learnable image position (initialized on a √K×√K grid) and its attention
  to the patch tokens gets the additive prior ``−‖p_query − p_patch‖² / (2σ²)`` (σ learnable), so the
  resampled tokens summarize regions and carry their position;
- an adapter query (a point or a joint) gets the Fourier encoding of its own position in the prompt
  view, ``(u, v, visible)``, added to its normalized state, and, when visible, the prior
  ``−‖p_query − p_token‖² / (2τ_h²)`` towards the tokens near it (τ_h learnable per head, from local to
  nearly global).

The structure (resampler → K tokens → four tanh-gated cross-attention adapters, gates at zero) is
unchanged, and fresh adapters still return their input exactly.

**Image read (``ImageRead``; stage 1's ``sketch_read``).** K resampled tokens of a frozen encoder blur a thin
stroke over a patch. An image read samples the prompt itself on a small grid around each query's
position and embeds those pixels; an adapter built with ``local=True`` adds the embedding to its query
and, through its own projection, to its (gated) output, so each query sees the strokes right around it.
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
    """``H + tanh(α)·CrossAttn(H, Z, Z)`` then ``+ tanh(β)·FFN(·)``, α = β = 0 at init.

    With ``spatial=True`` the query also carries its position in the prompt view (module docstring).

    With ``coverage=True`` the caller may pass ``cover`` (B, N, K) in [0, 1]: how much of each prompt token
    the query's sequence has already covered (the skeleton generator: joints drawn there are already
    generated). It adds ``λ_h · cover`` to the attention logits of head h, and the attention-weighted
    coverage of what the head read, ``Σ_k a_k cover_k``, times a learned vector ``e_h`` to its output,
    so a head can look away from what is done and report whether what it sees is done (λ = e = 0 at init).

    With ``local=True`` the caller may pass ``local`` (B, N, dim), an `ImageRead` of the prompt around each
    query: it is added to the query and, projected, to the attention output (both under the α gate).
    """

    def __init__(
        self, *, dim: int, context_dim: int | None = None, heads: int = 4, ff_mult: int = 2, spatial: bool = False,
        pos_freqs: int = 4, pos_dim: int = POS_DIM, coverage: bool = False, local: bool = False,
    ) -> None:  # fmt: skip
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.attn = Attention(dim=dim, heads=heads, context_dim=context_dim)
        self.ff = FeedForward(dim=dim, mult=ff_mult)
        self.alpha = nn.Parameter(torch.zeros(1))
        self.beta = nn.Parameter(torch.zeros(1))
        self.spatial = SpatialQuery(dim=dim, heads=heads, pos_freqs=pos_freqs, pos_dim=pos_dim) if spatial else None
        self.coverage = coverage
        if coverage:
            self.cover_logit = nn.Parameter(torch.zeros(heads))  # λ_h
            self.cover_value = nn.Parameter(torch.zeros(heads, dim // heads))  # e_h
        self.local_out = nn.Linear(dim, dim) if local else None

    def forward(
        self,
        h: torch.Tensor,
        z: torch.Tensor,
        pos: torch.Tensor | None = None,
        token_pos: torch.Tensor | None = None,
        kv: tuple[torch.Tensor, torch.Tensor] | None = None,
        cover: torch.Tensor | None = None,
        local: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """h (B, N, dim) hidden states, z (B, K, context_dim) prompt tokens → (B, N, dim).

        ``pos`` (B, N, 3) ``(u, v, visible)`` of the queries and ``token_pos`` (K, 2) of the tokens are used
        by a spatial adapter when both are given (otherwise it attends by content alone). ``kv`` is
        ``self.attn.context_kv(z)`` when the caller reuses it over many calls (token-by-token decoding).
        ``cover`` (B, N, K) is read by a ``coverage`` adapter, ``local`` (B, N, dim) by a ``local`` one (class
        docstring).
        """
        q, bias = self.norm(h), None
        if self.spatial is not None:
            q, bias = self.spatial.query(q, pos, token_pos)
        reads = local is not None and self.local_out is not None
        if reads:
            q = q + local
        if cover is not None and self.coverage:
            att = self._covered_attention(q, z, bias, kv, cover)
        else:
            att = self.attn(q, z, bias=bias, kv=kv)
        if reads:
            att = att + self.local_out(local)
        h = h + self.alpha.tanh() * att
        return h + self.beta.tanh() * self.ff(h)

    def _covered_attention(self, q, z, bias, kv, cover: torch.Tensor) -> torch.Tensor:
        a = self.attn
        B, N, D = q.shape
        qh = a.to_q(q).view(B, N, a.heads, -1).transpose(1, 2)  # (B, H, N, d)
        k, v = kv if kv is not None else a.context_kv(z)  # (B, H, K, d)
        c = cover[:, None].to(q.dtype)  # (B, 1, N, K)
        logits = qh @ k.transpose(-1, -2) * qh.shape[-1] ** -0.5 + self.cover_logit[:, None, None] * c
        if bias is not None:
            logits = logits + bias
        w = logits.softmax(-1)  # (B, H, N, K)
        out = w @ v + (w * c).sum(-1, keepdim=True) * self.cover_value[:, None, :]  # (B, H, N, d)
        return a.to_out(out.transpose(1, 2).reshape(B, N, D))
