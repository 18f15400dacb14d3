"""Paper Tables 1 and 3: skeleton generation with CD-J2J/J2B/B2B, failures and prompt-following."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

from tqdm import tqdm

from .. import metrics
from ..errors import RigError
from ..skeleton import Skeleton
from .cases import Case, by_kind
from .cases import kind_table as cases_kind_table

Method = Callable[[Case], Skeleton]


def evaluate(methods: dict[str, Method], cases: list[Case], desc: str) -> dict[str, dict]:
    """Run every method on every case. Failures (RigError) are counted, never dropped silently.

    Returns:
        ``{method: {"j2j","j2b","b2b","n","failures","follow","seconds"}}`` (CDs in percent), plus ``by_kind``
        (``{kind: aggregate}``) when the cases carry kinds (real rigs).
    """
    out = {}
    for name, fn in methods.items():
        results, follow, t0 = [], [], time.perf_counter()
        for case in tqdm(cases, desc=f"{desc}: {name}", leave=False):
            try:
                pred = fn(case)
            except RigError:
                results.append(None)
                follow.append(False)
                continue
            results.append(metrics.skeleton_cd(pred, case.skeleton))
            if len(case.variants) > 1:
                follow.append(metrics.prompt_following(pred, case.variants, case.target))
        agg = metrics.aggregate(results)
        if any(c.kind for c in cases):
            agg["by_kind"] = by_kind(results, cases)
        agg["follow"] = 100.0 * sum(follow) / len(follow) if follow else None
        agg["seconds"] = (time.perf_counter() - t0) / max(len(cases), 1)
        out[name] = agg
    return out


def table(results: dict[str, dict]) -> dict:
    """Rows in the paper's layout plus our failure and prompt-following columns."""
    rows = [
        [m, r.get("j2j"), r.get("j2b"), r.get("b2b"), r["failures"], r["n"], r.get("follow"), r["seconds"]]
        for m, r in results.items()
    ]
    cols = ["method", "CD-J2J %", "CD-J2B %", "CD-B2B %", "failures", "n", "prompt-following %", "s / mesh"]
    return {"columns": cols, "rows": rows}


def kind_table(results: dict[str, dict]) -> dict:
    """Rows per (kind, method) from `evaluate`'s ``by_kind``: CD-J2J, CD-J2B, CD-B2B."""
    return cases_kind_table(results, {"j2j": "CD-J2J %", "j2b": "CD-J2B %", "b2b": "CD-B2B %"})


def backbone_with_guidance(model):
    """``model``'s frozen backbone with fresh gated adapters: decoded under the guide, nothing learned.

    Fresh gated adapters (gates at zero) leave every logit exactly as the backbone's, whatever the prompt
    tokens; a fresh ``prefix`` resampler would not, its random tokens enter the decoder's input.
    """
    from ..models.skeleton_generator import SkeletonGenerator

    fields = {f.name: getattr(model.config, f.name) for f in dataclasses.fields(model.config)}
    fields.update(fusion="ca4", spatial=False, sketch_read=False)
    del fields["backbone"]
    return SkeletonGenerator.from_backbone(model.backbone, **fields).eval()
