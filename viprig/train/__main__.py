"""CLI: ``python -m viprig.train [JOB] --config configs/NAME.json [--set key=value ...] [--data DIR] [--out DIR]
[--resume]``.

The job comes from the recipe's ``"job"`` key when JOB is left out; without ``--config`` a job runs its
defaults, which are its shipped recipe. Multi-process: ``torchrun --nproc_per_node=N -m viprig.train ...``
(gloo on CPU, NCCL on GPU).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from . import JOBS


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m viprig.train``."""
    p = argparse.ArgumentParser(prog="python -m viprig.train", description=__doc__)
    p.add_argument("job", nargs="?", choices=JOBS, help="the job (default: the recipe's 'job')")
    p.add_argument("--config", help="recipe file: JSON of the job's fields (nested sections: model, train, ...)")
    p.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="override config fields, e.g. train.steps=20 model.dim=96")  # fmt: skip
    p.add_argument("--data", help="dataset folder (overrides the config's data)")
    p.add_argument("--out", help="output folder (overrides the config's out)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    return p


def main(argv: list[str] | None = None) -> dict:
    """Run one training job from the command line.

    Args:
        argv: the arguments (default: ``sys.argv[1:]``).

    Returns:
        The job's training summary (also printed as JSON by rank 0).
    """
    from .recipes import load_job

    args = build_parser().parse_args(argv)
    kind, cfg = load_job(args.config, args.set, job=args.job, data=args.data, out=args.out)
    summary = kind.run(cfg, resume=args.resume)
    if summary is not None and int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(summary, default=str))
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
