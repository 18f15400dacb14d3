"""`Session`: what one person is working on in the app: a mesh, a view, rounds of skeletons, weights.

Plain Python (no Gradio), so the app's handlers stay thin and the editing logic is testable on its
own. Every skeleton a person accepts (auto rig, prompted generation, the rig loaded with the file)
becomes a *round*; undo steps back through them, and weights belong to the round they were
predicted for, so going back restores both (DESIGN §1, result-guided editing).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from .errors import RigError
from .mesh import MESH_EXTENSIONS, load_mesh
from .prompts.parsed import RigidityPaint, SkeletonSketch
from .rig import Rig
from .rig_io import try_load_rig
from .skeleton import Skeleton
from .view_select import CANVAS_SIZE, choose_view


@dataclass
class Round:
    """One accepted skeleton and, once predicted, its weights.

    Args:
        skeleton: the joint tree (model frame).
        weights: (V, J) weights for this skeleton, or None until skinning ran.
        source: where it came from ("file", "auto rig", "prompt"), shown in the round list.
    """

    skeleton: Skeleton
    weights: np.ndarray | None = None
    source: str = ""


@dataclass(eq=False)
class Session:
    """The state of one app session.

    Args:
        mesh: the normalized mesh (`viprig.load_mesh`).
        name: file name shown to the person.
        view: the camera both drawing pads use.
        workdir: this session's folder for exports.
        rounds: accepted skeletons, oldest first; the last one is current.
    """

    mesh: trimesh.Trimesh
    name: str
    view: object
    workdir: Path
    rounds: list[Round] = field(default_factory=list)
    _renders: dict = field(default_factory=dict, repr=False)

    @staticmethod
    def open(path: str | os.PathLike, workdir: str | os.PathLike, view: str | None = None, rigger=None) -> Session:
        """Load a mesh (and the rig inside it, when it has one) and choose the view.

        Args:
            path: a mesh file; a rigged ``.glb``/``.gltf`` also brings its skeleton and weights as round 0.
            workdir: the session's folder (created when missing).
            view: a canonical view name, or None / "auto" to let the rigger pick one.
            rigger: a `viprig.Rigger` whose ``select_view`` picks the automatic view.

        Returns:
            A new `Session`.

        Raises:
            RigError: for a file that cannot be read or an unknown view name.
        """
        path = Path(path)
        if path.suffix.lower() not in MESH_EXTENSIONS:
            raise RigError(f"Unsupported file type '{path.suffix}'. Upload one of: {' '.join(MESH_EXTENSIONS)}.")
        rig = try_load_rig(path)
        mesh = rig.mesh if rig is not None else load_mesh(path)
        Path(workdir).mkdir(parents=True, exist_ok=True)
        session = Session(mesh=mesh, name=path.name, view=None, workdir=Path(workdir))
        if rig is not None:
            session.rounds.append(Round(rig.skeleton, rig.weights, "file"))
        session.set_view(view, rigger)
        return session

    # ---- view and renderings -------------------------------------------------------------------

    def set_view(self, name: str | None, rigger=None) -> None:
        """Switch to a canonical view by name, or pick one automatically (None or "auto")."""
        self.view = choose_view(self.mesh, name, rigger=rigger, skeleton=self.skeleton)

    @property
    def view_name(self) -> str:
        """The view's name (as in ``View.CANONICAL``)."""
        return str(getattr(self.view, "name", "custom"))

    @property
    def canvas_view(self):
        """The view at the pads' size: the same camera, more pixels than the models' prompts."""
        return replace(self.view, size=CANVAS_SIZE)

    def rendering(self) -> Image.Image:
        """The shaded mesh as the pads show it (cached per view: renders take a while)."""
        from .render import render

        view = self.canvas_view
        if view not in self._renders:
            self._renders[view] = render(self.mesh, view).convert("RGB")
        return self._renders[view]

    def skeleton_canvas(self, with_skeleton: bool = True) -> dict:
        """The skeleton pad's value: the rendering, with the current skeleton projected on it as editable strokes.

        Args:
            with_skeleton: draw the current round's skeleton; False (or no skeleton yet) gives a clean pad.

        Returns:
            ``{"background", "layers", "composite"}`` as `gr.ImageEditor` takes it.
        """
        from .prompts.skeletal import strokes_from_skeleton

        skeleton = self.skeleton if with_skeleton else None
        if skeleton is None:
            return _canvas(self.rendering())
        return _canvas(self.rendering(), strokes_from_skeleton(skeleton, self.canvas_view))

    def rigidity_canvas(self, from_weights: bool = False) -> dict:
        """The rigidity pad's value: the rendering, painted from the current weights when asked.

        Args:
            from_weights: fill the pad with the rigidity map of the current weights, as editable strokes
                in the brushes' flat colours (so a person edits it like their own paint).

        Returns:
            ``{"background", "layers", "composite"}`` as `gr.ImageEditor` takes it.

        Raises:
            RigError: when asked to derive a map but there are no weights yet.
        """
        from .prompts.drawing import rigidity_strokes

        if not from_weights:
            return _canvas(self.rendering())
        if self.weights is None:
            raise RigError("There are no weights to derive a rigidity map from yet; predict skinning first.")
        return _canvas(self.rendering(), rigidity_strokes(self.mesh, self.weights, self.canvas_view))

    def read_skeleton_pad(self, pad: dict | None) -> SkeletonSketch:
        """The skeletal sketch on a drawing pad, read once, in the session's view.

        Raises:
            RigError: when nothing is drawn, the colours are not the brushes', or no joint is drawn.
        """
        if not _has_strokes(pad):
            raise RigError("The pad is empty: draw joints (red dots) and bones (green lines), or press auto rig.")
        return SkeletonSketch.read(pad, self.view, background=self.rendering())

    def read_rigidity_pad(self, pad: dict | None) -> RigidityPaint | None:
        """The rigidity painting on a pad, read once, in the session's view; None when nothing is painted."""
        if not _has_strokes(pad):
            return None
        return RigidityPaint.read(pad, self.view, background=self.rendering())

    # ---- rounds --------------------------------------------------------------------------------

    @property
    def skeleton(self) -> Skeleton | None:
        """The current skeleton, or None before the first round."""
        return self.rounds[-1].skeleton if self.rounds else None

    @property
    def weights(self) -> np.ndarray | None:
        """The current round's weights, or None when skinning has not run for it."""
        return self.rounds[-1].weights if self.rounds else None

    def push(self, skeleton: Skeleton, source: str) -> None:
        """Accept a new skeleton as the next round (it has no weights yet)."""
        self.rounds.append(Round(skeleton, None, source))

    def undo(self) -> None:
        """Go back to the previous round.

        Raises:
            RigError: when there is no earlier round.
        """
        if len(self.rounds) < 2:
            raise RigError("Nothing to undo: this is the first skeleton round.")
        self.rounds.pop()

    def set_weights(self, weights: np.ndarray) -> None:
        """Attach predicted weights to the current round (validated against mesh and skeleton)."""
        if self.skeleton is None:
            raise RigError("Make a skeleton first (auto rig or generate), then predict skinning.")
        self.rounds[-1].weights = Rig(mesh=self.mesh, skeleton=self.skeleton, weights=weights).weights

    def describe_rounds(self) -> str:
        """A one-line summary of the rounds, e.g. ``round 2 of 2 (prompt): 24 joints, weights``."""
        if not self.rounds:
            return "no skeleton yet"
        r = self.rounds[-1]
        weights = "with weights" if r.weights is not None else "no weights yet"
        return f"round {len(self.rounds)} of {len(self.rounds)} ({r.source}): {r.skeleton.num_joints} joints, {weights}"

    # ---- export --------------------------------------------------------------------------------

    @property
    def rig(self) -> Rig:
        """The current rig.

        Raises:
            RigError: when the current round has no skeleton or no weights.
        """
        if self.skeleton is None:
            raise RigError("There is no skeleton yet: auto rig or draw one and generate.")
        if self.weights is None:
            raise RigError("The current skeleton has no weights yet: predict skinning first.")
        return Rig(mesh=self.mesh, skeleton=self.skeleton, weights=self.weights)

    def export(self) -> tuple[str, str]:
        """Write the rigged ``.glb`` and RigNet ``rig.txt`` (+ ``.obj``) into the session folder.

        Returns:
            ``(glb_path, rig_txt_path)``.
        """
        rig = self.rig
        stem = Path(self.name).stem or "model"
        out = self.workdir / f"round{len(self.rounds)}"
        out.mkdir(parents=True, exist_ok=True)
        glb = rig.export_glb(out / f"{stem}_rigged.glb")
        txt, _obj = rig.save_rignet(out, name=stem)
        return str(glb), str(txt)


def _has_strokes(pad: dict | None) -> bool:
    # gr.ImageEditor sends layers == [] when nothing was drawn; an erased stroke leaves a transparent layer.
    layers = (pad or {}).get("layers") or []
    return any(layer is not None and np.asarray(layer.convert("RGBA"))[..., 3].any() for layer in layers)


def _canvas(background: Image.Image, layer: Image.Image | None = None) -> dict:
    if layer is None:
        return {"background": background, "layers": [], "composite": background}
    layer = layer.convert("RGBA")
    composite = background.convert("RGBA")
    composite.alpha_composite(layer)
    return {"background": background, "layers": [layer], "composite": composite.convert("RGB")}
