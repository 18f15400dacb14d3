"""Choose how far the skinning backbone's network may override its prior, on real-train val (issue 19).

    python -m viprig.train.skin_temperature runs/skinning-backbone-heat --grid 1 0.5 0.35 0.25 \
        --out runs/skinning-backbone-heat-t

The head is ``softmax(γ · cos − s · d)``: the cosine term is the network, ``−s · d`` the prior. γ is learnable
while the backbone trains, but it is one scalar among a million weights and barely moves (10.24 → 10.24 over
700 steps), and on the training rigs a sharp network term fits. On rigs of packs training never saw it
overrides the prior too hard: with the bone-heat prior, γ × 1 scores L1 0.633 on real-train val, bone heat
alone 0.609, γ × 0.35 0.582. So γ is chosen here, after training, as `viprig.train.pointer_sharpness` chooses
the pointer's sharpness: each factor of the grid scales γ, the real-train val rigs (whole packs no training rig
shares; never the 21 public test rigs) are skinned unprompted with the Rigger's defaults, and the factor with
the lowest mean L1 is kept (ties: the larger factor, the less changed). The backbone is saved with γ scaled and
the table in its card. Deterministic: the same weights and grid give the same choice.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def temperature_table(backbone, cases: list, grid: list[float]) -> list[dict]:
    """Unprompted skinning of ``cases`` with γ scaled by each factor of ``grid`` (γ is restored afterwards).

    Args:
        backbone: a `SkinningBackbone`.
        cases: `viprig.bench.cases.Case` objects with ground-truth weights.
        grid: factors to try.

    Returns:
        One row per factor: ``{"factor", "gamma", "precision", "recall", "l1", "per_kind"}``.
    """
    import torch

    from .. import metrics
    from ..bench.cases import by_kind
    from ..pipeline import Rigger

    kept, rows = backbone.logit_scale.detach().clone(), []
    rigger = Rigger(skinning_model=backbone)
    try:
        for f in grid:
            with torch.no_grad():
                backbone.logit_scale.copy_(kept * f)
            res = [metrics.skinning_prl(rigger.predict_skinning(c.mesh, c.skeleton), c.weights) for c in cases]
            agg = metrics.aggregate(res)
            kinds = {k: round(v["l1"], 4) for k, v in by_kind(res, cases).items()}
            scores = {k: round(agg[k], 4) for k in ("precision", "recall", "l1")}
            rows.append({"factor": float(f), "gamma": float(backbone.gamma.detach()), **scores, "per_kind": kinds})
            print(rows[-1], flush=True)
    finally:
        with torch.no_grad():
            backbone.logit_scale.copy_(kept)
    return rows


def best_factor(rows: list[dict]) -> float:
    """The factor with the lowest mean L1; ties go to the larger factor (the trained γ changed least)."""
    return min(rows, key=lambda r: (r["l1"], -r["factor"]))["factor"]


def main() -> None:
    import torch

    from ..bench.cases import real_train_cases
    from ..hub import load_pretrained, read_config, save_pretrained
    from ..models.skinning_backbone import SkinningBackbone

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("backbone", help="a trained skinning-backbone folder")
    p.add_argument("--grid", type=float, nargs="+", required=True, help="factors of γ to try")
    p.add_argument("--out", required=True, help="folder for the backbone with the chosen γ + its table")
    args = p.parse_args()

    backbone = load_pretrained(SkinningBackbone, args.backbone).eval()
    cases = real_train_cases("val")
    rows = temperature_table(backbone, cases, args.grid)
    best = best_factor(rows)
    with torch.no_grad():
        backbone.logit_scale.mul_(best)
    card = dict(read_config(args.backbone).get("card", {}))
    card["gamma_calibration"] = {
        "factor": best, "gamma": float(backbone.gamma.detach()), "chosen_on": f"{len(cases)} real-train val rigs",
        "table": json.dumps([{k: r[k] for k in ("factor", "l1", "recall")} for r in rows]),
        "command": " ".join(["python -m viprig.train.skin_temperature", args.backbone, "--grid",
                             *map(str, args.grid), "--out", args.out]),
    }  # fmt: skip
    out = Path(args.out)
    save_pretrained(backbone, backbone.config, out, card=card)
    (out / "temperature.json").write_text(json.dumps(rows, indent=1) + "\n")
    print(f"chose γ × {best:g} (γ = {float(backbone.gamma.detach()):.3f}); saved to {out}")


if __name__ == "__main__":
    main()
