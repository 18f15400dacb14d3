"""Choose the sketch pointer's decoding sharpness on SynthRig val (issue 18), after the pointer has trained.

    python -m viprig.train.pointer_sharpness WEIGHTS --grid 1 2 3 4 --n-val 40 --out runs/skeleton-pointer-sharp

Teacher forcing fits the pointer's copy gate to hedge; greedy decoding needs it sharper (`SketchPointer`).
This decodes ``n_val`` validation characters freely (the prompt, no guide: only the learned path reads the
drawing) at every sharpness of the grid, keeps the one with the lowest mean CD-J2J that over-generates no
more often than no sharpening (`best_sharpness`), and saves the generator with it in its config. Validation
characters are neither trained on nor in the test sets, so the choice is the recipe's, not the benchmark's.
Greedy decoding is deterministic: the same weights and grid give the same choice.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def sharpness_table(base, generator, cases: list, grid: list[float]) -> list[dict]:
    """Free decoding of ``cases`` by ``generator`` at each sharpness of ``grid``.

    Args:
        base: the `viprig.Rigger` whose visual encoder and pipeline options are used.
        generator: a `SkeletonGenerator` with a pointer (its sharpness is restored afterwards).
        cases: prepared `viprig.bench.cases.Case` objects with more than one variant.
        grid: sharpness values to try.

    Returns:
        One row per value: ``{"sharpness", "j2j", "follow", "failures", "seconds", "over"}`` (`evaluate`'s).
    """
    from ..bench import skeleton as sk

    if generator.pointer is None:
        raise ValueError("This generator has no sketch pointer to sharpen.")
    kept, rows = generator.pointer.sharpness, []
    try:
        for s in grid:
            generator.pointer.sharpness = float(s)
            r = sk.evaluate({"free": sk.prompted(base, generator, False)}, cases, f"sharpness {s:g}")["free"]
            rows.append({"sharpness": float(s), **{k: r[k] for k in ("j2j", "follow", "failures", "seconds", "over")}})
            print(rows[-1], flush=True)
    finally:
        generator.pointer.sharpness = kept
    return rows


def best_sharpness(rows: list[dict]) -> float:
    """The grid value with the lowest mean CD-J2J among those that over-generate no more often than sharpness 1
    (when the grid has it): Chamfer distances barely see extra joints, so a gain there must not buy more of them.
    Failures count first; ties go to the higher prompt-following."""
    base = next((r["over"] for r in rows if r["sharpness"] == 1.0), float("inf"))
    ok = [r for r in rows if r["over"] <= base] or rows
    return min(ok, key=lambda r: (r["failures"], r["j2j"], -(r["follow"] or 0.0)))["sharpness"]


def main() -> None:
    from .. import load
    from ..bench.cases import synth_cases
    from ..hub import save_pretrained

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("weights", help="checkpoints folder (as for viprig.load) whose skeleton generator is sharpened")
    p.add_argument("--grid", type=float, nargs="+", required=True, help="sharpness values to try")
    p.add_argument("--n-val", type=int, default=40, help="SynthRig val characters decoded per value")
    p.add_argument("--out", required=True, help="folder for the generator with the chosen sharpness + its table")
    args = p.parse_args()

    base = load(args.weights)
    gen = base.skeleton_model
    cases = [c.prepare() for c in synth_cases("val", args.n_val)]
    rows = sharpness_table(base, gen, cases, args.grid)
    best = best_sharpness(rows)
    gen.set_pointer_sharpness(best)
    out = Path(args.out)
    card = {"summary": f"pointer sharpness {best:g} chosen on {len(cases)} SynthRig val characters, free decoding",
            "sharpness_table": rows, "command": " ".join(["python -m viprig.train.pointer_sharpness", args.weights,
            "--grid", *map(str, args.grid), "--n-val", str(args.n_val), "--out", args.out])}  # fmt: skip
    save_pretrained(gen, gen.config, out, card=card)
    (out / "sharpness.json").write_text(json.dumps(card, indent=1) + "\n")
    print(f"chose sharpness {best:g}; saved to {out}")


if __name__ == "__main__":
    main()
