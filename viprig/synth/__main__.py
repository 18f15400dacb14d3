"""Command line: ``python -m viprig.synth --out DIR --n N --split train|val|test|zeroshot --workers 2``."""

from __future__ import annotations

import argparse

from .character import SPLITS, split_seeds
from .dataset import STYLES_PER_VARIANT, write_shards


def main(argv: list[str] | None = None) -> None:
    """Generate ``--n`` characters of a split into ``.npz`` shards plus ``meta.json``."""
    ap = argparse.ArgumentParser(prog="python -m viprig.synth", description="Generate SynthRig shards.")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--n", type=int, required=True, help="number of characters")
    ap.add_argument("--split", choices=list(SPLITS), default="train")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--shard-size", type=int, default=25)
    ap.add_argument("--styles-per-variant", type=int, default=STYLES_PER_VARIANT)
    ap.add_argument("--offset", type=int, default=0, help="skip the split's first OFFSET seeds")
    args = ap.parse_args(argv)
    seeds = split_seeds(args.split, args.offset + args.n)[args.offset :]
    meta = write_shards(
        args.out, seeds, workers=args.workers, shard_size=args.shard_size, styles_per_variant=args.styles_per_variant
    )
    print(
        f"{meta['num_characters']} characters in {len(meta['shards'])} shards, "
        f"{meta['wall_seconds']:.1f} s ({meta['characters_per_second']:.2f} characters/s) -> {args.out}"
    )


if __name__ == "__main__":
    main()
