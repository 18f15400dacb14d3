"""Completion of partial drawings on SynthRig val characters: the lift, the shipped generator under the guide, with
the guide stepping aside once the drawing is placed (``PipelineConfig.guide_completes``), and free; optionally with
a pointer from a training checkpoint (``python -m viprig.train skeleton-pointer ...``).

Usage (from the repository root):

    python tools/eval_completion.py --start 180 --stop 240 --modes full,chains,side,fraction \\
        --methods lift,guided,complete,free [--pointer runs/skeleton-pointer-p/checkpoint.pt] [--out FILE.json]

Prints one JSON line per drop mode (``full``: the whole rig drawn), each method's mean CD-J2J (percent),
prompt-following, over-generated share and joint-count ratio; ``lift-bins`` is the lift with its joints snapped to
the nearest bin centres, what any token decode can at best place. Val characters only: never the test splits.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

FIELDS = ("j2j", "follow", "over", "joints", "failures")


def snapped(skeleton):
    """``skeleton`` with every joint moved to the nearest point a bin reads back at (`dequantize`'s points)."""
    from viprig.models.sketch_guidance import to_bin_space
    from viprig.skeleton import Skeleton
    from viprig.tokenizer import NUM_BINS, dequantize

    bins = np.clip(np.rint(to_bin_space(skeleton.joints)), 0, NUM_BINS - 1).astype(np.int64)
    return Skeleton(dequantize(bins), skeleton.parents, skeleton.names)


def methods(pointer: str | None) -> dict:
    """``{name: case -> Skeleton}`` for the shipped generator, its pointer replaced by ``pointer``'s when given."""
    import torch

    from viprig import load
    from viprig.bench import skeleton as sk
    from viprig.sketch import sketch_skeleton

    base = load()
    gen = base.skeleton_model
    if pointer is not None:
        gen.pointer.load_state_dict(torch.load(pointer, weights_only=False)["pointer"])
    completing = dataclasses.replace(base, config=dataclasses.replace(base.config, guide_completes=True))
    return {
        "lift": lambda c: sketch_skeleton(c.mesh, c.skeleton_prompt, c.view),
        "lift-bins": lambda c: snapped(sketch_skeleton(c.mesh, c.skeleton_prompt, c.view)),
        "guided": sk.prompted(base, gen, True),
        "complete": sk.prompted(completing, gen, True),
        "free": sk.prompted(base, gen, False),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--stop", type=int, default=30)
    p.add_argument("--modes", default="full,chains,side,fraction")
    p.add_argument("--methods", default="lift,guided,complete")
    p.add_argument("--pointer", default=None, help="a skeleton-pointer training checkpoint (default: the shipped one)")
    p.add_argument("--out", default=None, help="also write the results here (JSON)")
    args = p.parse_args()
    import torch

    from viprig.bench import skeleton as sk
    from viprig.bench.cases import synth_cases
    from viprig.bench.partial import partial_cases

    torch.set_num_threads(1)
    every = methods(args.pointer)
    chosen = {k: every[k] for k in args.methods.split(",")}
    raw = synth_cases("val", args.stop)[args.start :]
    out = {}
    for mode in args.modes.split(","):
        cases = [c.prepare() for c in raw] if mode == "full" else partial_cases(raw, mode, 0)[0]
        results = sk.evaluate(chosen, cases, mode)
        out[mode] = {k: {f: v.get(f) for f in FIELDS} for k, v in results.items()}
        print(json.dumps({"mode": mode, **out[mode]}), flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
