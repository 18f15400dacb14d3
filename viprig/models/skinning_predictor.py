"""Rigidity-conditioned skinning predictor (paper §3.2, Symmetric Feature Injection).

``Z_skin = R_skin(E_vis(I_skin))`` is injected into the frozen `SkinningBackbone` by four
independently parameterized gated adapters: ``G_P^pre``, ``G_J^pre`` before JPCA and ``G_P^post``,
``G_J^post`` after it. Variants (paper ablations): ``full`` (all four), ``no_point`` (joint adapters
only), ``no_joint`` (point adapters only) and ``explicit`` (the prompt only rescales γ per point,
through a small head whose multiplier is exactly 1 at init). With ``prompt_tokens=None`` the output
is exactly the backbone's; fresh adapters (zero gates) give the same output as well.

`E_vis` is not part of this module: it takes the visual tokens ``E_vis(I_skin)`` (B, M, vis_dim).

**Deviation from the paper (``spatial=True``, issue #6).** The prompt is a painting over one view, and
the paper's adapters have no way to tell which part of it belongs to the point or joint that reads it.
With ``spatial`` the resampler keeps track of image positions, and every adapter query (and the explicit
γ head) gets its own position in the prompt view, ``(u, v, visible)`` from
`viprig.prompts.positions.prompt_positions` (points:
vertex projections, visible when the vertex is a corner of a face seen in some pixel; joints: their
projections with the interior depth rule of `View.project`); see `viprig.models.adapters`. The adapters
are still zero-gated (identity at init) and still the only trainable part besides ``R_skin``. Configs
written before this field existed load with ``spatial=False``, the paper's global version.

**Pixel read (a further deviation, ``pixel_read=True`` with ``spatial``).** The frozen `E_vis` spreads a
local repaint over every patch token (about a third of the in-patch change reaches the others), so a
local edit cannot stay local through the tokens alone. With ``pixel_read`` each query's position row
also carries the prompt's colour at its own pixel, ``(u, v, visible, r, g, b)``
(`viprig.prompts.positions.with_pixels`; black for hidden points), embedded with its position. The
painting at a point thus reaches that point directly, through the same zero-gated adapters.

**Local γ (``local_gamma=True``, explicit + pixel read only).** The explicit γ head reads only the point's
own position row, not the prompt tokens, and no resampler is built. A point's multiplier then depends on
its backbone features and the paint under it and nothing else, so a repaint changes the weights of the
points under it and leaves every other point exactly as it was (edit locality by construction; hidden
points read no paint and keep one learned multiplier).

**Map read (``map_read=True``, explicit with spatial).** How blended a point should be depends on more than
its own colour: how far it sits from the edge of its band. With ``map_read`` the γ head also embeds the
painted map around the point (`viprig.models.adapters.ImageRead`, a small two-scale grid), so the model
takes the prompt image itself next to its tokens (``prompt_image``). A repaint then reaches the points
within the read's radius of it, and no others.

**Level matching (``level_match=True``, any variant).** After the network, each painted point whose weights
are more or less blended than its painted level gets its own temperature that puts it in the level's band
(`viprig.models.level_match`; hidden points take the level of the nearest visible one). It learns nothing
and keeps every point's strongest joint; `predict_weights` applies it when given the painted levels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from .adapters import PIXEL_POS_DIM, POS_DIM, GatedAdapter, ImageRead, PerceiverResampler, SpatialQuery
from .layers import Attention, FourierEmbed
from .level_match import LEVEL_BANDS, match_levels
from .skinning_backbone import Injection, SkinningBackbone, SkinningBackboneConfig, joint_hops, joint_inputs

VARIANTS = ("full", "no_point", "no_joint", "explicit")
# adapters each variant builds (the paper's "w/o point" drops the point-side adapters, and so on)
_VARIANT_ADAPTERS = {
    "full": ("pre_point", "pre_joint", "post_point", "post_joint"),
    "no_point": ("pre_joint", "post_joint"),
    "no_joint": ("pre_point", "post_point"),
    "explicit": (),
}
LOG_GAMMA_LIMIT = 3.0  # the explicit head can scale γ by e^±3 at most


@dataclass
class SkinningPredictorConfig:
    """Backbone sizes plus the prompt path.

    Attributes:
        backbone: `SkinningBackboneConfig` (includes the shape encoder).
        variant: one of ``full``, ``no_point``, ``no_joint``, ``explicit``.
        vis_dim: width of the `E_vis` tokens.
        prompt_dim: width of the resampled prompt tokens ``Z_skin``.
        num_queries: K, number of resampled tokens.
        resampler_depth: Perceiver Resampler layers.
        heads: heads of the resampler and adapters.
        adapter_ff_mult: FFN expansion inside each adapter.
        gamma_hidden: hidden width of the explicit variant's γ head.
        spatial: give the resampler and every adapter query image positions (module docstring); False
            is the paper's version (and what configs without this field load as).
        pos_freqs: Fourier octaves of the position encodings (spatial only).
        pixel_read: position rows also carry the prompt's colour at the point (module docstring; spatial only).
        local_gamma: the explicit γ head reads only each point's own position row, not the prompt tokens
            (module docstring; explicit with pixel_read only).
        map_read: the explicit γ head also reads the painted map around each point (module docstring;
            explicit with spatial only): ``read_size`` samples per side at each half-width of ``read_radii``.
        level_match: put each painted point's entropy in its level's band after the network (module docstring).
        level_bands: the ``(low, high)`` normalized-entropy band of each level, rigid to flexible.
    """

    backbone: SkinningBackboneConfig = field(default_factory=SkinningBackboneConfig)
    variant: str = "full"
    vis_dim: int = 128
    prompt_dim: int = 128
    num_queries: int = 32
    resampler_depth: int = 2
    heads: int = 4
    adapter_ff_mult: int = 2
    gamma_hidden: int = 64
    spatial: bool = False
    pos_freqs: int = 4
    pixel_read: bool = False
    local_gamma: bool = False
    map_read: bool = False
    read_size: int = 9
    read_radii: tuple[float, ...] = (0.04, 0.12)
    level_match: bool = False
    level_bands: tuple[tuple[float, float], ...] = LEVEL_BANDS

    @property
    def pos_dim(self) -> int:
        """Columns of the position rows the model reads: 3, or 6 with ``pixel_read``."""
        return PIXEL_POS_DIM if self.pixel_read else POS_DIM


class GammaHead(nn.Module):
    """Explicit variant: per-point multiplier of γ from point features and the prompt tokens.

    ``mult = exp(clamp(MLP([h, CrossAttn(h, Z)]), ±3))`` with the last layer zero-initialized, so
    the multiplier is exactly 1 at init. With ``local=True`` it is ``exp(clamp(MLP(h + embed(pos)), ±3))``:
    no prompt tokens, only the point's own position row (and the colour under it).
    """

    def __init__(
        self, *, dim: int, prompt_dim: int, hidden: int, heads: int, spatial: bool = False, pos_freqs: int = 4,
        pos_dim: int = POS_DIM, local: bool = False, read: ImageRead | None = None,
    ) -> None:  # fmt: skip
        super().__init__()
        self.read = read
        self.norm = nn.LayerNorm(dim)
        self.attn = None if local else Attention(dim=dim, heads=heads, context_dim=prompt_dim)
        width = dim if local else 2 * dim
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, 1))
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)
        # a local head embeds its row directly: it has no attention for SpatialQuery's locality prior to shape
        self.embed = FourierEmbed(in_dim=pos_dim, dim=dim, num_freqs=pos_freqs) if local else None
        self.spatial = (
            SpatialQuery(dim=dim, heads=heads, pos_freqs=pos_freqs, pos_dim=pos_dim) if spatial and not local else None
        )

    def forward(
        self,
        h: torch.Tensor,
        z: torch.Tensor | None,
        pos: torch.Tensor | None = None,
        token_pos: torch.Tensor | None = None,
        image: torch.Tensor | None = None,
    ) -> torch.Tensor:  # (B, n, D), (B, K, P) or None, (B, n, pos_dim), (K, 2), (B, 3, H, W) -> (B, n)
        hn, bias = self.norm(h), None
        if self.read is not None and image is not None and pos is not None:
            hn = hn + self.read(image, pos[..., :3])
        if self.attn is None:
            x = hn if pos is None else hn + self.embed(pos.to(hn.dtype))
        else:
            if self.spatial is not None:
                hn, bias = self.spatial.query(hn, pos, token_pos)
            x = torch.cat([hn, self.attn(hn, z, bias=bias)], dim=-1)
        return self.mlp(x).squeeze(-1).clamp(-LOG_GAMMA_LIMIT, LOG_GAMMA_LIMIT).exp()


class SkinningPredictor(nn.Module):
    """`SkinningBackbone` + ``R_skin`` + the variant's adapters.

    Args:
        config: `SkinningPredictorConfig`.
    """

    kind = "skinning-predictor"
    config_class = SkinningPredictorConfig

    def __init__(self, config: SkinningPredictorConfig) -> None:
        super().__init__()
        cfg = config
        if cfg.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}; got {cfg.variant!r}")
        if cfg.pixel_read and not cfg.spatial:
            raise ValueError("pixel_read needs spatial=True (the colour rides on the position rows)")
        if cfg.local_gamma and not (cfg.variant == "explicit" and cfg.pixel_read):
            raise ValueError("local_gamma needs variant='explicit' and pixel_read=True (it reads only the pixel)")
        if cfg.map_read and not (cfg.variant == "explicit" and cfg.spatial):
            raise ValueError("map_read needs variant='explicit' and spatial=True (the γ head reads at each point)")
        self.config = cfg
        d = cfg.backbone.dim
        self.backbone = SkinningBackbone(cfg.backbone)
        self.resampler = None if cfg.local_gamma else PerceiverResampler(
            dim=cfg.prompt_dim, media_dim=cfg.vis_dim, num_queries=cfg.num_queries, depth=cfg.resampler_depth,
            heads=cfg.heads, spatial=cfg.spatial, pos_freqs=cfg.pos_freqs,
        )  # fmt: skip
        where = {"spatial": cfg.spatial, "pos_freqs": cfg.pos_freqs, "pos_dim": cfg.pos_dim}  # the query positions
        self.adapters = nn.ModuleDict(
            {
                name: GatedAdapter(
                    dim=d, context_dim=cfg.prompt_dim, heads=cfg.heads, ff_mult=cfg.adapter_ff_mult, **where
                )
                for name in _VARIANT_ADAPTERS[cfg.variant]
            }
        )
        self.gamma_head = (
            GammaHead(
                dim=d,
                prompt_dim=cfg.prompt_dim,
                hidden=cfg.gamma_hidden,
                heads=cfg.heads,
                local=cfg.local_gamma,
                read=ImageRead(dim=d, size=cfg.read_size, radii=tuple(cfg.read_radii), hidden=d)
                if cfg.map_read
                else None,
                **where,
            )
            if cfg.variant == "explicit"
            else None
        )

    def freeze_backbone(self) -> None:
        """Freeze the backbone (shape encoder and γ included): only ``R_skin`` and the adapters train."""
        self.backbone.requires_grad_(False)
        self.backbone.eval()

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def injection(
        self, prompt_tokens: torch.Tensor | None, prompt_image: torch.Tensor | None = None
    ) -> Injection | None:
        """Bind the resampled prompt to the adapters.

        Args:
            prompt_tokens: (B, M, vis_dim) `E_vis` tokens of the rigidity prompt, or None.
            prompt_image: (B, 3, H, W) the prompt itself in [0, 1], read by a ``map_read`` model.

        Returns:
            An `Injection` for `SkinningBackbone.match`, or None (plain backbone) for no prompt.
        """
        if prompt_tokens is None:
            return None
        z = zp = None  # a local γ head reads no tokens: the prompt reaches it through the position rows
        if self.resampler is not None:
            z = self.resampler(prompt_tokens)  # (B, K, prompt_dim)
            zp = self.resampler.token_positions()  # (K, 2) or None
        fns = {name: (lambda h, pos, a=a: a(h, z, pos, zp)) for name, a in self.adapters.items()}
        gamma = None if self.gamma_head is None else (lambda h, pos: self.gamma_head(h, z, pos, zp, prompt_image))
        return Injection(gamma=gamma, **fns)

    def match(
        self,
        f_p: torch.Tensor,
        f_j: torch.Tensor,
        mask: torch.Tensor,
        prompt_tokens: torch.Tensor | None = None,
        *,
        f_ctx: torch.Tensor | None = None,
        chunk: int | None = None,
        log: bool = False,
        point_pos: torch.Tensor | None = None,
        ctx_pos: torch.Tensor | None = None,
        joint_pos: torch.Tensor | None = None,
        prompt_image: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """From cached stream features (the adapter-training path); see `SkinningBackbone.match`."""
        return self.backbone.match(
            f_p, f_j, mask, f_ctx=f_ctx, inject=self.injection(prompt_tokens, prompt_image), chunk=chunk, log=log,
            point_pos=point_pos, ctx_pos=ctx_pos, joint_pos=joint_pos,
        )  # fmt: skip

    def forward(
        self,
        points: torch.Tensor,
        joints: torch.Tensor,
        hops: torch.Tensor,
        mask: torch.Tensor,
        latents: torch.Tensor,
        prompt_tokens: torch.Tensor | None = None,
        *,
        context: torch.Tensor | None = None,
        chunk: int | None = None,
        log: bool = False,
        point_pos: torch.Tensor | None = None,
        context_pos: torch.Tensor | None = None,
        joint_pos: torch.Tensor | None = None,
        prompt_image: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Skinning weights, conditioned on the rigidity prompt when given.

        Args:
            points: (B, N, 6) query points; joints (B, J, 9); hops (B, J, J); mask (B, J) bool.
            latents: (B, L, Ds) shape latents (from `backbone.encode_shape`).
            prompt_tokens: (B, M, vis_dim) `E_vis` tokens, or None for the plain backbone.
            context: (B, Nc, 6) points the joints attend to (None = the query points).
            chunk: points per chunk; log: return log-weights.
            point_pos, context_pos, joint_pos: (B, n, 3) ``(u, v, visible)`` of the points, context points
                and joints in the prompt view (`prompt_positions`); used by a ``spatial`` model, which
                falls back to content-only attention without them.
            prompt_image: (B, 3, H, W) the prompt in [0, 1], read by a ``map_read`` model.

        Returns:
            (B, N, J) weights (or log-weights).
        """
        return self.backbone(
            points, joints, hops, mask, latents, context=context, inject=self.injection(prompt_tokens, prompt_image),
            chunk=chunk,
            log=log, point_pos=point_pos, context_pos=context_pos, joint_pos=joint_pos,
        )  # fmt: skip


