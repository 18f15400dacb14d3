"""Rigidity-conditioned skinning predictor (paper §3.2, Symmetric Feature Injection).

``Z_skin = R_skin(E_vis(I_skin))`` is injected into the frozen `SkinningBackbone` by four
independently parameterized gated adapters: ``G_P^pre``, ``G_J^pre`` before JPCA and ``G_P^post``,
``G_J^post`` after it. Variants (paper ablations): ``full`` (all four), ``no_point`` (joint adapters
only), ``no_joint`` (point adapters only) and ``explicit`` (the prompt only rescales γ per point,
through a small head whose multiplier is exactly 1 at init). With ``prompt_tokens=None`` the output
is exactly the backbone's; fresh adapters (zero gates) give the same output as well.

`E_vis` is not part of this module: it takes the visual tokens ``E_vis(I_skin)`` (B, M, vis_dim).

Two deviations ship (why, and what they measured: docs/DEVIATIONS.md). ``spatial``: the resampler keeps
image positions and every adapter query (and the explicit γ head) gets its own ``(u, v, visible)`` in the
prompt view (`viprig.prompts.positions.prompt_positions`). ``pixel_read`` (with ``spatial``): each position
row also carries the prompt's colour at the point, so the paint at a point reaches it directly.
`SkinningPredictor.prepare` makes those rows from a mesh, skeleton and painting. Level matching, which
learns nothing, runs after the network in `predict_weights` when it is given the painted levels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from ..errors import RigError
from ..prompts.positions import prompt_positions, with_pixels
from .adapters import PIXEL_POS_DIM, POS_DIM, GatedAdapter, PerceiverResampler, SpatialAdapter, SpatialQuery
from .layers import Attention
from .level_match import LEVEL_BANDS, match_levels
from .skinning_backbone import Injection, SkinningBackbone, SkinningBackboneConfig
from .skinning_layers import Spread, joint_hops, joint_inputs

VARIANTS = ("full", "no_point", "no_joint", "explicit")
# adapters each variant builds (the paper's "w/o point" drops the point-side adapters, and so on)
_VARIANT_ADAPTERS = {
    "full": ("pre_point", "pre_joint", "post_point", "post_joint"),
    "no_point": ("pre_joint", "post_joint"),
    "no_joint": ("pre_point", "post_point"),
    "explicit": (),
}
LOG_GAMMA_LIMIT = 3.0  # the explicit head can scale γ by e^±3 at most
PROPAGATE_K = 3  # subsample vertices each vertex of a dense mesh blends (`propagation`)


@dataclass
class SkinningPredictorConfig:
    """Backbone sizes plus the prompt path (architecture only).

    Attributes:
        backbone: `SkinningBackboneConfig` (includes the shape encoder).
        variant: one of ``full``, ``no_point``, ``no_joint``, ``explicit`` (the paper's ablation).
        vis_dim: width of the `E_vis` tokens.
        prompt_dim: width of the resampled prompt tokens ``Z_skin``.
        num_queries: K, number of resampled tokens.
        resampler_depth: Perceiver Resampler layers.
        heads: heads of the resampler and adapters.
        adapter_ff_mult: FFN expansion inside each adapter.
        gamma_hidden: hidden width of the explicit variant's γ head.
        spatial: give the resampler and every adapter query image positions (module docstring); False
            is the paper's version.
        pos_freqs: Fourier octaves of the position encodings (spatial only).
        pixel_read: position rows also carry the prompt's colour at the point (module docstring; spatial only).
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

    # Written by earlier versions: level matching is now a pipeline option (`viprig.pipeline.PipelineConfig`),
    # and local γ / map read were measured and not shipped (docs/DEVIATIONS.md).
    RETIRED: ClassVar[dict[str, object]] = {
        "level_match": None, "level_bands": None, "local_gamma": False, "map_read": False, "read_size": None,
        "read_radii": None,
    }  # fmt: skip

    @property
    def pos_dim(self) -> int:
        """Columns of the position rows the model reads: 3, or 6 with ``pixel_read``."""
        return PIXEL_POS_DIM if self.pixel_read else POS_DIM


class GammaHead(nn.Module):
    """Explicit variant: per-point multiplier of γ from point features and the prompt tokens.

    ``mult = exp(clamp(MLP([h, CrossAttn(h, Z)]), ±3))`` with the last layer zero-initialized, so
    the multiplier is exactly 1 at init.
    """

    def __init__(
        self, *, dim: int, prompt_dim: int, hidden: int, heads: int, spatial: bool = False, pos_freqs: int = 4,
        pos_dim: int = POS_DIM,
    ) -> None:  # fmt: skip
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.attn = Attention(dim=dim, heads=heads, context_dim=prompt_dim)
        self.mlp = nn.Sequential(nn.Linear(2 * dim, hidden), nn.GELU(), nn.Linear(hidden, 1))
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)
        self.spatial = SpatialQuery(dim=dim, heads=heads, pos_freqs=pos_freqs, pos_dim=pos_dim) if spatial else None

    def forward(
        self, h: torch.Tensor, z: torch.Tensor, pos: torch.Tensor | None = None, token_pos: torch.Tensor | None = None
    ) -> torch.Tensor:  # (B, n, D), (B, K, P), (B, n, pos_dim), (K, 2) -> (B, n)
        hn, bias = self.norm(h), None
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
            raise RigError(f"Unknown skinning variant {cfg.variant!r}; choose one of {VARIANTS}.")
        if cfg.pixel_read and not cfg.spatial:
            raise RigError("pixel_read needs spatial=True (the colour rides on the position rows)")
        self.config = cfg
        d = cfg.backbone.dim
        self.backbone = SkinningBackbone(cfg.backbone)
        self.resampler = PerceiverResampler(
            dim=cfg.prompt_dim, media_dim=cfg.vis_dim, num_queries=cfg.num_queries, depth=cfg.resampler_depth,
            heads=cfg.heads, spatial=cfg.spatial, pos_freqs=cfg.pos_freqs,
        )  # fmt: skip
        block = {"dim": d, "context_dim": cfg.prompt_dim, "heads": cfg.heads, "ff_mult": cfg.adapter_ff_mult}
        where = {"pos_freqs": cfg.pos_freqs, "pos_dim": cfg.pos_dim}  # the query positions
        self.adapters = nn.ModuleDict(
            {
                name: SpatialAdapter(**block, **where) if cfg.spatial else GatedAdapter(**block)
                for name in _VARIANT_ADAPTERS[cfg.variant]
            }
        )
        self.gamma_head = (
            GammaHead(
                dim=d, prompt_dim=cfg.prompt_dim, hidden=cfg.gamma_hidden, heads=cfg.heads, spatial=cfg.spatial, **where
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

    def injection(self, prompt_tokens: torch.Tensor | None) -> Injection | None:
        """Bind the resampled prompt to the adapters.

        Args:
            prompt_tokens: (B, M, vis_dim) `E_vis` tokens of the rigidity prompt, or None.

        Returns:
            An `Injection` for `SkinningBackbone.match`, or None (plain backbone) for no prompt.
        """
        if prompt_tokens is None:
            return None
        z = self.resampler(prompt_tokens)  # (B, K, prompt_dim)
        zp = self.resampler.token_positions()  # (K, 2) or None
        if self.config.spatial:
            fns = {n: (lambda h, pos, a=a: a(h, z, pos=pos, token_pos=zp)) for n, a in self.adapters.items()}
        else:
            fns = {n: (lambda h, pos, a=a: a(h, z)) for n, a in self.adapters.items()}
        gamma = None if self.gamma_head is None else (lambda h, pos: self.gamma_head(h, z, pos, zp))
        return Injection(gamma=gamma, **fns)

    def prepare(self, mesh, skeleton, paint, buffers) -> tuple[np.ndarray, np.ndarray] | None:
        """The position rows this model reads for a painting: None, or ``(vertex rows, joint rows)``.

        Args:
            mesh: the trimesh; skeleton: a `viprig.Skeleton`;
            paint: the `viprig.prompts.RigidityPaint` (its view and its image at ``view.size``);
            buffers: the `viprig.render.RenderBuffers` of ``paint.view``.

        Returns:
            None for a model without ``spatial``; else (V, pos_dim) and (J, pos_dim) rows for `predict_weights`.
        """
        if not self.config.spatial:
            return None
        positions = prompt_positions(mesh, skeleton, paint.view, buffers)  # each point's place in the view
        if self.config.pixel_read:
            positions = tuple(with_pixels(p, paint.image) for p in positions)  # and the paint right there
        return positions

    def match(
        self, f_p: torch.Tensor, f_j: torch.Tensor, mask: torch.Tensor, prompt_tokens: torch.Tensor | None = None,
        **stream,
    ) -> torch.Tensor:  # fmt: skip
        """From cached stream features (the adapter-training path): `SkinningBackbone.match` with the prompt.

        ``stream`` are its keywords (``f_ctx``, ``chunk``, ``log``, ``point_pos``, ``context_pos``, ``joint_pos``,
        and ``prior`` for a backbone with the geometric prior).
        """
        return self.backbone.match(f_p, f_j, mask, inject=self.injection(prompt_tokens), **stream)

    def forward(
        self,
        points: torch.Tensor,
        joints: torch.Tensor,
        hops: torch.Tensor,
        mask: torch.Tensor,
        latents: torch.Tensor,
        prompt_tokens: torch.Tensor | None = None,
        **stream,
    ) -> torch.Tensor:
        """Skinning weights, conditioned on the rigidity prompt when given.

        Args:
            points, joints, hops, mask, latents: as `SkinningBackbone.forward`.
            prompt_tokens: (B, M, vis_dim) `E_vis` tokens, or None for the plain backbone.
            **stream: `SkinningBackbone.forward`'s keywords (``context`` or ``context_index``, ``chunk``, ``log``,
                and the ``point_pos`` / ``context_pos`` / ``joint_pos`` rows from `prepare`, which a ``spatial``
                model reads; without them it attends by content alone; ``prior`` (B, N, J) distances for a
                backbone with ``config.prior``).

        Returns:
            (B, N, J) weights (or log-weights).
        """
        return self.backbone(points, joints, hops, mask, latents, inject=self.injection(prompt_tokens), **stream)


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
    propagate: bool = True,
    prune: float = 0.0,
    positions: tuple[np.ndarray, np.ndarray] | None = None,
    levels: np.ndarray | None = None,
    level_bands: tuple[tuple[float, float], ...] = LEVEL_BANDS,
    prior: np.ndarray | None = None,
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
        propagate: above ``max_context`` vertices the network runs at that subsample only and every vertex
            blends the features of its nearest subsample vertices (`Spread`, `propagation`); the head, with each
            vertex's own prior and paint, still runs per vertex. False = the network runs at every vertex.
        prune: zero entries below ``prune · rowmax`` and renormalize (0 = raw softmax).
        positions: ``(vertex rows (V, pos_dim), joint rows (J, pos_dim))`` from `SkinningPredictor.prepare`
            for the view the prompt was painted in (a ``spatial`` model needs them to tell which paint is whose).
        levels: (V,) painted rigidity level of each vertex (-1 none; hidden vertices already given theirs by
            `spread_levels`): when given, level matching puts each vertex's entropy in its level's band of
            ``level_bands`` after ``prune`` (`viprig.models.level_match`; nothing learned).
        prior: (V, J) `viprig.baselines.skinning_prior` distances of the vertices (of the backbone's
            ``config.prior_kind``), for a backbone with ``config.prior`` (required there, refused elsewhere); or a
            zero-argument callable returning them, called once the network's point features are ready.

    Returns:
        (V, J) float32 weights, rows summing to 1.

    Raises:
        RigError: for a prompt without a `SkinningPredictor`, or positions / levels / prior of the wrong size, or
            a prior given to (or missing for) a backbone without (with) ``config.prior``.
    """
    if prompt_tokens is not None and not isinstance(model, SkinningPredictor):
        raise RigError("prompt_tokens need a SkinningPredictor; a bare SkinningBackbone takes no prompt")
    param = next(model.parameters())
    dev, dt = param.device, param.dtype
    pts = torch.from_numpy(np.concatenate([vertices, normals], 1).astype(np.float32))[None].to(dev, dt)
    lat = shape_latents if shape_latents.dim() == 3 else shape_latents[None]
    lat = lat.to(dev, dt)
    joints, hops, mask = skeleton_tensors(skeleton, dev)
    ctx_index = context_pos = p_pos = j_pos = None
    if positions is not None:
        p_pos = torch.as_tensor(np.asarray(positions[0], np.float32))[None].to(dev, dt)
        j_pos = torch.as_tensor(np.asarray(positions[1], np.float32))[None].to(dev, dt)
        if p_pos.shape[1] != pts.shape[1] or j_pos.shape[1] != joints.shape[1]:
            raise RigError(f"positions cover {p_pos.shape[1]} vertices and {j_pos.shape[1]} joints; expected "
                           f"{pts.shape[1]} and {joints.shape[1]}")  # fmt: skip
    V = pts.shape[1]
    query, spread = pts, None
    if V > max_context:
        sub = np.sort(np.random.default_rng(0).choice(V, max_context, replace=False))
        if propagate:  # the joints attend to the query rows, here the same subsample
            index, weight = propagation(vertices, sub)
            spread = Spread(index=torch.from_numpy(index).to(dev), weight=torch.from_numpy(weight).to(dev, dt),
                            pos=p_pos)  # fmt: skip
            query, p_pos = pts[:, sub], None if p_pos is None else p_pos[:, sub]
        else:
            ctx_index = torch.from_numpy(sub).to(dev)
            context_pos = None if p_pos is None else p_pos[:, ctx_index]
    backbone = model.backbone if isinstance(model, SkinningPredictor) else model
    if (prior is not None) != backbone.config.prior:
        raise RigError("this skinning backbone " + ("needs the geometric prior (prior=)" if backbone.config.prior
                                                    else "has no geometric prior; pass prior=None"))  # fmt: skip

    def prior_rows() -> torch.Tensor:
        d = prior() if callable(prior) else prior
        if np.shape(d) != (V, joints.shape[1]):
            raise RigError(f"prior has shape {np.shape(d)}; expected {(V, joints.shape[1])}")
        return torch.from_numpy(np.array(d, np.float32))[None].to(dev, dt)  # (1, V, J), a copy: the caller may keep it

    d = None if prior is None else (prior_rows if callable(prior) else prior_rows())
    matched = levels is not None
    if matched and len(levels) != V:
        raise RigError(f"level matching needs the painted level of each of the {V} vertices; got {len(levels)}")
    stream = {"context_index": ctx_index, "chunk": chunk, "log": matched, "prior": d, "spread": spread}
    if isinstance(model, SkinningPredictor):
        pt = None if prompt_tokens is None else (prompt_tokens if prompt_tokens.dim() == 3 else prompt_tokens[None])
        w = model(
            query, joints.to(dt), hops, mask, lat, None if pt is None else pt.to(dev, dt), point_pos=p_pos,
            context_pos=context_pos, joint_pos=j_pos, **stream,
        )  # fmt: skip
    else:
        w = model(query, joints.to(dt), hops, mask, lat, **stream)
    w = w[0].float().cpu().numpy()
    log_w, w = (w, np.exp(w)) if matched else (None, w)
    if prune > 0:
        w = np.where(w >= prune * w.max(1, keepdims=True), w, 0.0)
        w = w / w.sum(1, keepdims=True)
    if matched:  # over the joints pruning left (the strongest few where a blend is painted over a single one)
        w = match_levels(w, levels, level_bands, unpruned_log=log_w)
    return w.astype(np.float32)


def propagation(vertices: np.ndarray, sub: np.ndarray, k: int = PROPAGATE_K) -> tuple[np.ndarray, np.ndarray]:
    """Which subsample vertices each vertex blends, and how much (inverse squared distance, PointNet++).

    Args:
        vertices: (V, 3) positions.
        sub: (M,) indices of the subsample.
        k: neighbours per vertex.

    Returns:
        (V, k) int64 rows of the subsample (positions in ``sub``) and (V, k) float32 weights summing to 1; a
        subsample vertex takes its own features alone.
    """
    from scipy.spatial import cKDTree

    dist, index = cKDTree(vertices[sub]).query(vertices, k=k)
    dist, index = dist.reshape(len(vertices), k), index.reshape(len(vertices), k)
    w = 1.0 / (dist**2 + 1e-12)
    w = np.where(dist <= 1e-9, 1e12, w)  # a vertex of the subsample (or its twin) is its own feature
    return index.astype(np.int64), (w / w.sum(1, keepdims=True)).astype(np.float32)
