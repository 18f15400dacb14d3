"""Paper Tables 2 and 4: skinning with the ground-truth skeleton; edit locality of a rigidity repaint."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from tqdm import tqdm

from .. import metrics
from ..errors import RigError
from .cases import Case

Method = Callable[[Case], np.ndarray]


def evaluate(methods: dict[str, Method], cases: list[Case], desc: str) -> dict[str, dict]:
    """Precision / recall / L1 of every method on every case (failures counted)."""
    out = {}
    for name, fn in methods.items():
        results, t0 = [], time.perf_counter()
        for case in tqdm(cases, desc=f"{desc}: {name}", leave=False):
            try:
                results.append(metrics.skinning_prl(fn(case), case.weights))
            except RigError:
                results.append(None)
        agg = metrics.aggregate(results)
        agg["seconds"] = (time.perf_counter() - t0) / max(len(cases), 1)
        out[name] = agg
    return out


def table(results: dict[str, dict]) -> dict:
    rows = [
        [m, r.get("precision"), r.get("recall"), r.get("l1"), r["failures"], r["n"], r["seconds"]]
        for m, r in results.items()
    ]
    return {"columns": ["method", "precision", "recall", "L1", "failures", "n", "s / mesh"], "rows": rows}


def repaint_rigid(case: Case, weights: np.ndarray) -> tuple[np.ndarray, object]:
    """The edit of the edit-locality test: repaint the region of the most blended joint as rigid.

    The region is the vertices whose strongest influence is that joint and that are transitional or
    flexible in the current map, seen in the case's view. Returns (region mask (V,), new prompt image).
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
    prompt = read_rigidity_drawing(
        rigidity_strokes(case.mesh, new_levels, case.view), background=render(case.mesh, case.view)
    )
    return region, prompt


def edit_locality(predict: Callable[[Case, object], np.ndarray], cases: list[Case]) -> dict:
    """Mean over cases of `metrics.edit_locality` when one region is repainted rigid."""
    rows = []
    for case in tqdm(cases, desc="edit locality", leave=False):
        before = predict(case, case.rigidity_prompt)
        region, prompt = repaint_rigid(case, before)
        if region.sum() < 10:
            continue
        after = predict(case, prompt)
        rows.append(metrics.edit_locality(before, after, region))
    if not rows:
        raise RigError("No case had a repaintable region.")
    keys = rows[0].keys()
    agg = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    agg["n"] = len(rows)
    agg["share_meeting_targets"] = float(
        np.mean([(r["entropy_drop"] >= 0.5) and (r["outside_inside_ratio"] <= 0.1) for r in rows])
    )
    return agg
