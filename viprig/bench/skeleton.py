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

BACKBONE = "backbone alone (UniRig-style, no prompt)"
LIFT = "sketch lift (geometry only, no learning)"
GUIDE_ALONE = "backbone + sketch guidance (nothing learned)"
SHIPPED = "ViP-Rig (shipped)"
SHIPPED_FREE = "ViP-Rig (shipped) without sketch guidance"


def evaluate(methods: dict[str, Method], cases: list[Case], desc: str) -> dict[str, dict]:
    """Run every method on every case. Failures (RigError) are counted, never dropped silently.

    Returns:
        ``{method: {"j2j","j2b","b2b","n","failures","follow","over","joints","seconds"}}`` (CDs in percent;
        ``over``: % of the skeletons with more than 1.5× the true joint count, which Chamfer distances barely
        see; ``joints``: mean ratio of joint counts, predicted / true), plus ``by_kind`` (``{kind: aggregate}``)
        when the cases carry kinds (real rigs).
    """
    out = {}
    for name, fn in methods.items():
        results, follow, ratio, t0 = [], [], [], time.perf_counter()
        for case in tqdm(cases, desc=f"{desc}: {name}", leave=False):
            try:
                pred = fn(case)
            except RigError:
                results.append(None)
                follow.append(False)
                continue
            results.append(metrics.skeleton_cd(pred, case.skeleton))
            ratio.append(pred.num_joints / case.skeleton.num_joints)
            if len(case.variants) > 1:
                follow.append(metrics.prompt_following(pred, case.variants, case.target))
        agg = metrics.aggregate(results)
        if any(c.kind for c in cases):
            agg["by_kind"] = by_kind(results, cases)
        agg["follow"] = 100.0 * sum(follow) / len(follow) if follow else None
        agg["over"] = 100.0 * sum(r > 1.5 for r in ratio) / len(ratio) if ratio else None
        agg["joints"] = sum(ratio) / len(ratio) if ratio else None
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


def count_table(results: dict[str, dict]) -> dict:
    """Rows of joint counts: how often each method over-generates, which the Chamfer columns barely show."""
    rows = [[m, r.get("over"), r.get("joints"), r["n"]] for m, r in results.items()]
    cols = ["method", "over-generated % (> 1.5× the true joints)", "joints / true joints", "n"]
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


def prompted(base, model, guided: bool) -> Method:
    """``model`` decoding each case's skeletal prompt in its view, with or without the sketch guide.

    Args:
        base: the `viprig.Rigger` whose visual encoder and pipeline options (guide spreads, joint cap) are used.
        model: a `SkeletonGenerator`.
        guided: decode under sketch guidance.

    Returns:
        A method for `evaluate`.
    """
    from ..pipeline import Rigger

    r = Rigger(skeleton_model=model, visual_encoder=base.visual_encoder,
               config=dataclasses.replace(base.config, sketch_guidance=guided))  # fmt: skip
    return lambda c: r.generate_skeleton(c.mesh, c.skeleton_prompt, c.view)


def reference_methods(base) -> dict[str, Method]:
    """The rows with nothing learned in the prompt path: the backbone alone, the lift, the backbone under the guide.

    Args:
        base: the `viprig.Rigger` with the benchmarked skeleton weights.

    Returns:
        ``{row name: method}`` in the tables' order.
    """
    from ..pipeline import Rigger
    from ..sketch import sketch_skeleton

    backbone_only = Rigger(skeleton_model=base.skeleton_model, visual_encoder=base.visual_encoder)
    return {
        BACKBONE: lambda c: backbone_only.generate_skeleton(c.mesh, view=c.view),
        LIFT: lambda c: sketch_skeleton(c.mesh, c.skeleton_prompt, c.view),
        GUIDE_ALONE: prompted(base, backbone_with_guidance(base.skeleton_model), True),
    }


def shipped_methods(base) -> dict[str, Method]:
    """The shipped generator as the pipeline uses it, and without the guide too when it is used with one.

    Args:
        base: the `viprig.Rigger` with the benchmarked skeleton weights and their `PipelineConfig`.

    Returns:
        ``{row name: method}``.
    """
    out = {SHIPPED: prompted(base, base.skeleton_model, base.config.sketch_guidance)}
    if base.config.sketch_guidance:
        out[SHIPPED_FREE] = prompted(base, base.skeleton_model, False)
    return out
