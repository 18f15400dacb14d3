"""The web app's callbacks: each one delegates to `viprig` and returns ``(status, *outputs)``.

`Session` holds one person's work, `Rigger` runs the models, `viprig.plots` draws the 3D views. A
`RigError` (bad file, missing weights, empty drawing) reaches the person as a warning and a status line,
never a traceback. Stages that take more than a moment report on Gradio's progress bar.
"""

from __future__ import annotations

import functools
import hashlib
import io
import logging
import os
import shutil
import tempfile
from pathlib import Path

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")

import gradio as gr  # noqa: E402
from PIL import Image  # noqa: E402

from .. import plots  # noqa: E402
from ..errors import RigError  # noqa: E402
from ..mesh import MESH_EXTENSIONS  # noqa: E402
from ..pipeline import ASSETS, Rigger  # noqa: E402
from ..session import Session  # noqa: E402
from .canvas import pad_with_canvas  # noqa: E402

EXAMPLES = ASSETS / "examples"
SESSIONS = Path(tempfile.gettempdir()) / "viprig-sessions"
# Gradio recognizes a handler's progress parameter by this default and swaps in a fresh tracker per call.
PROGRESS = gr.Progress()
# How "Generate skeleton" turns the drawing into 3D: the learned stage 1 held to the drawn joints (sketch
# guidance), the learned stage 1 as trained, or the geometric lift (viprig.sketch).
METHODS = (
    "learned model, held to the drawn joints",
    "learned model, free",
    "geometric lift of the drawn joints",
)
_METHOD_ARGS = ({"method": "model", "guidance": True}, {"method": "model", "guidance": False}, {"method": "lift"})
log = logging.getLogger("viprig.app")


def example_names() -> list[str]:
    """Mesh files in ``assets/examples``, sorted by name.

    Returns:
        File names (not paths); empty when no examples are installed.
    """
    return sorted(p.name for p in EXAMPLES.glob("*") if p.suffix.lower() in MESH_EXTENSIONS)


