"""Benchmark cases: SynthRig test / zero-shot characters and the real artist rigs, with their prompts.

Prompts come from the ground truth through the training projection and rendering (DESIGN §7): the
skeletal prompt is the GT skeleton drawn over the selected view, the rigidity prompt is the GT
weights painted over it. No perturbation, so every method sees the same, clean prompt.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from ..skeleton import Skeleton

REAL_RIGS = Path(__file__).resolve().parents[3] / "shared" / "real-rigs" / "raw"
# the 21 test rigs' free-text kinds → the five kinds of real-rigs-train (first match wins: a robot humanoid is a robot)
KIND_WORDS = (
    ("robot", "robot"), ("humanoid", "humanoid"), ("quadruped", "quadruped"), ("fish", "fish"),
    ("marine", "fish"), ("creature", "creature"), ("dinosaur", "creature"), ("limbless", "creature"),
)  # fmt: skip


@dataclass
class Case:
    """One benchmark item: a mesh, its target rig, the other valid rigs of the mesh, and the view."""

    name: str
    mesh: trimesh.Trimesh
    skeleton: Skeleton
    weights: np.ndarray
    variants: list[Skeleton]  # every valid rig of this mesh (the target included) — for prompt-following
    target: int  # index of ``skeleton`` in ``variants``
    view: object = None
    kind: str = ""  # humanoid / quadruped / creature / fish / robot (or "other") for real rigs; "" for SynthRig
    _skeleton_prompt: Image.Image | None = None
    _rigidity_prompt: Image.Image | None = None

    def prepare(self) -> Case:
        from ..prompts import rigidity_prompt, skeleton_prompt
        from ..view_select import select_view

        self.view, _ = select_view(self.mesh, self.skeleton)
        self._skeleton_prompt = skeleton_prompt(self.mesh, self.skeleton, self.view)
        self._rigidity_prompt = rigidity_prompt(self.mesh, self.weights, self.view)
        return self

    @property
    def skeleton_prompt(self) -> Image.Image:
        return self._skeleton_prompt

    @property
    def rigidity_prompt(self) -> Image.Image:
        return self._rigidity_prompt


def synth_cases(split: str, n: int, *, style: int = 0) -> list[Case]:
    """``n`` characters of a SynthRig split; the target variant cycles with the seed so all kinds appear."""
    from ..synth import generate_character, split_seeds

    cases = []
    for seed in split_seeds(split, n):
        ch = generate_character(seed)
        v = seed % len(ch.variants)
        cases.append(
            Case(
                name=f"{split}/{ch.family}/{seed}/{ch.variant_names[v]}",
                mesh=ch.mesh,
                skeleton=ch.variants[v],
                weights=ch.skin(v, (seed + style) % ch.num_styles),
                variants=list(ch.variants),
                target=v,
            )
        )
    return cases


def test_rig_kind(label: str) -> str:
    """One of the five real-rig kinds for a free-text kind of ``../shared/real-rigs/manifest.json`` ("other")."""
    label = label.lower()
    return next((kind for word, kind in KIND_WORDS if word in label), "other")


def _test_rig_kinds() -> dict[str, str]:
    """File path (relative to ``raw/``) → kind, from the test set's manifest (empty when it is missing)."""
    import json

    path = REAL_RIGS.parent / "manifest.json"
    if not path.is_file():
        return {}
    return {e["file"]: test_rig_kind(e.get("kind", "")) for e in json.loads(path.read_text())}


def real_cases(limit: int | None = None) -> list[Case]:
    """Every rig in ``../shared/real-rigs/raw`` (one valid rig each, so no prompt-following), with its kind."""
    from ..rig_io import load_rig

    kinds = _test_rig_kinds()
    paths = sorted([p for p in REAL_RIGS.glob("*.glb")] + [p for p in REAL_RIGS.glob("*/*.gltf")])
    cases = []
    for p in paths[:limit]:
        rig = load_rig(p)
        kind = kinds.get(p.relative_to(REAL_RIGS).as_posix(), "other")
        cases.append(Case(p.stem, rig.mesh, rig.skeleton, rig.weights, [rig.skeleton], 0, kind=kind))
    return cases


def real_train_cases(split: str = "val", limit: int | None = None) -> list[Case]:
    """The rigs of one split of ``../shared/real-rigs-train`` (`viprig.real_rigs`), with their kinds.

    ``val`` holds whole packs whose skeleton templates train never has: it measures transfer to unseen rigs.
    """
    from ..real_rigs import load_real_rigs

    rigs = load_real_rigs(split=split, limit=limit)
    return [Case(r.name, r.mesh, r.skeleton, r.weights, [r.skeleton], 0, kind=r.kind) for r in rigs]


def by_kind(results: list, cases: list[Case]) -> dict[str, dict]:
    """`metrics.aggregate` of per-case results grouped by ``case.kind`` (empty when no case has a kind)."""
    from .. import metrics

    kinds = sorted({c.kind for c in cases if c.kind})
    return {k: metrics.aggregate([r for r, c in zip(results, cases) if c.kind == k]) for k in kinds}


def kind_table(results: dict[str, dict], columns: dict[str, str]) -> dict:
    """Rows per (kind, method), methods side by side within a kind, from an ``evaluate``'s ``by_kind``.

    Args:
        results: ``{method: aggregate}`` with a ``by_kind`` entry each.
        columns: ``{aggregate key: column name}`` of the metrics to show, in order.
    """
    kinds = sorted({k for r in results.values() for k in r.get("by_kind", {})})
    rows = [
        [k, m, *(a.get(key) for key in columns), a["failures"], a["n"]]
        for k in kinds
        for m, r in results.items()
        if (a := r.get("by_kind", {}).get(k)) is not None
    ]
    return {"columns": ["kind", "method", *columns.values(), "failures", "n"], "rows": rows}
