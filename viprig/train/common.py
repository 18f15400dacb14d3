"""What every training job shares: SynthRig loading, per-sample seeds, the prompt view, the model card, caches.

Nothing here trains; the loop is `viprig.train.loop`, the adapter stages' common steps `viprig.train.adapters`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .loop import Dist, barrier, fit, hardware

# per-sample seeds are ``seed * SEED_MIX + i``: distinct for every (run seed, sample) pair below a million samples
SEED_MIX = 1_000_003


def sample_seed(seed: int, index: int) -> int:
    """The seed of sample (or example) ``index`` of a run seeded ``seed``; the same in every job."""
    return seed * SEED_MIX + index


def load_synth(data: str, split: str, max_samples: int = 0, *, one_per_variant: bool = True) -> list:
    """SynthRig samples of one split: ``data/split`` when that folder exists, else all of ``data``.

    Args:
        data: the folder given to ``python -m viprig.synth --out``, or its parent holding one folder per split.
        split: ``train``, ``val``, ``test`` or ``zeroshot``.
        max_samples: keep the first n (0: all).
        one_per_variant: keep one sample per (character, variant): the rigidity styles of a variant share
            mesh and skeleton, so for the skeleton stage they would only repeat examples.

    Returns:
        The samples.
    """
    from ..synth.dataset import load_samples  # lazy: the data generator is another package

    root = Path(data) / split if (Path(data) / split).is_dir() else Path(data)
    samples = load_samples(root)
    if one_per_variant:
        seen, unique = set(), []
        for s in samples:
            key = (getattr(s, "character", id(s)), getattr(s, "variant", 0))
            if key not in seen:
                seen.add(key)
                unique.append(s)
        samples = unique
    if not samples:
        raise FileNotFoundError(f"no SynthRig shards under {root}; make some with python -m viprig.synth --out {root}")
    return samples[:max_samples] if max_samples > 0 else samples


def real_example_count(num_synth: int, real_fraction: float) -> int:
    """Real examples per epoch so that they are ``real_fraction`` of it, beside ``num_synth`` SynthRig ones."""
    if not 0.0 <= real_fraction < 1.0:
        raise ValueError(f"real_fraction must be in [0, 1); got {real_fraction}")
    return math.ceil(num_synth * real_fraction / (1.0 - real_fraction)) if real_fraction > 0 else 0


def train_rigs(root: str, *, rigid: bool | None = None) -> list:
    """The ``train`` split of a real-rigs-train folder ("" = `viprig.real_rigs.REAL_TRAIN`): a job's default real rigs.

    Args:
        root: the folder (a job's ``real_root``).
        rigid: False keeps only blended models (skinning), None keeps rigid-skinned ones too (skeletons).
    """
    from ..real_rigs import REAL_TRAIN, load_real_rigs

    return load_real_rigs(root or REAL_TRAIN, split="train", rigid=rigid)


def augmented_rigs(rigs: Sequence, count: int, seed: int, first: int) -> list:
    """``count`` fixed augmentations of real rigs, as samples of the adapter job (whose features are cached).

    Sample k is `augment` of rig ``k mod R`` with the seed of global sample ``first + k``, the seed
    `RealExamples` gives its example of that index.

    Args:
        rigs: `viprig.real_rigs.RealRig` list (model frame).
        count: how many.
        seed: the run seed.
        first: the global index of sample 0 (the number of SynthRig samples before it).

    Returns:
        The augmented `RealRig` list.
    """
    from ..real_rigs import augment

    if count and not rigs:
        raise ValueError(f"{count} real samples asked for but there are no real rigs")
    return [augment(rigs[k % len(rigs)], sample_seed(seed, first + k)) for k in range(count)]


def load_skin_samples(data: str, split: str, max_samples: int = 0) -> list:
    """SynthRig samples of one split for stage 2, every rigidity style kept.

    Args:
        data: ``DATA/SPLIT`` is read when that folder exists, else ``DATA`` filtered by each character's seed.
        split: the split name.
        max_samples: keep the first n (0: all).

    Returns:
        The samples.
    """
    from ..synth.character import split_of_seed
    from ..synth.dataset import load_samples

    root = Path(data) / split
    if root.is_dir():
        samples = load_samples(root)
    else:
        samples = [s for s in load_samples(data) if split_of_seed(int(s.character)) == split]
    return samples[:max_samples] if max_samples > 0 else samples


def default_view(sample):
    """The view a training prompt is drawn in: `viprig.view_select.select_view` of the sample's mesh and
    skeleton (as the benchmark draws its prompts)."""
    from ..view_select import select_view

    return select_view(sample.mesh, sample.skeleton)[0]


def image_tensor(img) -> torch.Tensor:
    """PIL image or (H, W, 3) uint8 array → (3, H, W) float in [0, 1]."""
    arr = np.asarray(img.convert("RGB") if hasattr(img, "convert") else img)
    return torch.from_numpy(arr[..., :3].astype(np.float32) / 255.0).permute(2, 0, 1).contiguous()


def cached_features(path: str | Path, stamp: dict, compute: Callable[[], dict], d: Dist) -> dict:
    """Frozen inputs computed once: rank 0 reuses ``path`` when its stamp equals ``stamp``, else recomputes.

    Every rank then reads the file, so all of them train on the same bytes.

    Args:
        path: the cache file (``torch.save`` of ``{"stamp": ..., **features}``).
        stamp: what the features depend on (sources, data, seed, sizes); any change recomputes them.
        compute: ``() -> features``, run on rank 0 only and only when the cache is missing or stale.
        d: the distributed context.

    Returns:
        The features, with the ``"stamp"`` entry.
    """
    path = Path(path)
    if d.main:
        cached = torch.load(path, weights_only=False) if path.is_file() else None
        if cached is None or cached.get("stamp") != stamp:
            feats = compute()
            path.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"stamp": stamp, **feats}, path)
    barrier(d)
    return torch.load(path, weights_only=False)


def model_card(job, summary: dict, num_examples: int) -> dict:
    """The card every job writes beside its model: data, steps, batch, timings, hardware, final loss.

    Args:
        job: the job config (its class name, data, split and train settings are recorded).
        summary: what `viprig.train.loop.fit` returned, plus an optional ``prepare_s``.
        num_examples: examples per epoch.

    Returns:
        The card as a dict (`viprig.hub.save_pretrained` renders it).
    """
    return {
        "job": type(job).__name__,
        "data": f"{job.data} (split {job.split}, {num_examples} examples)",
        "steps": summary["steps"],
        "batch": f"{job.train.batch_size} x {summary['world']} processes",
        "wall_time_s": round(summary["wall_s"], 1),
        "prepare_s": round(summary.get("prepare_s", 0.0), 1),
        "s_per_step": round(summary["s_per_step"], 4),
        "hardware": hardware(),
        "metrics": {"final_train_loss": summary["final_loss"]},
    }


def fit_and_save(
    job,
    loss: nn.Module,
    params: Sequence[nn.Parameter],
    make_batch: Callable[[list[int]], dict[str, torch.Tensor]],
    num_examples: int,
    model: nn.Module,
    config,
    *,
    d: Dist,
    resume: bool = False,
    prepare_s: float = 0.0,
    card: dict | Callable[[], dict] | None = None,
) -> dict:
    """Run `fit`, then save ``model`` with its card to ``job.out`` (rank 0); the last step of every job.

    Args:
        job: the job config (``train``, ``out``, ``data``, ``split``; stored in the checkpoint).
        loss: the module `fit` optimizes (``loss(**batch) -> scalar``).
        params: the parameters that train.
        make_batch: example indices → batch.
        num_examples: examples per epoch.
        model: what is saved (the trained part of ``loss`` with its frozen parts).
        config: the dataclass ``model`` is rebuilt from.
        d: the distributed context.
        resume: continue from ``job.out/checkpoint.pt``.
        prepare_s: seconds spent before training (rendering, caching), for the card.
        card: extra card entries (sources, pretraining objective…), or a function returning them after
            training (for what training changed, such as a learned γ).

    Returns:
        The summary of `fit` plus ``num_examples`` and ``prepare_s``.
    """
    from ..hub import config_to_dict, save_pretrained

    summary = fit(
        loss, params, make_batch, num_examples, job.train, job.out, d=d, resume=resume, job=config_to_dict(job)
    )
    summary.update(num_examples=num_examples, prepare_s=prepare_s)
    if d.main:
        extra = card() if callable(card) else card or {}
        save_pretrained(model.cpu(), config, job.out, {**model_card(job, summary, num_examples), **extra})
    barrier(d)
    return summary