def skeleton_tensors(skeleton, device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Batch-of-one joint inputs for a `viprig.Skeleton`: joints (1, J, 9), hops (1, J, J), mask (1, J)."""
    j = torch.from_numpy(joint_inputs(skeleton))[None].to(device)
    h = torch.from_numpy(joint_hops(skeleton))[None].to(device)
    return j, h, torch.ones(1, j.shape[1], dtype=torch.bool, device=device)


@torch.no_grad()
def predict_weights(
    model: SkinningPredictor | SkinningBackbone,
    vertices: np.ndarray,
    normals: np.ndarray,
    skeleton,
    shape_latents: torch.Tensor,
    prompt_tokens: torch.Tensor | None = None,
    chunk: int = 8192,
    *,
    max_context: int = 8192,
    prune: float = 0.0,
    positions: tuple[np.ndarray, np.ndarray] | None = None,
    prompt_image: torch.Tensor | None = None,
    levels: np.ndarray | None = None,
) -> np.ndarray:
    """Per-vertex skinning weights of one mesh, in bounded memory.

    Args:
        model: a `SkinningPredictor` (with or without prompt) or a bare `SkinningBackbone`.
        vertices: (V, 3) model-frame vertex positions; normals: (V, 3) unit vertex normals.
        skeleton: `viprig.Skeleton` in the same frame.
        shape_latents: (L, Ds) or (1, L, Ds) shape latents of the mesh.
        prompt_tokens: (M, vis_dim) or (1, M, vis_dim) `E_vis` tokens of the rigidity prompt, or None.
        chunk: vertices per chunk.
        max_context: joints attend to all vertices when V ≤ max_context, else to a fixed
            (seeded, evenly drawn) subsample of that many vertices, so joint features do not depend
            on vertex density or count.
        prune: zero entries below ``prune · rowmax`` and renormalize (0 = raw softmax).
        positions: ``(vertex_pos (V, 3), joint_pos (J, 3))`` from `prompt_positions` for the view the
            prompt was drawn in (a ``spatial`` model needs them to tell which paint is whose); 6 columns
            for a ``pixel_read`` model (`with_pixels`).
        prompt_image: (1, 3, H, W) the prompt in [0, 1], for a ``map_read`` model.
        levels: (V,) painted rigidity level of each vertex (-1 none; hidden vertices already given theirs by
            `spread_levels`), which a ``level_match`` model enforces with a prompt, after ``prune``.

    Returns:
        (V, J) float32 weights, rows summing to 1.
    """
    if prompt_tokens is not None and not isinstance(model, SkinningPredictor):
        raise ValueError("prompt_tokens need a SkinningPredictor; a bare SkinningBackbone takes no prompt")
    param = next(model.parameters())
    dev, dt = param.device, param.dtype
    pts = torch.from_numpy(np.concatenate([vertices, normals], 1).astype(np.float32))[None].to(dev, dt)
    lat = shape_latents if shape_latents.dim() == 3 else shape_latents[None]
    lat = lat.to(dev, dt)
    joints, hops, mask = skeleton_tensors(skeleton, dev)
    ctx = ctx_pos = p_pos = j_pos = None
    if positions is not None:
        p_pos = torch.as_tensor(np.asarray(positions[0], np.float32))[None].to(dev, dt)
        j_pos = torch.as_tensor(np.asarray(positions[1], np.float32))[None].to(dev, dt)
        if p_pos.shape[1] != pts.shape[1] or j_pos.shape[1] != joints.shape[1]:
            raise ValueError(f"positions cover {p_pos.shape[1]} vertices and {j_pos.shape[1]} joints; expected "
                             f"{pts.shape[1]} and {joints.shape[1]}")  # fmt: skip
    V = pts.shape[1]
    if V > max_context:
        idx = torch.from_numpy(np.sort(np.random.default_rng(0).choice(V, max_context, replace=False))).to(dev)
        ctx = pts[:, idx]
        ctx_pos = None if p_pos is None else p_pos[:, idx]
    matched = isinstance(model, SkinningPredictor) and model.config.level_match and prompt_tokens is not None
    if matched and (levels is None or len(levels) != V):
        raise ValueError(f"a level_match model needs the painted level of each of the {V} vertices (levels=...)")
    if isinstance(model, SkinningPredictor):
        pt = None if prompt_tokens is None else (prompt_tokens if prompt_tokens.dim() == 3 else prompt_tokens[None])
        w = model(
            pts, joints.to(dt), hops, mask, lat, None if pt is None else pt.to(dev, dt), context=ctx, chunk=chunk,
            point_pos=p_pos, context_pos=ctx_pos, joint_pos=j_pos, log=matched,
            prompt_image=None if prompt_image is None else prompt_image.to(dev, dt),
        )  # fmt: skip
    else:
        w = model(pts, joints.to(dt), hops, mask, lat, context=ctx, chunk=chunk)
    w = w[0].float().cpu().numpy()
    log_w, w = (w, np.exp(w)) if matched else (None, w)
    if prune > 0:
        w = np.where(w >= prune * w.max(1, keepdims=True), w, 0.0)
        w = w / w.sum(1, keepdims=True)
    if matched:  # over the joints pruning left (the strongest few where a blend is painted over a single one)
        w = match_levels(w, levels, model.config.level_bands, unpruned_log=log_w)
    return w.astype(np.float32)