def guarded(n_outputs: int):
    """Turn errors into a warning plus a status message (the first output); other outputs stay as they were.

    Args:
        n_outputs: how many outputs the handler has (status first).

    Returns:
        A decorator.
    """

    def decorate(fn):
        @functools.wraps(fn)  # keeps the signature Gradio reads gr.Request / gr.Progress from
        def run(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except RigError as exc:
                message = str(exc)
            except Exception as exc:  # a bug: log the traceback for us, show the person one line
                log.exception("handler %s failed", fn.__name__)
                message = f"Something went wrong ({type(exc).__name__}: {exc}). The details are in the server log."
            gr.Warning(message)
            return (f"**⚠ {message}**",) + (gr.skip(),) * (n_outputs - 1)

        return run

    return decorate


class Handlers:
    """The app's callbacks around one `Rigger`; each returns ``(status, *outputs)``.

    Args:
        rigger: the loaded pipeline every model button runs.
    """

    # Outputs of every call that changes the mesh, the view or the rounds (see `build_demo`).
    N = 9

    def __init__(self, rigger: Rigger):
        self.rigger = rigger

    def _refresh(self, s: Session, status: str, progress=None, *, skeleton_pad=True, rigidity_pad=True, joint=None):
        """Values for the outputs: status, state, both pads, rounds, skeleton plot, joint menu, both weight plots."""
        if progress is not None:
            progress(0.95, desc="Drawing the pads and the 3D views…")
        sk, w, d = s.skeleton, s.weights, s.view.direction  # the 3D views start where the pads look from
        choices = [(name, i) for i, name in enumerate(sk.names)] if sk is not None else []
        if joint is None or sk is None or not 0 <= joint < sk.num_joints:
            # Start on the joint that moves the most skin: a root often owns none, a blank heat map.
            joint = int(w.sum(0).argmax()) if w is not None else 0
        return (
            status,
            s,
            _files(s.skeleton_canvas(), s.workdir) if skeleton_pad else gr.skip(),
            _files(s.rigidity_canvas(), s.workdir) if rigidity_pad else gr.skip(),
            f"**{s.name}**, view *{s.view_name}*: {s.describe_rounds()}",
            plots.skeleton_figure(s.mesh, sk, title="mesh and skeleton", direction=d),
            gr.update(choices=choices, value=joint if choices else None),
            plots.weights_figure(s.mesh, w, joint, sk, direction=d) if w is not None else None,
            plots.rigidity_figure(s.mesh, w, sk, direction=d) if w is not None else None,
        )

    def _open(self, path: str, view: str, request: gr.Request | None, progress) -> tuple:
        progress(0.0, desc=f"Loading {Path(path).name} and choosing a view…")
        s = Session.open(path, _session_dir(request), view=view, rigger=self.rigger)
        found = "its rig was loaded as round 1" if s.rounds else "press auto rig or draw a skeleton"
        return self._refresh(s, f"Loaded {s.name} ({len(s.mesh.vertices):,} vertices); {found}.", progress)

    @guarded(N)
    def open_file(self, path: str | None, view: str, request: gr.Request, progress=PROGRESS) -> tuple:
        """Load an uploaded mesh (a rigged GLB brings its rig), pick the view, render it."""
        if not path:
            raise RigError("Choose a mesh file to upload (.glb .gltf .obj .ply .stl .off).")
        return self._open(path, view, request, progress)

    @guarded(N)
    def open_example(self, name: str | None, view: str, request: gr.Request, progress=PROGRESS) -> tuple:
        """Load one of ``assets/examples``."""
        if not name or name not in example_names():
            raise RigError(f"Pick an example from the list ({', '.join(example_names()) or 'none installed'}).")
        return self._open(str(EXAMPLES / name), view, request, progress)

    @guarded(N)
    def set_view(self, s: Session | None, view: str, progress=PROGRESS) -> tuple:
        """Switch the camera both pads draw on; the current skeleton is projected anew."""
        s = _need(s)
        progress(0.0, desc=f"Rendering the {view} view…")
        s.set_view(view, self.rigger)
        return self._refresh(s, f"View: {s.view_name}.", progress)

    @guarded(N)
    def auto_rig(self, s: Session | None, seed: float, temperature: float, max_joints: float, progress=PROGRESS):
        """Backbone alone (no prompt); the result is projected on the pad for editing."""
        s = _need(s)
        progress(0.0, desc="Generating a skeleton (auto rig)…")
        decode = _decode(seed, temperature, max_joints)
        skeleton = self.rigger.generate_skeleton(s.mesh, None, s.view, progress=_report(progress, 0.0, 0.9), **decode)
        s.push(skeleton, "auto rig")
        message = f"Auto rig: {skeleton.num_joints} joints. Edit the drawing and generate again."
        return self._refresh(s, message, progress, rigidity_pad=False)

    @guarded(N)
    def generate(
        self,
        s: Session | None,
        pad: dict | None,
        seed: float,
        temperature: float,
        max_joints: float,
        method: str = METHODS[0],
        canvas: str | None = None,
        progress=PROGRESS,
    ) -> tuple:
        """Prompt-first rigging: the drawing on the skeleton pad steers the generator.

        ``canvas`` is the pad's strokes as the browser showed them when the button was pressed (see
        `viprig.ui.canvas`); it takes the place of ``pad``'s layers, which can lag behind the canvas.
        """
        s = _need(s)
        if method not in METHODS:
            raise RigError(f"Unknown skeleton method {method!r}; choose one of {METHODS}.")
        progress(0.0, desc="Reading your drawing…")
        prompt = s.read_skeleton_pad(pad_with_canvas(pad, canvas))
        progress(0.1, desc="Generating a skeleton from your drawing…")
        decode = _decode(seed, temperature, max_joints)
        decode.update(_METHOD_ARGS[METHODS.index(method)])
        report = _report(progress, 0.1, 0.9)
        skeleton = self.rigger.generate_skeleton(s.mesh, prompt, s.view, progress=report, **decode)
        s.push(skeleton, "prompt")
        status = f"Generated {skeleton.num_joints} joints from the drawing."
        return self._refresh(s, status, progress, rigidity_pad=False)

    @guarded(N)
    def undo(self, s: Session | None) -> tuple:
        """Back to the previous skeleton round (and its weights)."""
        s = _need(s)
        s.undo()
        return self._refresh(s, "Went back one round.")

    @guarded(2)
    def clear_skeleton_pad(self, s: Session | None) -> tuple:
        """A clean skeleton pad over the rendering (the editor's own clear button also removes the rendering)."""
        s = _need(s)
        return "Cleared the drawing: draw a skeleton from scratch.", _files(s.skeleton_canvas(False), s.workdir)

    @guarded(2)
    def clear_rigidity_pad(self, s: Session | None) -> tuple:
        """A clean rigidity pad over the rendering."""
        s = _need(s)
        return "Cleared the painting.", _files(s.rigidity_canvas(), s.workdir)

    @guarded(2)
    def derive_rigidity(self, s: Session | None, progress=PROGRESS) -> tuple:
        """Fill the rigidity pad from the current weights (normalized entropy → red / yellow / blue)."""
        s = _need(s)
        progress(0.0, desc="Painting the rigidity of the current weights…")
        canvas = _files(s.rigidity_canvas(from_weights=True), s.workdir)
        return "Rigidity map derived from the current weights; edit it and predict again.", canvas

    @guarded(N)
    def predict(
        self, s: Session | None, pad: dict | None, joint: int | None, canvas: str | None = None, progress=PROGRESS
    ) -> tuple:
        """Stage 2: skinning weights for the current skeleton, steered by the rigidity paint when there is some.

        ``canvas`` plays the same part as in `generate`, for the rigidity pad.
        """
        s = _need(s)
        if s.skeleton is None:
            raise RigError("Make a skeleton first (auto rig, or draw one and generate), then predict skinning.")
        progress(0.0, desc="Reading your rigidity painting…")
        prompt = s.read_rigidity_pad(pad_with_canvas(pad, canvas))
        progress(0.1, desc="Predicting skinning weights…")
        weights = self.rigger.predict_skinning(s.mesh, s.skeleton, prompt, s.view, progress=_report(progress, 0.1, 0.9))
        s.set_weights(weights)
        how = "with your rigidity paint" if prompt is not None else "without a rigidity prompt"
        status = f"Predicted weights {how}."
        return self._refresh(s, status, progress, skeleton_pad=False, rigidity_pad=False, joint=joint)

    @guarded(2)
    def show_joint(self, s: Session | None, joint: int | None) -> tuple:
        """The heat map of one joint's weights."""
        s = _need(s)
        if s.weights is None or joint is None:
            return "No weights yet: predict skinning first.", None
        return gr.skip(), plots.weights_figure(s.mesh, s.weights, int(joint), s.skeleton, direction=s.view.direction)

    @guarded(3)
    def export(self, s: Session | None, progress=PROGRESS) -> tuple:
        """Write the rigged GLB (shown in the 3D preview) and RigNet rig.txt for download."""
        s = _need(s)
        progress(0.0, desc="Writing the rigged GLB and RigNet rig.txt…")
        glb, txt = s.export()
        progress(1.0, desc="Written.")
        return f"Exported {Path(glb).name} and {Path(txt).name}.", glb, [glb, txt]


def _need(s: Session | None) -> Session:
    if s is None:
        raise RigError("Load a mesh first: upload one or pick an example.")
    return s


def _report(progress: gr.Progress, start: float, end: float):
    """The Rigger's ``progress(fraction, message)`` callback, mapped into [start, end] of Gradio's bar."""
    return lambda fraction, message: progress(start + (end - start) * float(fraction), desc=message)


def _decode(seed: float, temperature: float, max_joints: float) -> dict:
    return dict(seed=int(seed or 0), temperature=float(temperature), max_joints=int(max_joints))


def _files(pad: dict, folder: Path) -> dict:
    """A pad value with its images as PNG files named by their content.

    Gradio re-writes a returned PIL image into the same cache file every time it is returned, which
    can truncate the file while the browser is still reading it; a content-named file is written once.
    """
    folder = folder / "pads"
    folder.mkdir(parents=True, exist_ok=True)

    def save(image: Image.Image) -> str:
        buffer = io.BytesIO()
        image.save(buffer, format="PNG")
        data = buffer.getvalue()
        path = folder / f"{hashlib.sha1(data).hexdigest()[:20]}.png"
        if not path.exists():
            tmp = path.with_suffix(".tmp")
            tmp.write_bytes(data)
            tmp.replace(path)  # atomic: a reader never sees half a file
        return str(path)

    return {"background": save(pad["background"]), "layers": [save(x) for x in pad["layers"]],
            "composite": save(pad["composite"])}  # fmt: skip


def _session_dir(request: gr.Request | None) -> Path:
    # gradio_client and the browser both give a session hash; a bare function call (tests) does not.
    key = getattr(request, "session_hash", None) or "local"
    path = SESSIONS / key
    path.mkdir(parents=True, exist_ok=True)
    return path


def end_session(request: gr.Request) -> None:
    """Remove a session's folder when its page closes (``demo.unload``)."""
    shutil.rmtree(SESSIONS / (request.session_hash or "local"), ignore_errors=True)
