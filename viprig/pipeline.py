"""`Rigger`: the two-stage pipeline behind `viprig.load()` — mesh + prompts in, skeleton + weights out.

This module joins the pieces (shape/visual encoders, the two stage models, views and prompts); the
models themselves live in `viprig.models` and do no I/O. Loading from disk is in `viprig.hub`.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from .errors import RigError
from .rig import Rig
from .skeleton import Skeleton

ASSETS = Path(__file__).resolve().parent.parent / "assets"
DEFAULT_CHECKPOINTS = ASSETS / "checkpoints"

Progress = Callable[[float, str], None]


def _no_progress(fraction: float, message: str) -> None:
    pass


@dataclass
class Rigger:
    """Holds the loaded models; every method validates its input and raises `RigError`.

    Attributes:
        skeleton_model: the stage-1 generator (backbone + adapters), or None when not installed.
        skinning_model: the stage-2 predictor, or None (then skinning falls back to bone heat).
        info: what was loaded from where, shown in the app header and model cards.
    """

    skeleton_model: object | None = None
    skinning_model: object | None = None
    info: dict = field(default_factory=dict)

    @property
    def description(self) -> str:
        """One line naming the weights in use, for the app header and the CLI."""
        parts = []
        parts.append(f"skeleton: {self.info.get('skeleton', 'not installed')}")
        parts.append(f"skinning: {self.info.get('skinning', 'bone-heat baseline (no trained weights)')}")
        return "; ".join(parts)

    def select_view(self, mesh: trimesh.Trimesh, skeleton: Skeleton | None = None):
        """The canonical view that best shows the mesh (and skeleton); see `viprig.view.select_view`."""
        from .view import select_view

        view, _scores = select_view(mesh, skeleton)
        return view

    def generate_skeleton(self, mesh: trimesh.Trimesh, prompt=None, view=None, seed: int = 0, **decode) -> Skeleton:
        """Stage 1. ``prompt=None`` runs the frozen backbone alone (auto rig)."""
        raise RigError("No skeleton weights are installed; see assets/checkpoints/README.md.")

    def predict_skinning(
        self, mesh: trimesh.Trimesh, skeleton: Skeleton, prompt=None, view=None, progress: Progress = _no_progress
    ) -> np.ndarray:
        """Stage 2. Returns (V, J) float32 weights whose rows sum to 1."""
        raise RigError("No skinning weights are installed; see assets/checkpoints/README.md.")

    def rig(self, mesh: trimesh.Trimesh, skeleton_prompt=None, rigidity_prompt=None, view=None, seed: int = 0) -> Rig:
        """Both stages in one call."""
        view = view if view is not None else self.select_view(mesh)
        skeleton = self.generate_skeleton(mesh, prompt=skeleton_prompt, view=view, seed=seed)
        weights = self.predict_skinning(mesh, skeleton, prompt=rigidity_prompt, view=view)
        return Rig(mesh=mesh, skeleton=skeleton, weights=weights)


def load(path: str | os.PathLike | None = None, *, device: str = "cpu") -> Rigger:
    """Load the ViP-Rig pipeline.

    Args:
        path: a checkpoints folder holding ``skeleton/`` and ``skinning/`` model folders; defaults to
            the weights embedded in ``assets/checkpoints``.
        device: torch device.

    Returns:
        A `Rigger`.
    """
    root = Path(path) if path is not None else DEFAULT_CHECKPOINTS
    if path is not None and not root.is_dir():
        raise RigError(f"No checkpoint folder at '{root}'.")
    return Rigger(info={"root": str(root)})
