"""Training jobs: ``python -m viprig.train --config configs/NAME.json [--set key=value ...] [--resume]``.

Jobs: ``visual-encoder`` (`viprig.train.visual`), ``skeleton-backbone`` (`viprig.train.skeleton`),
``skeleton-adapters`` (`viprig.train.skeleton_adapters`), ``skinning-backbone`` (`viprig.train.skinning`),
``skinning-adapters`` (`viprig.train.skinning_adapters`), ``skeleton-pointer``
(`viprig.train.skeleton_pointer`, fitted by `viprig.train.pointer_fit`). Recipes (``configs/*.json``) are loaded by
`viprig.train.recipes`; both adapter jobs build on `viprig.train.adapters`, every job on
`viprig.train.common` and the shared loop (AdamW + OneCycle, checkpoints, logs, DDP) in `viprig.train.loop`.
"""

JOBS = (
    "visual-encoder",
    "skeleton-backbone",
    "skeleton-adapters",
    "skinning-backbone",
    "skinning-adapters",
    "skeleton-pointer",
)

from .loop import TrainConfig, fit, init_distributed, job_config  # noqa: E402

__all__ = ["JOBS", "TrainConfig", "fit", "init_distributed", "job_config"]
