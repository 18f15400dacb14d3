"""Stage-2 adapter training (``skinning-adapters``): frozen backbone and `E_vis`, trainable `R_skin` + adapters.

The job config (`SkinningAdaptersJob`) and the examples (`SkinExamples`) live in `viprig.train.skinning`,
the steps both adapter stages share in `viprig.train.adapters`. The frozen outputs (point and joint
stream features of a fixed vertex subset per sample, point features as float16 to halve the cache, the
`E_vis` tokens of every prompt and repaint, each point's and joint's position in the prompt view and the
prompt's colour under it) are computed once and cached in ``out/features.pt``; with a backbone that has the
geometric prior, so are each cached point's prior distances (the per-mesh distances themselves are cached on
disk under ``out/prior-cache``, so a rerun with another stamp does not recompute them). With
``real_fraction > 0``, fixed augmentations of real train rigs join the SynthRig samples (`augmented_rigs`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from ..models.sampling import surface_features
from ..models.skinning_backbone import SkinningBackbone, kl_loss
from ..models.skinning_predictor import SkinningPredictor, SkinningPredictorConfig
from .adapters import feature_stamp, load_frozen, sources
from .common import (
    augmented_rigs,
    cached_features,
    default_view,
    fit_and_save,
    load_skin_samples,
    real_example_count,
    sample_seed,
    train_rigs,
)
from .loop import Dist, init_distributed, seed_everything_for_job
from .rigidity_prompts import default_rigidity_prompts, sharpen_rows
from .skin_data import cached_prior, prior_tag
from .skinning import PromptFn, SkinExamples, SkinningAdaptersJob

REPAINT_TARGETS = ("truth", "current")


class AdapterLoss(nn.Module):
    """KL of the prompted predictor from cached stream features; the module DDP wraps."""

    def __init__(self, predictor: SkinningPredictor) -> None:
        super().__init__()
        self.predictor = predictor

    def forward(
        self,
        f_p: torch.Tensor,  # (B, N, D) cached point-stream features
        f_j: torch.Tensor,  # (B, J, D) cached joint-stream features
        mask: torch.Tensor,  # (B, J)
        target: torch.Tensor,  # (B, N, J)
        prompt: torch.Tensor,  # (B, M, C) cached E_vis tokens
        point_pos: torch.Tensor | None = None,  # (B, N, pos_dim) (u, v, visible[, rgb]) in the prompt view
        joint_pos: torch.Tensor | None = None,  # (B, J, pos_dim)
        point_weight: torch.Tensor | None = None,  # (B, N) loss weight of each point
        prior: torch.Tensor | None = None,  # (B, N, J) geometric-prior distances, with a backbone that has it
    ) -> torch.Tensor:
        log_w = self.predictor.match(
            f_p, f_j, mask, prompt, log=True, point_pos=point_pos, joint_pos=joint_pos, prior=prior
        )
        return kl_loss(log_w, target, mask, point_weight)


def build_predictor(job: SkinningAdaptersJob, backbone: SkinningBackbone) -> SkinningPredictor:
    """A predictor around a copy of the trained backbone, frozen, with fresh resampler and adapters.

    Args:
        job: the job config (its ``model`` fields but ``backbone``).
        backbone: the trained backbone; its config replaces ``job.model.backbone``.

    Returns:
        The predictor, backbone frozen.
    """
    cfg = SkinningPredictorConfig(**{**vars(job.model), "backbone": backbone.config})
    pred = SkinningPredictor(cfg)
    pred.backbone.load_state_dict(backbone.state_dict())
    pred.freeze_backbone()
    return pred


@torch.no_grad()
def adapter_features(
    samples: Sequence,
    backbone: SkinningBackbone,
    visual: nn.Module,
    *,
    num_points: int,
    prompts_per_sample: int,
    seed: int,
    repaints_per_sample: int = 0,
    prompt_fn: PromptFn = default_rigidity_prompts,
    view_fn: Callable[[object], object] = default_view,
    prior: Callable | None = None,
) -> dict:
    """Frozen outputs computed once per sample: point/joint features, targets, positions and E_vis tokens.

    Args:
        samples: see `SkinExamples`.
        backbone: the frozen backbone.
        visual: the frozen `VisualEncoder`.
        num_points: N, the vertex subset cached per sample.
        prompts_per_sample: P, perturbed ground-truth prompts per sample.
        seed: the run seed.
        repaints_per_sample: R, prompts per sample with one region repainted rigid.
        prompt_fn: ``(sample, view, seeds, repaint_seeds) -> (images, regions)`` (see `PromptFn`).
        view_fn: ``sample -> View`` the prompts are drawn in.
        prior: ``sample -> (V, J)`` geometric-prior distances (`cached_prior`) for a backbone with the prior,
            else None.

    Returns:
        ``{"f_p": [(N, D) float16], "f_j": [(J, D)], "target": [(N, J)], "point_pos": [(N, 3)],
        "joint_pos": [(J, 3)], "point_rgb": [(P + R, N, 3) float16], "joint_rgb": [(P + R, J, 3)],
        "regions": [(R, N) bool], "prompts": (S, P + R, M, C)}``; the ``rgb`` entries are each prompt's
        colour under the point (`with_pixels`), read by ``pixel_read`` models; with ``prior`` also
        ``"prior": [(N, J) float32]`` (full precision: the backbone multiplies it by a scale of a few hundred).
    """
    from ..prompts.positions import prompt_positions, with_pixels

    ex = SkinExamples(samples, num_points, 1, seed, prior=prior)
    keys = ("f_p", "f_j", "target", "point_pos", "joint_pos", "point_rgb", "joint_rgb", "regions", "prompts")
    keys += ("prior",) if prior is not None else ()
    out = {k: [] for k in keys}
    P, R = prompts_per_sample, repaints_per_sample
    for i, s in enumerate(tqdm(samples, desc="skinning features and prompts", leave=False)):
        _, verts = ex.vertex_subset(i)
        jb = ex.joint_batch([i])
        surf = surface_features(s.mesh, backbone.config.shape.num_points, sample_seed(seed, i))
        lat = backbone.encode_shape(torch.from_numpy(surf)[None])  # (1, L, D)
        pts = torch.from_numpy(ex.points[i][verts])[None]
        out["f_p"].append(backbone.point_stream(pts, lat)[0].half())
        out["f_j"].append(backbone.joint_stream(jb["joints"], jb["hops"], jb["mask"], lat)[0])
        out["target"].append(torch.from_numpy(ex.target(i, verts, len(ex.joints[i]))))
        if prior is not None:
            out["prior"].append(torch.from_numpy(np.asarray(ex.priors[i][verts], np.float32)))
        view = view_fn(s)
        vpos, jpos = prompt_positions(s.mesh, s.skeleton, view)
        out["point_pos"].append(torch.from_numpy(vpos[verts]))
        out["joint_pos"].append(torch.from_numpy(jpos))
        base = sample_seed(seed, i * (P + R))
        seeds, repaint_seeds = [base + k for k in range(P)], [base + P + k for k in range(R)]
        images, regions = prompt_fn(s, view, seeds, repaint_seeds)
        regions = np.zeros((R, len(ex.points[i])), bool) if regions is None else np.asarray(regions, bool)
        out["regions"].append(torch.from_numpy(regions.reshape(R, len(ex.points[i]))[:, verts]))
        for key, pos in (("point_rgb", vpos[verts]), ("joint_rgb", jpos)):
            rgb = np.stack([with_pixels(pos, im)[:, 3:] for im in images])  # (P + R, n, 3)
            out[key].append(torch.from_numpy(rgb).half())
        out["prompts"].append(visual.encode(images))  # (P + R, M, C)
    out["prompts"] = torch.stack(out["prompts"])
    return out


def train_adapters(
    job: SkinningAdaptersJob,
    samples: Sequence,
    *,
    resume: bool = False,
    d: Dist | None = None,
    prompt_fn: PromptFn = default_rigidity_prompts,
    view_fn: Callable[[object], object] = default_view,
    real: Sequence | None = None,
) -> dict:
    """Train `R_skin` + adapters on a frozen backbone and save the whole predictor to ``job.out``.

    Args:
        job: the job config.
        samples: see `SkinExamples`.
        resume: continue from ``job.out/checkpoint.pt`` (features are re-read from ``features.pt``).
        d: distributed context (default: from the environment).
        prompt_fn: ``(sample, view, seeds, repaint_seeds) -> (images, regions)`` (see `PromptFn`); the
            default renders GT rigidity maps and local rigid repaints (`default_rigidity_prompts`).
        view_fn: ``sample -> View`` the prompts are drawn in (default: `default_view`).
        real: `RealRig` list for ``job.real_fraction > 0`` (default: the blended models of the ``train`` split
            of ``job.real_root``).

    Returns:
        The training summary of `fit` plus ``num_examples`` and ``prepare_s``.
    """
    if job.repaint_target not in REPAINT_TARGETS:
        raise ValueError(f"repaint_target must be one of {REPAINT_TARGETS}; got {job.repaint_target!r}")
    d = d or init_distributed()
    seed_everything_for_job(job.train.seed)
    t_prep = time.perf_counter()
    backbone, visual = load_frozen(job, SkinningBackbone)
    pred = build_predictor(job, backbone)
    if pred.config.vis_dim != visual.dim:
        raise ValueError(f"model.vis_dim={pred.config.vis_dim} but the visual encoder's width is {visual.dim}")
    P, R, N = job.prompts_per_sample, job.repaints_per_sample, job.num_points
    n_synth, n_real = len(samples), real_example_count(len(samples), job.real_fraction)
    if n_real and real is None:
        real = train_rigs(job.real_root, rigid=False)
    if n_real:
        samples = [*samples, *augmented_rigs(real or [], n_real, job.train.seed, n_synth)]
    kind = backbone.config.prior_kind
    prior = cached_prior(Path(job.out) / "prior-cache", kind) if backbone.config.prior else None
    # only what a run adds enters the stamp, so a SynthRig-only run without the prior keeps its old cache
    extra = {"prior": prior_tag(kind)} if prior is not None else {}
    if n_real:
        extra["real"] = {"root": str(job.real_root), "rigs": len(real), "count": n_real}
    stamp = feature_stamp(job, len(samples), points=N, repaints=R, format=3, **extra)
    feats = cached_features(
        Path(job.out) / "features.pt", stamp,
        lambda: adapter_features(
            samples, backbone, visual, num_points=N, prompts_per_sample=P, seed=job.train.seed,
            repaints_per_sample=R, prompt_fn=prompt_fn, view_fn=view_fn, prior=prior,
        ),
        d,
    )  # fmt: skip
    has_prior = "prior" in feats
    spatial, pixel_read = pred.config.spatial, pred.config.pixel_read
    n_step = job.points_per_step if 0 < job.points_per_step < N else N
    owners: dict[int, torch.Tensor] = {}

    def owner(s: int) -> torch.Tensor | None:
        """(N,) strongest joint of each cached point under the frozen backbone (for ``current`` targets)."""
        if job.repaint_target == "truth":
            return None
        if s not in owners:
            with torch.no_grad():
                f_j = feats["f_j"][s][None]
                d_s = feats["prior"][s][None] if has_prior else None
                mask = torch.ones(f_j.shape[:2], dtype=torch.bool)
                w = pred.backbone.match(feats["f_p"][s][None].float(), f_j, mask, prior=d_s)
            owners[s] = w[0].argmax(-1)
        return owners[s]

    def make_batch(idx: list[int]) -> dict[str, torch.Tensor]:
        picks = [divmod(i, P + R) for i in idx]  # example = (sample, GT prompt perturbation or repaint)
        sids = [s for s, _ in picks]
        sel = torch.from_numpy(np.sort(np.random.default_rng([job.train.seed, *idx]).permutation(N)[:n_step]))
        J = max(len(feats["f_j"][s]) for s in sids)
        B, D = len(sids), feats["f_j"][0].shape[1]
        f_j = torch.zeros(B, J, D)
        mask = torch.zeros(B, J, dtype=torch.bool)
        target = torch.zeros(B, n_step, J)
        joint_pos = torch.zeros(B, J, pred.config.pos_dim)
        weight = torch.ones(B, n_step)
        prior_d = torch.zeros(B, n_step, J) if has_prior else None  # padded joints are masked out
        for b, (s, k) in enumerate(picks):
            n = len(feats["f_j"][s])
            q = feats["target"][s][sel]
            if k >= P:
                region = feats["regions"][s][k - P][sel]
                at = owner(s)
                q = sharpen_rows(q, region, None if at is None else at[sel])
                weight[b, region] = job.repaint_weight
            f_j[b, :n], mask[b, :n], target[b, :, :n] = feats["f_j"][s], True, q
            if prior_d is not None:
                prior_d[b, :, :n] = feats["prior"][s][sel]
            joint_pos[b, :n, :3] = feats["joint_pos"][s]
            if pixel_read:
                joint_pos[b, :n, 3:] = feats["joint_rgb"][s][k].float()
        batch = {
            "f_p": torch.stack([feats["f_p"][s][sel] for s in sids]).float(),
            "f_j": f_j,
            "mask": mask,
            "target": target,
            "prompt": feats["prompts"][sids, [k for _, k in picks]],
        }
        if spatial:
            batch["point_pos"] = torch.stack([feats["point_pos"][s][sel] for s in sids])
            if pixel_read:
                rgb = torch.stack([feats["point_rgb"][s][k][sel] for s, k in picks]).float()
                batch["point_pos"] = torch.cat([batch["point_pos"], rgb], -1)  # (B, n, 6)
            batch["joint_pos"] = joint_pos
        if job.repaint_weight != 1.0:
            batch["point_weight"] = weight
        if prior_d is not None:
            batch["prior"] = prior_d
        return batch

    card = sources(job, variant=pred.config.variant)
    if n_real:
        card["sources"]["real_rigs"] = f"{len(real)} rigs, {n_real} augmented samples of {len(samples)}"
    return fit_and_save(
        job, AdapterLoss(pred), pred.trainable_parameters(), make_batch, len(samples) * (P + R), pred, pred.config,
        d=d, resume=resume, prepare_s=time.perf_counter() - t_prep, card=card,
    )  # fmt: skip


def run(job: SkinningAdaptersJob, *, resume: bool = False) -> dict:
    """The ``skinning-adapters`` job: read ``job.data`` and train (see `train_adapters`)."""
    return train_adapters(job, load_skin_samples(job.data, job.split, job.max_samples), resume=resume)
