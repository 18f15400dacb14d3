"""Skinning backbone: Puppeteer's dual-stream point–joint matcher (paper §3.2; Song et al. 2025).

Two streams are encoded independently and then exchange context:

- **point stream**: each query point (a mesh vertex, or a surface sample) is embedded from Fourier
  features of its position plus its normal and attends to the shape latents ``F_G``;
- **joint stream**: each joint is embedded from ``(parent_xyz, joint_xyz, mean_child_offset)`` and
  runs self-attention with a learned graph-hop bias (Puppeteer's topology-aware attention) and
  cross-attention to the shape latents;
- **JPCA** (Joint–Point Cross-Attention): joints attend to the points, then points attend to the
  updated joints;
- **head**: ``w_ij = softmax_j(γ · cos(f_P,i, f_J,j))`` with ``γ = |scale| + 1e-9``; with ``prior=True``
  (issue 19, as UniRig biases its softmax with a voxel-geodesic prior) ``w_ij = softmax_j(γ · cos − s · d_ij)``,
  ``d`` the distances of the prior named by ``prior_kind`` (`viprig.baselines.skinning_prior`: volumetric
  geodesic, or bone heat written as a distance; clamped at ``prior_limit``) and ``s = exp(log_s)`` learnable
  from ``1 / prior_sigma``: at init the bias alone is the "prior alone" baseline's logits, and the network
  learns the residual of what the geometry already says.

Weight convention (glTF/Blender, DESIGN §3): joint j's weight is the influence of j's own
transform, so j owns the bone from j to its children and a leaf owns the tip beyond it. The 6-D
``(parent, joint)`` input alone describes the bone *into* j; the extra mean-child-offset feature
(zero for a leaf) describes the bone(s) j owns, so the convention is learnable from a single token.

Memory: points only read from the shape latents and the joints, so the point stream and the
point→joint attention are exact when computed in chunks. The joint→point attention reads *all*
context points; it is computed with a streaming (online) softmax over chunks of the context set,
which is exact up to float rounding, so memory is O(chunk·(L + J)) per step plus O(N·D) for the
stored point features. The context set defaults to the query points. On a mesh of more vertices than it
attends to, `predict_weights` runs the network at a fixed subsample (the joints read those points, so their
features do not depend on vertex density) and hands the features to every vertex before the head (`Spread`).

The backbone exposes four injection points (`Injection`) used by the rigidity adapters.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from .layers import Block, FourierEmbed
from .shape_encoder import ShapeEncoder, ShapeEncoderConfig
from .skinning_layers import JointLayer, JPCALayer, Spread

JOINT_INPUT_DIM = 9  # parent xyz, joint xyz, mean child offset
POINT_INPUT_DIM = 6  # xyz, normal


@dataclass
class SkinningBackboneConfig:
    """Sizes of the skinning backbone (CPU defaults; every width/depth is a field).

    Attributes:
        shape: the shape encoder whose latents ``F_G`` the streams read (trained jointly, or copied
            from the skeleton backbone and frozen; see `viprig.train.skinning`).
        dim: width of both streams.
        heads: attention heads everywhere.
        point_depth: point→shape blocks in the point stream.
        joint_depth: (hop-biased self-attention + joint→shape) layers in the joint stream.
        jpca_depth: Joint–Point Cross-Attention layers (joint→point then point→joint each).
        point_freqs: Fourier octaves for point positions.
        joint_freqs: Fourier octaves for joint inputs.
        ff_mult: FFN expansion.
        hop_embed_dim: width of the hop-distance embedding before its per-head projection.
        hop_scale_init: initial learnable scale of the hop bias (Puppeteer: 0.1).
        logit_scale_init: initial γ; learnable while pretraining, frozen afterwards.
        prior: add the geometric prior's logit bias ``−s · d`` to the head (module docstring); the caller
            passes ``prior=`` (B, N, J) distances to `SkinningBackbone.forward` / `match`. Off by default
            (the shipped backbone has none).
        prior_sigma: initial ``1 / s`` (AABB-diagonal units; `viprig.baselines.geodesic_prior.SIGMA`, so the
            bias starts as the prior-alone softmax).
        prior_limit: distances are clamped to ``[0, prior_limit]`` (the prior's own ``limit``: beyond it a
            distance only says "far").
        prior_kind: which prior's distances the caller passes (`viprig.baselines.PRIOR_KINDS`: ``"geodesic"``,
            or ``"heat"``, bone heat as a distance); the model only records it, so the caller computes the same.
    """

    shape: ShapeEncoderConfig = field(default_factory=ShapeEncoderConfig)
    dim: int = 128
    heads: int = 4
    point_depth: int = 1
    joint_depth: int = 2
    jpca_depth: int = 1
    point_freqs: int = 6
    joint_freqs: int = 4
    ff_mult: int = 4
    hop_embed_dim: int = 32
    hop_scale_init: float = 0.1
    logit_scale_init: float = 10.0
    prior: bool = False
    prior_sigma: float = 0.003
    prior_limit: float = 0.3
    prior_kind: str = "geodesic"

    def __post_init__(self) -> None:
        if self.prior_kind not in ("geodesic", "heat"):  # `viprig.baselines.PRIOR_KINDS`; models import no baselines
            raise ValueError(f"prior_kind must be 'geodesic' or 'heat'; got {self.prior_kind!r}")


@dataclass
class Injection:
    """Callables applied at the backbone's injection points; None = identity.

    ``pre_point`` / ``pre_joint`` act on the stream outputs before JPCA, ``post_point`` /
    ``post_joint`` on the JPCA outputs before matching (all ``(x (B, n, D), pos) → (B, n, D)``).
    ``gamma`` maps the final point features ``(h (B, n, D), pos)`` to a positive per-point multiplier
    of γ (B, n); with the prior on it multiplies the whole logit ``γ · cos − s · d`` (a per-point
    temperature, so sharpening a point sharpens the prior's part too). ``pos`` is the (B, n, 3) prompt-view
    position ``(u, v, visible)`` of those same rows (sliced with them when chunking), or None when the caller
    gave none. Every callable must act on each point independently, so that chunking stays exact.
    """

    pre_point: Callable[..., torch.Tensor] | None = None
    pre_joint: Callable[..., torch.Tensor] | None = None
    post_point: Callable[..., torch.Tensor] | None = None
    post_joint: Callable[..., torch.Tensor] | None = None
    gamma: Callable[..., torch.Tensor] | None = None


def _apply(fn: Callable[..., torch.Tensor] | None, x: torch.Tensor, pos: torch.Tensor | None) -> torch.Tensor:
    return x if fn is None else fn(x, pos)


def _rows(pos: torch.Tensor | None, sl: slice) -> torch.Tensor | None:
    return None if pos is None else pos[:, sl]


def _chunks(n: int, chunk: int | None) -> Iterator[slice]:
    step = n if not chunk or chunk >= n else chunk
    for s in range(0, n, step):
        yield slice(s, min(n, s + step))


class SkinningBackbone(nn.Module):
    """Puppeteer-style point–joint matcher producing per-point skinning weights.

    Args:
        config: `SkinningBackboneConfig`.
    """

    kind = "skinning-backbone"
    config_class = SkinningBackboneConfig

    def __init__(self, config: SkinningBackboneConfig) -> None:
        super().__init__()
        self.config = cfg = config
        self.shape_encoder = ShapeEncoder(cfg.shape)
        self.point_embed = FourierEmbed(in_dim=3, dim=cfg.dim, num_freqs=cfg.point_freqs)
        self.normal_embed = nn.Linear(3, cfg.dim)
        self.point_layers = nn.ModuleList(
            Block(dim=cfg.dim, heads=cfg.heads, context_dim=cfg.shape.dim, ff_mult=cfg.ff_mult)
            for _ in range(cfg.point_depth)
        )
        self.joint_embed = FourierEmbed(in_dim=JOINT_INPUT_DIM, dim=cfg.dim, num_freqs=cfg.joint_freqs)
        joint = {"dim": cfg.dim, "heads": cfg.heads, "ff_mult": cfg.ff_mult}
        self.joint_layers = nn.ModuleList(
            JointLayer(**joint, shape_dim=cfg.shape.dim, hop_embed_dim=cfg.hop_embed_dim,
                       hop_scale_init=cfg.hop_scale_init)
            for _ in range(cfg.joint_depth)
        )  # fmt: skip
        self.jpca = nn.ModuleList(JPCALayer(**joint) for _ in range(cfg.jpca_depth))
        self.logit_scale = nn.Parameter(torch.tensor(float(cfg.logit_scale_init)))
        if cfg.prior:  # only then: the shipped backbone's weights load strictly
            self.prior_log_scale = nn.Parameter(torch.tensor(math.log(1.0 / cfg.prior_sigma)))

    def encode_shape(self, points: torch.Tensor, *, generator: torch.Generator | None = None) -> torch.Tensor:
        """(B, N, 6) surface samples (xyz + normal) → (B, L, shape.dim) shape latents F_G."""
        return self.shape_encoder(points, generator=generator)

    @property
    def gamma(self) -> torch.Tensor:
        """The matching temperature γ = |scale| + 1e-9 (scalar tensor)."""
        return self.logit_scale.abs() + 1e-9

    @property
    def prior_scale(self) -> torch.Tensor:
        """The prior bias's scale ``s = exp(log_s)`` (scalar tensor; only with ``config.prior``)."""
        return self.prior_log_scale.exp()

    def _check_prior(self, prior: torch.Tensor | None, B: int, N: int, J: int) -> None:
        if self.config.prior and prior is None:
            raise ValueError("this backbone has the geometric prior (config.prior): pass prior= (B, N, J) distances")
        if not self.config.prior and prior is not None:
            raise ValueError("this backbone has no geometric prior (config.prior is False); do not pass prior=")
        if prior is not None and tuple(prior.shape) != (B, N, J):
            raise ValueError(f"prior has shape {tuple(prior.shape)}; expected {(B, N, J)} (points x joints)")

    # --- the two streams -------------------------------------------------------------------------
    def point_stream(self, points: torch.Tensor, latents: torch.Tensor, *, chunk: int | None = None) -> torch.Tensor:
        """Encode query points; exact under chunking since each point only reads the latents.

        Args:
            points: (B, N, 6) xyz + unit normal, model frame [-1, 1].
            latents: (B, L, shape.dim) shape latents.
            chunk: points per chunk (None = all at once).

        Returns:
            (B, N, dim) point features F_P.
        """
        outs = []
        for sl in _chunks(points.shape[1], chunk):
            p = points[:, sl]
            h = self.point_embed(p[..., :3]) + self.normal_embed(p[..., 3:])  # (B, n, D)
            for layer in self.point_layers:
                h = layer(h, latents)
            outs.append(h)
        return torch.cat(outs, dim=1)

    def joint_stream(
        self, joints: torch.Tensor, hops: torch.Tensor, mask: torch.Tensor, latents: torch.Tensor
    ) -> torch.Tensor:
        """Encode joints.

        Args:
            joints: (B, J, 9) from `joint_inputs` (zero rows for padding).
            hops: (B, J, J) long hop distances (any value for padding).
            mask: (B, J) bool, True = real joint.
            latents: (B, L, shape.dim) shape latents.

        Returns:
            (B, J, dim) joint features F_J.
        """
        h = self.joint_embed(joints)
        for layer in self.joint_layers:
            h = layer(h, hops, mask, latents)
        return h

    # --- exchange and matching --------------------------------------------------------------------
    def match(
        self,
        f_p: torch.Tensor,
        f_j: torch.Tensor,
        mask: torch.Tensor,
        *,
        f_ctx: torch.Tensor | None = None,
        inject: Injection | None = None,
        chunk: int | None = None,
        log: bool = False,
        point_pos: torch.Tensor | None = None,
        context_pos: torch.Tensor | None = None,
        joint_pos: torch.Tensor | None = None,
        prior: torch.Tensor | Callable[[], torch.Tensor] | None = None,
        spread: Spread | None = None,
    ) -> torch.Tensor:
        """Injection → JPCA → injection → cosine head (plus the prior's bias), chunked over points.

        Args:
            f_p: (B, N, D) query point features from `point_stream`.
            f_j: (B, J, D) joint features from `joint_stream`.
            mask: (B, J) bool joint mask.
            f_ctx: (B, Nc, D) point features the joints attend to (None = the query points).
            inject: adapter callables at the injection points (None = plain backbone).
            chunk: points per chunk for both the context pass and the query pass (None = one chunk).
            log: return log-weights (for the KL loss) instead of weights.
            point_pos, context_pos, joint_pos: (B, n, 3) prompt-view positions of the query points, the
                context points (None with ``f_ctx=None``: the query points') and the joints, handed
                to the injection callables (the backbone itself ignores them).
            prior: (B, N, J) geometric-prior distances of the output rows (required with ``config.prior``,
                refused without; any value at padded joints), sliced with the points when chunking; or a
                zero-argument callable returning them, called once the point features are ready (so a caller
                can compute the prior while the network runs).
            spread: the query rows' features handed to N output rows (`Spread`); None = the output rows are
                the query rows.

        Returns:
            (B, N, J) weights of the output rows (rows sum to 1 over real joints; 0 at padding), or their logs.

        Raises:
            ValueError: ``prior`` given to a backbone without the prior, missing for one with it, or misshapen.
        """
        n_out = f_p.shape[1] if spread is None else spread.index.shape[0]
        if not callable(prior):  # a wrong prior fails before any work; a callable one when it is called
            self._check_prior(prior, f_p.shape[0], n_out, f_j.shape[1])
        inj = inject or Injection()
        if f_ctx is None:
            f_ctx, context_pos = f_p, point_pos
        f_j = _apply(inj.pre_joint, f_j, joint_pos)
        joint_states: list[torch.Tensor] = []

        def ctx_chunks(upto: int) -> Iterator[torch.Tensor]:
            # points at JPCA stage `upto`: pre-injection then the earlier point→joint steps
            for sl in _chunks(f_ctx.shape[1], chunk):
                h = _apply(inj.pre_point, f_ctx[:, sl], _rows(context_pos, sl))
                for k in range(upto):
                    h = self.jpca[k].points_from_joints(h, joint_states[k], mask)
                yield h

        for k, layer in enumerate(self.jpca):
            f_j = layer.joints_from_points(f_j, ctx_chunks(k))
            joint_states.append(f_j)
        f_j = F.normalize(_apply(inj.post_joint, f_j, joint_pos), dim=-1)  # (B, J, D)

        def query(sl: slice) -> torch.Tensor:  # (B, n, D) final features of query rows sl
            pos = _rows(point_pos, sl)
            h = _apply(inj.pre_point, f_p[:, sl], pos)
            for k, layer in enumerate(self.jpca):
                h = layer.points_from_joints(h, joint_states[k], mask)
            return _apply(inj.post_point, h, pos)

        if spread is None:
            rows, out_pos = query, point_pos
        else:
            h_all = torch.cat([query(sl) for sl in _chunks(f_p.shape[1], chunk)], dim=1)  # (B, M, D)
            rows, out_pos = (lambda sl: spread.rows(h_all, sl)), spread.pos
        if callable(prior):
            prior = prior()
            self._check_prior(prior, f_p.shape[0], n_out, f_j.shape[1])
        outs = []
        neg = torch.finfo(f_p.dtype).min
        for sl in _chunks(n_out, chunk):
            h, pos = rows(sl), _rows(out_pos, sl)
            cos = F.normalize(h, dim=-1) @ f_j.transpose(1, 2)  # (B, n, J)
            mult = None if inj.gamma is None else inj.gamma(h, pos)[..., None]  # (B, n, 1) per-point temperature
            if prior is None:  # today's head, op for op
                logits = (self.gamma if mult is None else self.gamma * mult) * cos
            else:  # the geometric prior's bias −s · d, then the temperature over the whole logit
                logits = self.gamma * cos - self.prior_scale * prior[:, sl].clamp(0.0, self.config.prior_limit)
                logits = logits if mult is None else logits * mult
            logits = logits.masked_fill(~mask[:, None, :], neg)
            outs.append(logits.log_softmax(-1) if log else logits.softmax(-1))
        out = torch.cat(outs, dim=1)
        if log:
            return out.masked_fill(~mask[:, None, :], -torch.inf)
        return out

    def forward(
        self,
        points: torch.Tensor,
        joints: torch.Tensor,
        hops: torch.Tensor,
        mask: torch.Tensor,
        latents: torch.Tensor,
        *,
        context: torch.Tensor | None = None,
        context_index: torch.Tensor | None = None,
        chunk: int | None = None,
        **match,
    ) -> torch.Tensor:
        """Skinning weights for query points.

        Args:
            points: (B, N, 6) query points (xyz + normal).
            joints: (B, J, 9) joint inputs; hops (B, J, J); mask (B, J) bool.
            latents: (B, L, shape.dim) shape latents.
            context: (B, Nc, 6) points the joints attend to (None = the query points).
            context_index: (Nc,) long, instead of ``context``: the joints attend to these query points. The point
                stream treats each point alone, so their features are the query stream's rows, not encoded again.
            chunk: points per chunk (None = one chunk).
            **match: `match`'s other keywords (``inject``, ``log``, ``point_pos`` / ``context_pos`` /
                ``joint_pos``, ``prior``).

        Returns:
            (B, N, J) weights or log-weights.
        """
        f_p = self.point_stream(points, latents, chunk=chunk)
        if context is not None and context_index is not None:
            raise ValueError("pass context or context_index, not both")
        f_ctx = None if context is None else self.point_stream(context, latents, chunk=chunk)
        if context_index is not None:
            f_ctx = f_p[:, context_index]
        f_j = self.joint_stream(joints, hops, mask, latents)
        return self.match(f_p, f_j, mask, f_ctx=f_ctx, chunk=chunk, **match)


def kl_loss(
    log_w: torch.Tensor, q: torch.Tensor, mask: torch.Tensor, point_mask: torch.Tensor | None = None
) -> torch.Tensor:
    """KL(q ‖ w) per point, averaged over points (the paper sums; the mean keeps the scale N-free).

    Args:
        log_w: (B, N, J) predicted log-weights (-inf allowed at padded joints).
        q: (B, N, J) target weights, rows summing to 1 over real joints, 0 at padding.
        mask: (B, J) bool joint mask.
        point_mask: optional (B, N) bool, True = real point (or float per-point weights: a weighted mean).

    Returns:
        Scalar loss.
    """
    valid = (q > 0) & mask[:, None, :]
    # entries with q = 0 contribute nothing; masking first keeps -inf and log(0) out of the graph
    log_q = torch.where(valid, q, torch.ones_like(q)).log()
    lw = torch.where(valid, log_w, torch.zeros_like(log_w))
    per_point = torch.where(valid, q * (log_q - lw), torch.zeros_like(q)).sum(-1)  # (B, N)
    if point_mask is None:
        return per_point.mean()
    pm = point_mask.to(per_point.dtype)
    return (per_point * pm).sum() / pm.sum().clamp_min(1.0)
