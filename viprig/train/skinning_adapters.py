"""Stage-2 adapter training (``skinning-adapters``): frozen backbone and `E_vis`, trainable `R_skin` + adapters.

The job config (`SkinningAdaptersJob`), the examples (`SkinExamples`) and the CLI live in
`viprig.train.skinning`; this module holds what only the adapter stage needs: the frozen-feature cache
(`adapter_features`), the loss module DDP wraps and `train_adapters` itself.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from ..hub import config_to_dict, load_pretrained, save_pretrained
from ..models.sampling import surface_features
from ..models.skinning_backbone import SkinningBackbone, kl_loss
from ..models.skinning_predictor import SkinningPredictor, SkinningPredictorConfig
from ..models.visual_encoder import VisualEncoder
from .loop import Dist, barrier, fit, init_distributed, seed_everything_for_job
from .rigidity_prompts import default_rigidity_prompts, default_view, sharpen_rows
from .skeleton import _card
from .skinning import _SEED_MIX, PromptFn, SkinExamples, SkinningAdaptersJob

# ---------------------------------------------------------------------------------------- adapters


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
        point_pos: torch.Tensor | None = None,  # (B, N, 3) (u, v, visible) in the prompt view
        joint_pos: torch.Tensor | None = None,  # (B, J, 3)
        point_weight: torch.Tensor | None = None,  # (B, N) loss weight of each point
        image: torch.Tensor | None = None,  # (B, 3, H, W) the prompt images, for map_read
    ) -> torch.Tensor:
        log_w = self.predictor.match(
            f_p, f_j, mask, prompt, log=True, point_pos=point_pos, joint_pos=joint_pos, prompt_image=image
        )
        return kl_loss(log_w, target, mask, point_weight)


def build_predictor(job: SkinningAdaptersJob, backbone: SkinningBackbone) -> SkinningPredictor:
    """A predictor around a copy of the trained backbone, frozen, with fresh resampler and adapters."""
    cfg = SkinningPredictorConfig(**{**vars(job.model), "backbone": backbone.config})
    pred = SkinningPredictor(cfg)
    pred.backbone.load_state_dict(backbone.state_dict())
    pred.freeze_backbone()
    return pred


@torch.no_grad()
def adapter_features(
    samples: Sequence,
    backbone: SkinningBackbone,
    visual: VisualEncoder,
    *,
    num_points: int,
    prompts_per_sample: int,
    seed: int,
    repaints_per_sample: int = 0,
    prompt_fn: PromptFn = default_rigidity_prompts,
    view_fn: Callable[[object], object] = default_view,
    keep_images: bool = False,
) -> dict:
    """Frozen outputs computed once per sample: point/joint features, targets, positions and E_vis tokens.

    With ``keep_images`` (``map_read`` models) also the prompt images, ``"images": [(P + R, 3, H, W) uint8]``.

    Returns:
        ``{"f_p": [(N, D) float16], "f_j": [(J, D)], "target": [(N, J)], "point_pos": [(N, 3)],
        "joint_pos": [(J, 3)], "point_rgb": [(P + R, N, 3) float16], "joint_rgb": [(P + R, J, 3)],
        "regions": [(R, N) bool], "prompts": (S, P + R, M, C)}``; the ``rgb`` entries are each prompt's
        colour under the point (`with_pixels`), read by ``pixel_read`` models.
    """
    from ..prompts.positions import prompt_positions, with_pixels

    ex = SkinExamples(samples, num_points, 1, seed)
    keys = ("f_p", "f_j", "target", "point_pos", "joint_pos", "point_rgb", "joint_rgb", "regions", "prompts")
    keys += ("images",) if keep_images else ()
    out = {k: [] for k in keys}
    P, R = prompts_per_sample, repaints_per_sample
    for i, s in enumerate(tqdm(samples, desc="skinning features and prompts", leave=False)):
        _, verts = ex.vertex_subset(i)
        jb = ex.joint_batch([i])
        surf = surface_features(s.mesh, backbone.config.shape.num_points, seed * _SEED_MIX + i)
        lat = backbone.encode_shape(torch.from_numpy(surf)[None])  # (1, L, D)
        pts = torch.from_numpy(ex.points[i][verts])[None]
        out["f_p"].append(backbone.point_stream(pts, lat)[0].half())
        out["f_j"].append(backbone.joint_stream(jb["joints"], jb["hops"], jb["mask"], lat)[0])
        out["target"].append(torch.from_numpy(ex.target(i, verts, len(ex.joints[i]))))
        view = view_fn(s)
        vpos, jpos = prompt_positions(s.mesh, s.skeleton, view)
        out["point_pos"].append(torch.from_numpy(vpos[verts]))
        out["joint_pos"].append(torch.from_numpy(jpos))
        base = seed * _SEED_MIX + i * (P + R)
        seeds, repaint_seeds = [base + k for k in range(P)], [base + P + k for k in range(R)]
        images, regions = prompt_fn(s, view, seeds, repaint_seeds)
        regions = np.zeros((R, len(ex.points[i])), bool) if regions is None else np.asarray(regions, bool)
        out["regions"].append(torch.from_numpy(regions.reshape(R, len(ex.points[i]))[:, verts]))
        for key, pos in (("point_rgb", vpos[verts]), ("joint_rgb", jpos)):
            rgb = np.stack([with_pixels(pos, im)[:, 3:] for im in images])  # (P + R, n, 3)
            out[key].append(torch.from_numpy(rgb).half())
        out["prompts"].append(visual.encode(images))  # (P + R, M, C)
        if keep_images:
            out["images"].append((images * 255).round().to(torch.uint8))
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

    Returns:
        The training summary of `fit` plus ``num_examples``.
    """
    d = d or init_distributed()
    seed_everything_for_job(job.train.seed)
    backbone = load_pretrained(SkinningBackbone, job.backbone)
    visual = load_pretrained(VisualEncoder, job.visual).requires_grad_(False)
    pred = build_predictor(job, backbone)
    if pred.config.vis_dim != visual.dim:
        raise ValueError(f"model.vis_dim={pred.config.vis_dim} but the visual encoder's width is {visual.dim}")
    cache = Path(job.out) / "features.pt"
    stamp = {"backbone": str(job.backbone), "visual": str(job.visual), "data": str(job.data), "n": len(samples),
             "seed": job.train.seed, "prompts": job.prompts_per_sample, "points": job.num_points,
             "repaints": job.repaints_per_sample, "format": 3}  # fmt: skip
    reads = pred.config.map_read
    if reads:
        stamp["images"] = True  # older caches (no key) hold no images
    if d.main:
        cached = torch.load(cache, weights_only=False) if cache.is_file() else None
        if cached is None or cached["stamp"] != stamp:
            feats = adapter_features(
                samples, backbone, visual, num_points=job.num_points, prompts_per_sample=job.prompts_per_sample,
                seed=job.train.seed, repaints_per_sample=job.repaints_per_sample, prompt_fn=prompt_fn, view_fn=view_fn,
                keep_images=reads,
            )  # fmt: skip
            cache.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"stamp": stamp, **feats}, cache)
    barrier(d)
    feats = torch.load(cache, weights_only=False)
    P, R = job.prompts_per_sample, job.repaints_per_sample
    spatial, pixel_read = pred.config.spatial, pred.config.pixel_read

    N = job.num_points
    n_step = job.points_per_step if 0 < job.points_per_step < N else N
    if job.repaint_target not in ("truth", "current"):
        raise ValueError(f"repaint_target must be 'truth' or 'current'; got {job.repaint_target!r}")
    owners: dict[int, torch.Tensor] = {}

    def owner(s: int) -> torch.Tensor | None:
        """(N,) strongest joint of each cached point under the frozen backbone (for ``current`` targets)."""
        if job.repaint_target == "truth":
            return None
        if s not in owners:
            with torch.no_grad():
                f_j = feats["f_j"][s][None]
                w = pred.backbone.match(feats["f_p"][s][None].float(), f_j, torch.ones(f_j.shape[:2], dtype=torch.bool))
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
        for b, (s, k) in enumerate(picks):
            n = len(feats["f_j"][s])
            q = feats["target"][s][sel]
            if k >= P:
                region = feats["regions"][s][k - P][sel]
                at = owner(s)
                q = sharpen_rows(q, region, None if at is None else at[sel])
                weight[b, region] = job.repaint_weight
            f_j[b, :n], mask[b, :n], target[b, :, :n] = feats["f_j"][s], True, q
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
        if reads:
            batch["image"] = torch.stack([feats["images"][s][k] for s, k in picks]).float() / 255.0
        return batch

    n = len(samples) * (P + R)
    summary = fit(
        AdapterLoss(pred), pred.trainable_parameters(), make_batch, n, job.train, job.out, d=d, resume=resume,
        job=config_to_dict(job),
    )  # fmt: skip
    summary["num_examples"] = n
    if d.main:
        card = _card(job, summary, n)
        card["sources"] = {"backbone": job.backbone, "visual_encoder": job.visual, "variant": pred.config.variant}
        save_pretrained(pred.cpu(), pred.config, job.out, card)
    barrier(d)
    return summary
