"""The base of both adapter jobs (``skeleton-adapters``, ``skinning-adapters``): a frozen backbone and `E_vis`.

Both stages load a trained backbone and the visual encoder, freeze them, compute their outputs once per
sample (`viprig.train.common.cached_features`, stamped by `feature_stamp`), train only the resampler and
the adapters on those cached features, and save the whole model with a card naming its sources
(`viprig.train.common.fit_and_save`). What differs, the features and the batches, lives in
`viprig.train.skeleton_adapters` and `viprig.train.skinning_adapters`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, TypeVar

from torch import nn

from .loop import TrainConfig

M = TypeVar("M", bound=nn.Module)


@dataclass
class AdapterJob:
    """Fields every adapter job has (subclasses give ``model`` its type and the defaults of the shipped recipe).

    Attributes:
        model: the prompted model's config; its ``backbone`` part is replaced by the loaded backbone's.
        train: optimization.
        backbone: folder of the trained backbone (frozen).
        visual: folder of the trained `VisualEncoder` (frozen; its config selects the embedded or DINOv2 backend).
        data: SynthRig folder.
        out: output folder (checkpoint, log, ``features.pt`` cache, final model).
        split: data split.
        max_samples: use only the first n samples (0: all).
        prompts_per_sample: perturbed ground-truth prompts cached per sample (different drawing noise).
    """

    model: Any = None
    train: TrainConfig = field(default_factory=TrainConfig)
    backbone: str = ""
    visual: str = "runs/visual-encoder"
    data: str = "data/synthrig"
    out: str = ""
    split: str = "train"
    max_samples: int = 0
    prompts_per_sample: int = 2


def load_frozen(job: AdapterJob, backbone_class: type[M]) -> tuple[M, nn.Module]:
    """The job's trained backbone and visual encoder, the encoder frozen (the backbone is frozen by its model).

    Args:
        job: the adapter job.
        backbone_class: `SkeletonBackbone` or `SkinningBackbone`.

    Returns:
        ``(backbone, visual_encoder)``.
    """
    from ..hub import load_pretrained
    from ..models.visual_encoder import VisualEncoder

    backbone = load_pretrained(backbone_class, job.backbone)
    visual = load_pretrained(VisualEncoder, job.visual).requires_grad_(False)
    return backbone, visual


def feature_stamp(job: AdapterJob, num_samples: int, **extra) -> dict:
    """What an adapter job's cached features depend on; a cache with another stamp is recomputed.

    Args:
        job: the adapter job (sources, data, seed and prompt count enter the stamp).
        num_samples: samples the features cover.
        **extra: the stage's own dependencies (point counts, flags that add entries…).

    Returns:
        The stamp.
    """
    return {
        "backbone": str(job.backbone), "visual": str(job.visual), "data": str(job.data), "n": num_samples,
        "seed": job.train.seed, "prompts": job.prompts_per_sample, **extra,
    }  # fmt: skip


def sources(job: AdapterJob, **extra) -> dict:
    """The card's ``sources`` entry: the frozen parts the adapters were trained on, plus ``extra``."""
    return {"sources": {"backbone": job.backbone, "visual_encoder": job.visual, **extra}}
