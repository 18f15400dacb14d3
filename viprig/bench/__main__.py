"""`python -m viprig.bench [all|skeleton|skinning|speed|paper|prompt-path]`: write docs/RESULTS.md and results.json.

Checkpoints come from ``--weights`` (the shipped ones by default); the ablation variants, trained with
the same budget, from ``--ablations DIR`` holding ``skeleton-{prefix,ca4,ca2,full}/`` and
``skinning-{explicit,no_point,no_joint,full}/`` model folders, plus our deviations from the paper when
present: ``skeleton-spatial/`` and ``skeleton-sketch_read/`` (full fusion with spatial anchors, and with
the sketch read too), ``skinning-pixel/``, ``skinning-explicit_pixel/`` and ``skinning-sharp_repaints/``
(spatial full / explicit with pixel read, and trained on sharp repaints). ``--shipped`` adds a row for
the shipped weights when they were trained apart from the ablations (longer, for instance).

Level matching and sketch guidance learn nothing (`PipelineConfig` options), so every learned row is
measured without them, and beside it: each paper skinning variant with level matching, the paper's
``full`` skeleton generator with the guide, the shipped models without them, and the bare backbones
with them. When the ablations were trained on another backbone than the shipped one, that backbone
alone gets a row too.

``prompt-path`` scores held-out characters' rigs teacher-forced under their own prompt, another variant's and a blank
one (`viprig.bench.prompt_path`): whether the learned prompt path reads the strokes, with no decoding rule in between.
``--backbone`` / ``--generator`` add rows for saved models that are not shipped (a retrained backbone, say).

``skeleton --partial`` draws each prompt from part of the rig instead (`viprig.bench.partial`) and scores it
against the whole rig, in a section of its own.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from .report import record, record_rows  # noqa: E402

REAL_VAL = "real-train val (unseen packs)"  # ../shared/real-rigs-train split "val": never trained or tuned on
FUSIONS = ("prefix", "ca4", "ca2", "full", "spatial", "sketch_read")
INJECTIONS = ("explicit", "no_point", "no_joint", "full", "pixel", "explicit_pixel", "sharp_repaints")
LABELS = {  # our deviations from the paper (retired ones, with the runs that measured them: docs/DEVIATIONS.md)
    "spatial": "full + spatial anchors",
    "sketch_read": "full + spatial anchors + sketch read",
    "pixel": "full + pixel read",
    "explicit_pixel": "explicit + pixel read",
    "sharp_repaints": "explicit + pixel read, sharp repaints",
}


def _load_variants(root: Path, stage: str, names: tuple[str, ...]):
    from ..hub import load_pretrained
    from ..models.skeleton_generator import SkeletonGenerator
    from ..models.skinning_predictor import SkinningPredictor

    cls = SkeletonGenerator if stage == "skeleton" else SkinningPredictor
    found = {}
    for n in names:
        d = root / f"{stage}-{n}"
        if (d / "model.safetensors").is_file():
            found[n] = load_pretrained(cls, d)
    return found


def _splits(args, *, real_val: bool = True, prepare: bool = True) -> dict:
    """The benchmark's splits: SynthRig test and zero-shot (unless ``--real-only``), the 21 real rigs, and the
    real-train val split when ``real_val``; with their prompts when ``prepare``."""
    from .cases import real_cases, real_train_cases, synth_cases

    out = {} if args.real_only else {
        "SynthRig test": synth_cases("test", args.n_test),
        "zero-shot families": synth_cases("zeroshot", args.n_zeroshot),
    }  # fmt: skip
    out["real artist rigs"] = real_cases()
    if real_val:
        out[REAL_VAL] = real_train_cases("val")
    for cases in out.values() if prepare else ():
        for c in cases:
            c.prepare()
    return out


def _with_kinds(module, methods: dict, splits: dict) -> dict:
    """One table per split, and for splits of real rigs a per-kind table beside it (same runs, regrouped)."""
    tables = {}
    for name, cases in splits.items():
        results = module.evaluate(methods, cases, name)
        tables[name] = module.table(results)
        if hasattr(module, "count_table"):
            tables[f"{name}, joint counts"] = module.count_table(results)
        if any(c.kind for c in cases):
            tables[f"{name}, per kind"] = module.kind_table(results)
    return tables


def run_skeleton(args, splits) -> None:
    from .. import load
    from ..pipeline import Rigger, load_skeleton_model
    from . import skeleton as sk

    base = load(args.weights)
    if base.skeleton_model is None:
        raise SystemExit("no skeleton weights to benchmark")
    methods = sk.reference_methods(base)
    variants = _load_variants(Path(args.ablations), "skeleton", FUSIONS)
    ref = base.skeleton_model.backbone.state_dict()
    if any(any(not v.backbone.state_dict()[k].equal(t) for k, t in ref.items()) for v in variants.values()):
        ablation_bb = Rigger(skeleton_model=next(iter(variants.values())), visual_encoder=base.visual_encoder)
        methods["backbone alone (the ablation rows' backbone)"] = lambda c: ablation_bb.generate_skeleton(
            c.mesh, view=c.view
        )
    for name, model in variants.items():  # as trained: the learned prompt path alone
        methods[f"ViP-Rig {LABELS.get(name, name)}"] = sk.prompted(base, model, False)
        if name == "full":
            methods["ViP-Rig full + sketch guidance"] = sk.prompted(base, model, True)
    for folder in _folders(args.backbone, "skeleton-backbone"):  # other backbones alone (auto rig), e.g. real data
        other = Rigger(skeleton_model=load_skeleton_model(folder), visual_encoder=base.visual_encoder)
        methods[f"backbone alone: {Path(folder).name}"] = lambda c, r=other: r.generate_skeleton(c.mesh, view=c.view)
    for folder in _folders(args.generator, "skeleton-generator"):  # other trained generators, free and guided
        gen = load_skeleton_model(folder)
        methods[f"ViP-Rig {Path(folder).name}"] = sk.prompted(base, gen, False)
        methods[f"ViP-Rig {Path(folder).name} + sketch guidance"] = sk.prompted(base, gen, True)
    if args.shipped or not any(m.startswith("ViP-Rig") for m in methods):
        methods.update(sk.shipped_methods(base))
    if args.only:
        methods = {k: m for k, m in methods.items() if any(o in k for o in args.only)}
        if not methods:
            raise SystemExit(f"no skeleton row matches --only {args.only}")
    tables = _with_kinds(sk, methods, splits)
    section = args.record_as or ("skeleton, real rigs" if args.real_only else "skeleton")
    if args.only:
        record_rows(section, tables)
    else:
        record(section, tables, notes=args.note)


def _folders(folders: list[str], kind: str) -> list[str]:
    """The ``--backbone`` / ``--generator`` folders whose saved model is of ``kind`` (each stage takes its own)."""
    from ..hub import read_config

    return [f for f in folders if read_config(f)["kind"] == kind]


def run_prompt_path(args) -> None:
    """Teacher-forced counterfactuals of the stage-1 prompt path on SynthRig val characters (`prompt_path`)."""
    from .. import load
    from ..pipeline import Rigger, load_skeleton_model
    from . import prompt_path as pp
    from .cases import synth_cases

    base = load(args.weights)
    if args.stage != 2:
        riggers = {"ViP-Rig (shipped)": base}
        for folder in _folders(args.generator, "skeleton-generator"):
            riggers[f"ViP-Rig {Path(folder).name}"] = Rigger(skeleton_model=load_skeleton_model(folder),
                                                             visual_encoder=base.visual_encoder)  # fmt: skip
        cases = synth_cases("val", args.n_val)
        section = args.record_as or "skeleton, prompt path"
        record(section, {"SynthRig val": pp.table(pp.evaluate(riggers, cases, "val"))}, notes=args.note)
    if args.stage == 1 or args.record_as is not None:
        return
    if base.skinning_model is not None and base.visual_encoder is not None:  # stage 2 alone
        from tqdm import tqdm

        from ..synth import generate_character, split_seeds

        alone = replace(base, config=replace(base.config, level_match=False))
        rows = [pp.skinning_case_l1(alone, generate_character(s), variant=s) for s in
                tqdm(split_seeds("val", args.n_val), desc="skinning counterfactual", leave=False)]  # fmt: skip
        note = (
            "The shipped skinning predictor with level matching off (the learned prompt path alone): each val "
            "character's rig, L1 to weight style 0 under its own painting, another style's, and none."
        )
        record("skinning, prompt path", {"SynthRig val": pp.skinning_table(rows)},
               notes=[note, *(args.note if args.stage == 2 else [])])  # fmt: skip


def run_skinning(args, splits) -> None:
    from .. import load
    from ..baselines import bone_heat_weights, geodesic_prior, gvb_weights, prior_weights
    from ..hub import load_pretrained
    from ..models.skinning_backbone import SkinningBackbone
    from ..models.skinning_predictor import VARIANTS
    from ..pipeline import Rigger
    from . import skinning as skn

    base = load(args.weights)
    if base.skinning_model is None:
        raise SystemExit("no skinning weights to benchmark")
    backbone = getattr(base.skinning_model, "backbone", base.skinning_model)
    backbone_only = Rigger(skinning_model=backbone)
    methods = {
        "bone heat (Pinocchio)": lambda c: bone_heat_weights(c.mesh.vertices, c.mesh.faces, c.skeleton),
        "geodesic voxel binding": lambda c: gvb_weights(c.mesh.vertices, c.mesh.faces, c.skeleton),
        "volumetric geodesic prior alone (softmax)": lambda c: prior_weights(
            geodesic_prior(c.mesh.vertices, c.mesh.faces, c.skeleton)
        ),
        "backbone alone (Puppeteer-style, no prompt)": lambda c: backbone_only.predict_skinning(c.mesh, c.skeleton),
    }
    for folder in _folders(args.backbone, "skinning-backbone"):  # other skinning backbones alone (e.g. prior)
        other = Rigger(skinning_model=load_pretrained(SkinningBackbone, folder))
        methods[f"backbone alone: {Path(folder).name}"] = lambda c, r=other: r.predict_skinning(c.mesh, c.skeleton)
    riggers = {}
    models = {}  # label -> (model, level matching on)
    for name, model in _load_variants(Path(args.ablations), "skinning", INJECTIONS).items():
        models[LABELS.get(name, name)] = (model, False)
        if name in VARIANTS:  # level matching is a step after any network: the paper's variants with it too
            models[f"{name} + level match"] = (model, True)
    shipped = base.skinning_model
    if args.shipped or not models:
        models["(shipped)"] = (shipped, base.config.level_match)
        if base.config.level_match:  # what it adds, and what it does with nothing learned
            models["(shipped) without level match"] = (shipped, False)
            models["backbone + level match (no learning)"] = (skn.fresh_adapters(shipped), True)
    for label, (model, matched) in models.items():
        config = replace(base.config, level_match=matched)
        riggers[label] = r = Rigger(skinning_model=model, visual_encoder=base.visual_encoder, config=config)
        methods[label if label.startswith("backbone") else f"ViP-Rig {label}"] = lambda c, r=r: r.predict_skinning(
            c.mesh, c.skeleton, c.rigidity_prompt, c.view
        )
    tables = _with_kinds(skn, methods, splits)
    if args.real_only:
        record("skinning, real rigs", tables, notes=args.note)
        return
    rows = []
    for name, r in riggers.items():
        loc = skn.edit_locality(
            lambda c, p, r=r: r.predict_skinning(c.mesh, c.skeleton, p, c.view),
            splits["SynthRig test"][: args.n_edit],
        )
        rows.append(
            [name, loc["entropy_before"], loc["entropy_after"], loc["entropy_drop"], loc["l1_inside"],
             loc["l1_outside"], loc["outside_inside_ratio"], loc["share_meeting_targets"], loc["n"]]
        )  # fmt: skip
    tables["edit locality (SynthRig test, one region repainted rigid)"] = {
        "columns": ["variant", "H inside before", "H inside after", "H drop", "L1 inside", "L1 outside",
                    "outside / inside", "share meeting both targets", "n"],
        "rows": rows,
    }  # fmt: skip
    record("skinning", tables, notes=args.note)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m viprig.bench", description=__doc__)
    p.add_argument(
        "section", nargs="?", default="all", choices=["all", "skeleton", "skinning", "speed", "paper", "prompt-path"]
    )
    p.add_argument("--weights", default=None, help="checkpoint folder (default: assets/checkpoints)")
    p.add_argument("--ablations", default="runs/ablations", help="folder of same-budget ablation variants")
    p.add_argument("--n-test", type=int, default=200)
    p.add_argument("--n-zeroshot", type=int, default=100)
    p.add_argument("--n-edit", type=int, default=40)
    p.add_argument("--n-val", type=int, default=100, help="prompt-path: SynthRig val characters")
    p.add_argument("--shipped", action="store_true", help="add a row for the shipped weights next to the ablations")
    p.add_argument("--note", action="append", default=[], help="a line to print under the section")
    p.add_argument(
        "--real-only", action="store_true",
        help="skeleton / skinning: the real-rig splits alone (21 artist rigs, real-train val), in the section "
        "'skeleton, real rigs' / 'skinning, real rigs'",
    )  # fmt: skip
    p.add_argument(
        "--backbone", action="append", default=[],
        help="also a row for this saved backbone alone (a skeleton-backbone folder for 'skeleton', a skinning-backbone "
        "folder for 'skinning')",
    )  # fmt: skip
    p.add_argument(
        "--generator", action="append", default=[],
        help="skeleton / prompt-path: also rows for this saved skeleton-generator folder (free and guided)",
    )  # fmt: skip
    p.add_argument(
        "--partial", action="store_true",
        help="skeleton only: prompts drawn from part of the rig, scored against all of it (section "
        "'skeleton, partial drawings'; SynthRig test, zero-shot and the 21 artist rigs)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="--partial: seed of the drop modes")
    p.add_argument(
        "--record-as", default=None, metavar="SECTION",
        help="skeleton (also with --partial) / prompt-path: record under this section instead of the command's own, "
        "leaving that one as it is (e.g. the fusion variants retrained under another recipe); prompt-path then skips "
        "stage 2",
    )  # fmt: skip
    p.add_argument(
        "--stage", type=int, choices=[1, 2], default=None,
        help="prompt-path: only this stage's counterfactuals (sections 'skeleton, prompt path' / 'skinning, prompt "
        "path'; default both)",
    )  # fmt: skip
    p.add_argument(
        "--only", action="append", default=[],
        help="skeleton: re-measure only the rows whose name contains this, keeping the section's other rows",
    )  # fmt: skip
    args = p.parse_args(argv)
    if args.real_only and args.section not in ("skeleton", "skinning"):
        p.error("--real-only records its own section and goes with 'skeleton' or 'skinning' only")
    if args.stage is not None and args.section != "prompt-path":
        p.error("--stage goes with 'prompt-path' only")
    if args.partial and (args.section != "skeleton" or args.only):
        p.error("--partial records its own section and goes with 'skeleton' only, without --only")
    import torch

    torch.set_num_threads(max(1, int(os.environ.get("VIPRIG_THREADS", "1"))))
    if args.partial:
        from .partial import run_partial

        run_partial(args, _splits(args, real_val=False, prepare=False))  # each drop mode prepares its own prompts
        return
    if args.section in ("all", "skeleton", "skinning"):
        splits = _splits(args)
        if args.section in ("all", "skeleton"):
            run_skeleton(args, splits)
        if args.section in ("all", "skinning"):
            run_skinning(args, splits)
    if args.section == "prompt-path":
        run_prompt_path(args)
    if args.section in ("all", "paper"):
        from .paper import run_paper

        run_paper(args)
    if args.section in ("all", "speed"):
        from .speed import run_speed

        run_speed(args)


if __name__ == "__main__":
    main()
