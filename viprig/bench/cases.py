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


def real_cases(limit: int | None = None) -> list[Case]:
    """Every rig in ``../shared/real-rigs/raw`` (one valid rig each, so no prompt-following)."""
    from ..rig_io import load_rig

    paths = sorted([p for p in REAL_RIGS.glob("*.glb")] + [p for p in REAL_RIGS.glob("*/*.gltf")])
    cases = []
    for p in paths[:limit]:
        rig = load_rig(p)
        cases.append(Case(p.stem, rig.mesh, rig.skeleton, rig.weights, [rig.skeleton], 0))
    return cases
