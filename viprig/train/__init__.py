"""Training jobs: ``python -m viprig.train JOB --config cfg.json --set key=value --data DIR --out DIR``.

Jobs: ``skeleton-backbone``, ``skeleton-adapters`` (`viprig.train.skeleton`), ``visual-encoder``
(`viprig.train.visual`), ``skinning-backbone``, ``skinning-adapters`` (`viprig.train.skinning`). The
shared loop (AdamW + OneCycle, checkpoints, logs, DDP) is `viprig.train.loop`.
"""

from .loop import TrainConfig, fit, init_distributed, job_config

JOBS = ("skeleton-backbone", "skeleton-adapters", "visual-encoder", "skinning-backbone", "skinning-adapters")

__all__ = ["JOBS", "TrainConfig", "fit", "init_distributed", "job_config"]
