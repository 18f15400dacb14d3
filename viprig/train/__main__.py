"""CLI: ``python -m viprig.train JOB [--config cfg.json] [--set key=value ...] [--data DIR] [--out DIR] [--resume]``.

Multi-process: ``torchrun --nproc_per_node=N -m viprig.train JOB ...`` (gloo on CPU, NCCL on GPU).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys

from . import JOBS

# job -> module with main(job, args); imported lazily so one job's dependencies never block another
_MODULES = {
    "skeleton-backbone": "viprig.train.skeleton",
    "skeleton-adapters": "viprig.train.skeleton",
    "visual-encoder": "viprig.train.visual",
    "skinning-backbone": "viprig.train.skinning",
    "skinning-adapters": "viprig.train.skinning",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m viprig.train", description=__doc__)
    p.add_argument("job", choices=JOBS)
    p.add_argument("--config", help="JSON file of job config fields (nested sections: model, train, ...)")
    p.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="override config fields, e.g. train.steps=20 model.dim=96")  # fmt: skip
    p.add_argument("--data", help="dataset folder (overrides the config's data)")
    p.add_argument("--out", help="output folder (overrides the config's out)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    return p


def main(argv: list[str] | None = None) -> dict:
    args = build_parser().parse_args(argv)
    module = importlib.import_module(_MODULES[args.job])
    summary = module.main(args.job, args)
    if summary is not None and int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(summary, default=str))
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
