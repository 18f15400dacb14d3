"""Stage-2 training jobs (paper §3.2): ``skinning-backbone`` here, ``skinning-adapters`` in `skinning_adapters`.

- ``skinning-backbone``: the Puppeteer-style `SkinningBackbone` (γ learnable) trained with KL(q‖w) on
  ground-truth skeletons and weights, geometry only. Its shape encoder trains jointly by default; with
  ``shape_from=DIR`` (a trained `SkeletonBackbone`) the stage-1 shape encoder is copied in and frozen, and
  its latents are computed once. Either way the saved backbone carries its own shape encoder, so stage 2
  is self-contained (the pipeline calls ``backbone.encode_shape``).
- ``skinning-adapters``: backbone (shape encoder and γ included) and `E_vis` frozen; only `R_skin` and the
  variant's adapters (or the explicit γ head) train. The prompt of each example is the rigidity prompt of
  its own ground-truth weights, so it reveals the hidden rigidity style.
- **Local repaints (beyond the paper, issue #6):** besides the ``prompts_per_sample`` perturbed GT prompts,
  each sample gets ``repaints_per_sample`` prompts in which one random region of the visible surface is
  repainted rigid; the target of those examples is the GT with the region's rows made one-hot, everything
  else unchanged (at the ground truth's strongest joint, or with ``repaint_target="current"`` at the
  frozen backbone's). This is what a user's "make this rigid" edit asks for, and it teaches the adapters
  that a local edit has a local effect.

Each example is ``num_points`` vertices of one sample (a seeded subset per example, drawn with
replacement when the mesh has fewer), so all examples of a batch have the same point count; joints are
padded per batch with a mask.

**Real rigs and the geometric prior (issue 19):** with ``real_fraction > 0`` the backbone job adds that share
of real artist rigs (`viprig.real_rigs`, ``split="train"``, blended models only) to every epoch; each real
example is its own `viprig.real_rigs.augment` of a rig, seeded by the example (a fresh augmentation per use
within an epoch), made when its batch is. With ``model.prior`` every example carries the
`viprig.baselines.skinning_prior` distances (of ``model.prior_kind``) of its vertices, computed on the whole
mesh and sliced with the subset, so training sees exactly what `predict_weights` gets; SynthRig's (mesh,
skeleton) pairs are computed once and cached on disk under ``out/prior-cache`` (keyed by a hash of the inputs),
a real example's on use.

Both job configs live here; their defaults are the shipped recipe (``configs/skinning-backbone.json`` and
``configs/skinning-predictor.json``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..hub import load_pretrained
from ..models.sampling import surface_features
from ..models.skinning_backbone import SkinningBackbone, SkinningBackboneConfig, kl_loss
from ..models.skinning_layers import joint_hops, joint_inputs
from ..models.skinning_predictor import SkinningPredictorConfig
from .adapters import AdapterJob
from .common import fit_and_save, load_skin_samples, real_example_count, sample_seed, train_rigs
from .loop import Dist, TrainConfig, init_distributed, seed_everything_for_job
from .skin_data import RealExamples, cached_prior, pad_joints, stack_examples

# (sample, view, seeds, repaint_seeds) -> (images (P + R, 3, H, W) in [0, 1], repainted regions (R, V) bool)
PromptFn = Callable[[object, object, list[int], list[int]], tuple[torch.Tensor, np.ndarray]]


@dataclass
class SkinningBackboneJob:
    """``python -m viprig.train skinning-backbone``; the defaults train the shipped 900-step backbone.

    Attributes:
        model: backbone (and shape encoder) sizes.
        train: optimization.
        shape_from: folder of a trained `SkeletonBackbone` whose shape encoder is copied and frozen
            ("" = train the shape encoder jointly).
        data: SynthRig folder.
        out: output folder (checkpoint, log, final model).
        split: data split to train on.
        max_samples: use only the first n samples (0: all).
        num_points: query vertices per example.
        subsets_per_sample: distinct seeded vertex subsets (examples) per sample.
        real_fraction: share of each epoch's examples that are augmented real rigs (0 = SynthRig only; < 1).
        real_root: the real-rigs-train folder ("" = `viprig.real_rigs.REAL_TRAIN`); its ``train`` split is used.
        init_from: folder of a trained `SkinningBackbone` or `SkinningPredictor` whose backbone weights start
            this one ("" = random init); its architecture must equal ``model`` but for the prior fields, and a
            prior scale it lacks starts at ``1 / model.prior_sigma``.
    """

    model: SkinningBackboneConfig = field(default_factory=SkinningBackboneConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(steps=900, lr=5e-4))
    shape_from: str = ""
    data: str = "data/synthrig"
    out: str = "runs/skinning-backbone"
    split: str = "train"
    max_samples: int = 0
    num_points: int = 2048
    subsets_per_sample: int = 8
    real_fraction: float = 0.0
    real_root: str = ""
    init_from: str = ""


@dataclass
class SkinningAdaptersJob(AdapterJob):
    """``python -m viprig.train skinning-adapters``; the defaults train the shipped predictor.

    The shipped predictor is the explicit variant (γ head of width 256) with spatial queries and the pixel
    read, trained on sharp repaints (``repaint_target="current"``, weight 16), 3,000 steps on 1,200
    samples (deviations from the paper: docs/RESULTS.md). Fields beyond `AdapterJob`:

    Attributes:
        num_points: query vertices cached per sample (one fixed seeded subset).
        repaints_per_sample: prompts per sample with one random region repainted rigid (module docstring).
        points_per_step: cached points each example uses in a step (a seeded subset per batch; 0 = all),
            to halve the cost of a step without shrinking the cache.
        repaint_weight: loss weight of a repainted point relative to the others (the regions are small).
        repaint_target: where a repainted row becomes one-hot: ``truth`` (the ground truth's strongest joint)
            or ``current`` (the frozen backbone's, i.e. the current result an explicit model can only sharpen;
            against ``truth`` such a model learns to hedge wherever the two disagree).
        real_fraction: share of the cached samples that are augmented real train rigs (0 = SynthRig only; < 1);
            each is one fixed `viprig.real_rigs.augment` of a rig (the features are cached), prompted like a
            SynthRig sample from its own ground-truth weights.
        real_root: the real-rigs-train folder ("" = `viprig.real_rigs.REAL_TRAIN`); its ``train`` split is used.

    A backbone with the geometric prior (``config.prior``) gets each cached point's `cached_prior` distances,
    computed once per mesh and cached on disk under ``out/prior-cache``.
    """

    model: SkinningPredictorConfig = field(
        default_factory=lambda: SkinningPredictorConfig(
            variant="explicit", spatial=True, pixel_read=True, num_queries=64, gamma_hidden=256
        )
    )
    train: TrainConfig = field(default_factory=lambda: TrainConfig(steps=3000, lr=2e-3))
    backbone: str = "runs/skinning-backbone"
    out: str = "runs/skinning-predictor"
    max_samples: int = 1200
    num_points: int = 2048
    repaints_per_sample: int = 2
    points_per_step: int = 1024
    repaint_weight: float = 16.0
    repaint_target: str = "current"
    real_fraction: float = 0.0
    real_root: str = ""


# --------------------------------------------------------------------------------------------- data


class SkinExamples:
    """Per-sample arrays and the seeded vertex subset of every example (numpy, CPU).

    Samples that share a vertex array (variants and styles of one character) share one point array,
    and weights stay in their sparse top-k form when the sample has one (``weight_index`` /
    ``weight_value``, as `SynthSample`), so memory grows with characters, not with samples × joints.

    Args:
        samples: objects with ``.mesh`` (or ``.vertices``), ``.skeleton``, ``.weights`` (V, J) and
            optionally ``.normals`` (V, 3), in the [-1, 1] frame.
        num_points: query vertices per example.
        subsets: examples per sample.
        seed: seeds the subsets.
        prior: ``sample -> (V, J)`` geometric-prior distances (e.g. `cached_prior`), computed once per
            (vertex array, skeleton) pair; None = no prior (``self.priors`` empty).
    """

    def __init__(
        self, samples: Sequence, num_points: int, subsets: int, seed: int, prior: Callable | None = None
    ) -> None:
        shared: dict[int, np.ndarray] = {}
        shared_prior: dict[tuple[int, int], np.ndarray] = {}
        self.priors: list[np.ndarray] = []  # (V, J) each, with ``prior``
        self.points: list[np.ndarray] = []  # (V, 6) xyz + normal each
        self.weights: list = []  # (V, J) dense, or ((V, k) index, (V, k) value)
        for s in samples:
            verts = getattr(s, "vertices", None)
            verts = s.mesh.vertices if verts is None else verts
            if id(verts) not in shared:
                normals = getattr(s, "normals", None)
                normals = s.mesh.vertex_normals if normals is None else normals
                shared[id(verts)] = np.concatenate([np.asarray(verts), np.asarray(normals)], 1).astype(np.float32)
            self.points.append(shared[id(verts)])
            if prior is not None:
                key = (id(verts), id(s.skeleton))
                if key not in shared_prior:
                    shared_prior[key] = prior(s)
                self.priors.append(shared_prior[key])
            if hasattr(s, "weight_index") and hasattr(s, "weight_value"):
                self.weights.append((np.asarray(s.weight_index), np.asarray(s.weight_value, np.float32)))
            else:
                self.weights.append(np.asarray(s.weights, np.float32))
        self.joints = [joint_inputs(s.skeleton) for s in samples]
        self.hops = [joint_hops(s.skeleton) for s in samples]
        self.num_points, self.subsets, self.seed = num_points, subsets, seed

    def __len__(self) -> int:
        return len(self.points) * self.subsets

    def vertex_subset(self, example: int) -> tuple[int, np.ndarray]:
        """(sample index, (num_points,) vertex indices) of an example; a pure function of the seed."""
        s = example // self.subsets
        V = len(self.points[s])
        rng = np.random.default_rng([self.seed, example])
        return s, rng.choice(V, self.num_points, replace=V < self.num_points)

    def joint_batch(self, sample_ids: Sequence[int]) -> dict[str, torch.Tensor]:
        """Padded joints (B, J, 9), hops (B, J, J) and mask (B, J)."""
        padded = pad_joints([self.joints[s] for s in sample_ids], [self.hops[s] for s in sample_ids])
        return {k: torch.from_numpy(v) for k, v in padded.items()}

    def target(self, s: int, verts: np.ndarray, J: int) -> np.ndarray:
        """(N, J) ground-truth rows, zero-padded to J joints."""
        q = np.zeros((len(verts), J), np.float32)
        w = self.weights[s]
        if isinstance(w, tuple):
            np.add.at(q, (np.arange(len(verts))[:, None], w[0][verts]), w[1][verts])
        else:
            q[:, : w.shape[1]] = w[verts]
        return q


def _batched(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, batch_size: int = 8) -> torch.Tensor:
    return torch.cat([fn(x[i : i + batch_size]) for i in range(0, len(x), batch_size)])


# ---------------------------------------------------------------------------------------- backbone


class BackboneLoss(nn.Module):
    """KL of the backbone's weights against the targets; the module DDP wraps."""

    def __init__(self, backbone: SkinningBackbone) -> None:
        super().__init__()
        self.backbone = backbone

    def forward(
        self,
        points: torch.Tensor,  # (B, N, 6)
        joints: torch.Tensor,  # (B, J, 9)
        hops: torch.Tensor,  # (B, J, J)
        mask: torch.Tensor,  # (B, J)
        target: torch.Tensor,  # (B, N, J)
        surface: torch.Tensor | None = None,  # (B, Ns, 6) when the shape encoder trains
        latents: torch.Tensor | None = None,  # (B, L, D) when it is frozen and cached
        prior: torch.Tensor | None = None,  # (B, N, J) geometric-prior distances with model.prior
    ) -> torch.Tensor:
        if latents is None:
            latents = self.backbone.encode_shape(surface)
        return kl_loss(self.backbone(points, joints, hops, mask, latents, log=True, prior=prior), target, mask)


def init_backbone(backbone: SkinningBackbone, directory: str) -> None:
    """Copy a trained backbone's weights (a `SkinningBackbone` folder, or a `SkinningPredictor`'s backbone) in.

    Args:
        backbone: the backbone to start; its config may differ from the source's only in the prior fields.
        directory: the folder `viprig.hub.save_pretrained` wrote.

    Raises:
        ValueError: another architecture, or weights other than the prior scale missing.
    """
    from dataclasses import replace

    from ..hub import read_config
    from ..models.skinning_predictor import SkinningPredictor

    if read_config(directory)["kind"] == SkinningPredictor.kind:
        src = load_pretrained(SkinningPredictor, directory).backbone
    else:
        src = load_pretrained(SkinningBackbone, directory)
    cfg = backbone.config
    same = replace(src.config, prior=cfg.prior, prior_sigma=cfg.prior_sigma, prior_limit=cfg.prior_limit,
                   prior_kind=cfg.prior_kind)  # fmt: skip
    if same != cfg:
        raise ValueError(f"init_from {directory}: its backbone is {src.config}, this one {cfg}")
    missing, unexpected = backbone.load_state_dict(src.state_dict(), strict=False)
    if unexpected or set(missing) - {"prior_log_scale"}:
        raise ValueError(f"init_from {directory}: missing {missing}, unexpected {unexpected}")


def train_backbone(
    job: SkinningBackboneJob, samples: Sequence, *, resume: bool = False, d: Dist | None = None,
    real: Sequence | None = None,
) -> dict:  # fmt: skip
    """Train a `SkinningBackbone` and save it to ``job.out``.

    Args:
        job: the job config.
        samples: see `SkinExamples`.
        resume: continue from ``job.out/checkpoint.pt``.
        d: distributed context (default: from the environment).
        real: `RealRig` list for ``job.real_fraction > 0`` (default: the blended models of the ``train`` split
            of ``job.real_root``).

    Returns:
        The training summary of `fit` plus ``num_examples``.
    """
    d = d or init_distributed()
    seed_everything_for_job(job.train.seed)
    if job.shape_from:
        from ..models.skeleton_backbone import SkeletonBackbone

        skel = load_pretrained(SkeletonBackbone, job.shape_from)
        job.model.shape = skel.config.shape
    backbone = SkinningBackbone(job.model)
    if job.init_from:
        init_backbone(backbone, job.init_from)
    n_surf = job.model.shape.num_points
    surface = np.stack(
        [surface_features(s.mesh, n_surf, sample_seed(job.train.seed, i)) for i, s in enumerate(samples)]
    )
    surface = torch.from_numpy(surface)  # (S, Ns, 6)
    latents = None
    if job.shape_from:
        backbone.shape_encoder.load_state_dict(skel.shape_encoder.state_dict())
        backbone.shape_encoder.requires_grad_(False)
        with torch.no_grad():
            latents = _batched(backbone.encode_shape, surface)  # (S, L, D), frozen: computed once
    kind = job.model.prior_kind
    prior = cached_prior(Path(job.out) / "prior-cache", kind) if job.model.prior else None
    ex = SkinExamples(samples, job.num_points, job.subsets_per_sample, job.train.seed, prior=prior)
    n_real = real_example_count(len(ex), job.real_fraction)
    if n_real and real is None:
        real = train_rigs(job.real_root, rigid=False)
    real_prior = cached_prior(None, kind) if prior is not None else None  # each real example is a new augmentation
    reals = RealExamples(real or [], n_real, job.num_points, n_surf, job.train.seed, len(ex), real_prior)

    def synth_example(i: int) -> dict[str, np.ndarray]:
        s, v = ex.vertex_subset(i)
        out = {"points": ex.points[s][v], "target": ex.target(s, v, len(ex.joints[s])), "joints": ex.joints[s],
               "hops": ex.hops[s], "sample": s}  # fmt: skip
        if prior is not None:
            out["prior"] = ex.priors[s][v]
        return out

    def make_batch(idx: list[int]) -> dict[str, torch.Tensor]:
        examples = [synth_example(i) if i < len(ex) else reals.example(i - len(ex)) for i in idx]
        batch = stack_examples(examples)
        surf = torch.stack(
            [surface[e["sample"]] if "sample" in e else torch.from_numpy(e["surface"]) for e in examples]
        )  # (B, Ns, 6)
        if latents is None:
            batch["surface"] = surf
        else:  # frozen encoder: cached latents for SynthRig, encoded here for a real example
            with torch.no_grad():
                dev = next(backbone.shape_encoder.parameters()).device
                rows = [latents[e["sample"]] if "sample" in e else None for e in examples]
                fresh = [b for b, r in enumerate(rows) if r is None]
                if fresh:
                    enc = backbone.encode_shape(surf[fresh].to(dev)).cpu()
                    for b, r in zip(fresh, enc):
                        rows[b] = r
                batch["latents"] = torch.stack(rows)
        return batch

    params = [p for p in backbone.parameters() if p.requires_grad]

    def card() -> dict:  # after training: γ (and the prior's scale) are learned
        sources = {"shape_encoder": job.shape_from or "trained jointly", "gamma": float(backbone.gamma.detach())}
        if job.model.prior:
            sources["prior_scale"] = float(backbone.prior_scale.detach())
        if n_real:
            sources["real_rigs"] = f"{len(reals.rigs)} rigs, {n_real} augmented examples per epoch"
        return {"sources": sources}

    return fit_and_save(
        job, BackboneLoss(backbone), params, make_batch, len(ex) + n_real, backbone, job.model, d=d, resume=resume,
        card=card,
    )  # fmt: skip


def run(job: SkinningBackboneJob, *, resume: bool = False) -> dict:
    """The ``skinning-backbone`` job: read ``job.data`` and train (see `train_backbone`)."""
    return train_backbone(job, load_skin_samples(job.data, job.split, job.max_samples), resume=resume)
