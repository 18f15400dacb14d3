"""Markdown statistics of a SynthRig shard directory: ``python -m viprig.synth.stats DIR``."""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np


def _hist(values: list[int], edges: list[int]) -> str:
    counts = np.histogram(values, bins=edges)[0]
    return " · ".join(f"{lo}–{hi - 1}: {c}" for lo, hi, c in zip(edges[:-1], edges[1:], counts) if c)


def stats_markdown(directory: str | Path) -> str:
    """Family counts, faces min/median/max, joints per variant kind and throughput, as markdown."""
    meta = json.loads((Path(directory) / "meta.json").read_text())
    recs = meta["characters"]
    faces = np.array([r["faces"] for r in recs])
    verts = np.array([r["vertices"] for r in recs])
    fam = Counter(r["family"] for r in recs)
    joints: dict[str, list[int]] = defaultdict(list)
    for r in recs:
        for name, j in r["variants"].items():
            joints[name].append(j)
    nvar = [len(r["variants"]) for r in recs]
    secs = np.array([r["seconds"] for r in recs])
    lines = [
        f"**{meta['num_characters']} characters**, splits {', '.join(meta['splits'])}, seeds "
        f"{meta['seeds'][0]}–{meta['seeds'][1]}, {len(meta['shards'])} shards, "
        f"{meta['styles_per_variant']} styles stored per variant.",
        "",
        "| family | characters |",
        "|---|---|",
        *[f"| {k} | {v} |" for k, v in sorted(fam.items())],
        "",
        f"Faces: min {faces.min()}, median {int(np.median(faces))}, max {faces.max()}; "
        f"vertices: min {verts.min()}, median {int(np.median(verts))}, max {verts.max()}.",
        f"Variants per character: {dict(sorted(Counter(nvar).items()))}; samples (character, variant, style): "
        f"{sum(nvar) * meta['styles_per_variant']}.",
        f"Characters with accessories: {sum(r['accessory_vertices'] > 0 for r in recs)}.",
        "",
        "| variant kind | count | joints min / median / max | histogram |",
        "|---|---|---|---|",
    ]
    edges = [1, 10, 20, 30, 40, 50, 60, 80, 100, 150, 257]
    for name in sorted(joints, key=lambda n: (-len(joints[n]), n)):
        j = joints[name]
        lines.append(f"| {name} | {len(j)} | {min(j)} / {int(np.median(j))} / {max(j)} | {_hist(j, edges)} |")
    lines += [
        "",
        f"Generation: {meta['wall_seconds']:.1f} s wall with {meta['workers']} worker(s) = "
        f"{meta['characters_per_second']:.2f} characters/s; per character (one process, all variants and "
        f"stored weights, shard writing excluded) median {np.median(secs) * 1000:.0f} ms, "
        f"mean {secs.mean() * 1000:.0f} ms = {1 / secs.mean():.2f} characters/s per process.",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("directory")
    print(stats_markdown(ap.parse_args(argv).directory))


if __name__ == "__main__":
    main()
