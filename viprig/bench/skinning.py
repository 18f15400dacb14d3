"""Paper Tables 2 and 4: skinning with the ground-truth skeleton; edit locality of a rigidity repaint."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from tqdm import tqdm

from .. import metrics
from ..errors import RigError
from .cases import Case, by_kind
from .cases import kind_table as cases_kind_table

Method = Callable[[Case], np.ndarray]
OWNER_COLUMN = "strongest joint = GT"  # `metrics.strongest_joint_agreement`, a fraction


def kind_table(results: dict[str, dict]) -> dict:
    """Rows per (kind, method) from `evaluate`'s ``by_kind``: precision, recall, L1, strongest joint."""
    return cases_kind_table(results, {"precision": "precision", "recall": "recall", "l1": "L1", "owner": OWNER_COLUMN})


def evaluate(methods: dict[str, Method], cases: list[Case], desc: str) -> dict[str, dict]:
    """Precision / recall / L1 and the strongest-joint agreement (``owner``) of every method on every case (failures
    counted), and per kind (``by_kind``)."""
    out = {}
    for name, fn in methods.items():
        results, t0 = [], time.perf_counter()
        for case in tqdm(cases, desc=f"{desc}: {name}", leave=False):
            try:
                w = fn(case)
                owner = metrics.strongest_joint_agreement(w, case.weights)
                results.append({**metrics.skinning_prl(w, case.weights), "owner": owner})
            except RigError:
                results.append(None)
        agg = metrics.aggregate(results)
        if any(c.kind for c in cases):
            agg["by_kind"] = by_kind(results, cases)
        agg["seconds"] = (time.perf_counter() - t0) / max(len(cases), 1)
        out[name] = agg
    return out


def table(results: dict[str, dict]) -> dict:
    rows = [
        [m, r.get("precision"), r.get("recall"), r.get("l1"), r.get("owner"), r["failures"], r["n"], r["seconds"]]
        for m, r in results.items()
    ]
    return {"columns": ["method", "precision", "recall", "L1", OWNER_COLUMN, "failures", "n", "s / mesh"], "rows": rows}


def repaint_rigid(case: Case, weights: np.ndarray) -> tuple[np.ndarray, object, object]:
    """The edit of the edit-locality test: repaint the region of the most blended joint as rigid.

    As in the paper's result-guided editing, the map being edited is the rigidity map of the current
    weights (what the app shows). The region is the vertices whose strongest influence is that joint and
    that are transitional or flexible in that map, seen in the case's view. Both prompts are drawn the same
    way from the same levels, so they differ only in the region's pixels.

    Returns:
        (region mask (V,), the map before the edit, the map after it), the maps as prompt images.
    """
    from ..prompts import rigidity_levels
    from ..prompts.drawing import lift_rigidity, read_rigidity_drawing, rigidity_strokes
    from ..render import render

    levels = rigidity_levels(weights)
    seen = lift_rigidity(case.rigidity_prompt, case.mesh, case.view) >= 0
    owner = weights.argmax(1)
    soft = (levels > 0) & seen
    counts = np.bincount(owner[soft], minlength=weights.shape[1])
    j = int(counts.argmax())
    region = soft & (owner == j)
    new_levels = levels.copy()
    new_levels[region] = 0
    background = render(case.mesh, case.view)
    before, after = (
        read_rigidity_drawing(rigidity_strokes(case.mesh, lv, case.view), background=background)
        for lv in (levels, new_levels)
    )
    return region, before, after


def edit_locality(predict: Callable[[Case, object], np.ndarray], cases: list[Case]) -> dict:
    """Mean over cases of `metrics.edit_locality` when one region is repainted rigid.

    The current weights come from the case's rigidity prompt; the edit is then measured between the
    predictions for the map of those weights and for the same map with one region repainted
    (`repaint_rigid`), so nothing but the region differs between the two prompts.
    """
    rows = []
    for case in tqdm(cases, desc="edit locality", leave=False):
        region, map_before, map_after = repaint_rigid(case, predict(case, case.rigidity_prompt))
        if region.sum() < 10:
            continue
        rows.append(metrics.edit_locality(predict(case, map_before), predict(case, map_after), region))
    if not rows:
        raise RigError("No case had a repaintable region.")
    keys = rows[0].keys()
    agg = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    agg["n"] = len(rows)
    agg["share_meeting_targets"] = float(
        np.mean([(r["entropy_drop"] >= 0.5) and (r["outside_inside_ratio"] <= 0.1) for r in rows])
    )
    return agg


def fresh_adapters(model):
    """``model``'s frozen backbone with fresh (identity) adapters: with level matching, nothing learned."""
    from ..models.skinning_predictor import SkinningPredictor

    out = SkinningPredictor(model.config).eval()
    out.backbone.load_state_dict(model.backbone.state_dict())
    return out
