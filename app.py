"""ViP-Rig web app: upload a mesh, sketch a skeleton, paint rigidity, download a rigged GLB (DESIGN §1).

    python app.py [--host 127.0.0.1] [--port 7860] [--share] [--example NAME] [--weights DIR]

The UI only: every handler delegates to `viprig` (`Session` holds one person's work, `Rigger` runs
the models, `viprig.plots` draws the 3D views). The models load only under ``__main__``, so tests
import this module cheaply and build the demo around any `Rigger`. A `RigError` (bad file, missing
weights, empty drawing) reaches the person as a warning and a status line, never a traceback.
"""

import argparse
import functools
import hashlib
import inspect
import io
import logging
import os
import shutil
import tempfile
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")  # before anything imports pyrender (DESIGN §9)
os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")

import gradio as gr  # noqa: E402
from PIL import Image  # noqa: E402

from viprig import plots  # noqa: E402
from viprig.errors import RigError  # noqa: E402
from viprig.mesh import MESH_EXTENSIONS  # noqa: E402
from viprig.pipeline import Rigger, load  # noqa: E402
from viprig.prompts.rigidity import FLEXIBLE, RIGID, RIGIDITY_COLORS, TRANSITIONAL  # noqa: E402
from viprig.prompts.skeletal import BONE_COLOR, JOINT_COLOR  # noqa: E402
from viprig.session import CANVAS_SIZE, Session  # noqa: E402
from viprig.skeleton import MAX_JOINTS  # noqa: E402
from viprig.view import View  # noqa: E402

EXAMPLES = Path(__file__).resolve().parent / "assets" / "examples"
SESSIONS = Path(tempfile.gettempdir()) / "viprig-sessions"
DEFAULT_EXAMPLE = "synth_biped.glb"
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
    """Mesh files in ``assets/examples``, sorted by name."""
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


def _default(fn, name: str, fallback):
    """The default of ``fn``'s keyword ``name`` (so the sliders start where the rigger does)."""
    param = inspect.signature(fn).parameters.get(name)
    return fallback if param is None or param.default in (inspect.Parameter.empty, None) else param.default


def _hex(color) -> str:
    return color if isinstance(color, str) else "#{:02x}{:02x}{:02x}".format(*[int(c) for c in color[:3]])


class Handlers:
    """The app's callbacks around one `Rigger`; each returns ``(status, *outputs)``."""

    # Outputs of every call that changes the mesh, the view or the rounds (see `build_demo`).
    N = 9

    def __init__(self, rigger: Rigger):
        self.rigger = rigger

    def _refresh(self, s: Session, status: str, *, skeleton_pad=True, rigidity_pad=True, joint=None) -> tuple:
        """Values for `OUTPUTS`: status, state, both pads, rounds, skeleton plot, joint menu, both weight plots."""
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

    def _open(self, path: str, view: str, request: gr.Request | None) -> tuple:
        s = Session.open(path, _session_dir(request), view=view, rigger=self.rigger)
        found = "its rig was loaded as round 1" if s.rounds else "press auto rig or draw a skeleton"
        return self._refresh(s, f"Loaded {s.name} ({len(s.mesh.vertices):,} vertices); {found}.")

    @guarded(N)
    def open_file(self, path: str | None, view: str, request: gr.Request) -> tuple:
        """Load an uploaded mesh (a rigged GLB brings its rig), pick the view, render it."""
        if not path:
            raise RigError("Choose a mesh file to upload (.glb .gltf .obj .ply .stl .off).")
        return self._open(path, view, request)

    @guarded(N)
    def open_example(self, name: str | None, view: str, request: gr.Request) -> tuple:
        """Load one of ``assets/examples``."""
        if not name or name not in example_names():
            raise RigError(f"Pick an example from the list ({', '.join(example_names()) or 'none installed'}).")
        return self._open(str(EXAMPLES / name), view, request)

    @guarded(N)
    def set_view(self, s: Session | None, view: str) -> tuple:
        """Switch the camera both pads draw on; the current skeleton is projected anew."""
        s = _need(s)
        s.set_view(view, self.rigger)
        return self._refresh(s, f"View: {s.view_name}.")

    @guarded(N)
    def auto_rig(self, s: Session | None, seed: float, temperature: float, max_joints: float, progress=PROGRESS):
        """Backbone alone (no prompt); the result is projected on the pad for editing."""
        s = _need(s)
        progress(0.0, desc="Generating a skeleton (auto rig)…")
        decode = _decode(seed, temperature, max_joints)
        skeleton = self.rigger.generate_skeleton(s.mesh, None, s.view, progress=_report(progress), **decode)
        s.push(skeleton, "auto rig")
        message = f"Auto rig: {skeleton.num_joints} joints. Edit the drawing and generate again."
        return self._refresh(s, message, rigidity_pad=False)

    @guarded(N)
    def generate(
        self,
        s: Session | None,
        pad: dict | None,
        seed: float,
        temperature: float,
        max_joints: float,
        method: str = METHODS[0],
        progress=PROGRESS,
    ) -> tuple:
        """Prompt-first rigging: the drawing on the skeleton pad steers the generator."""
        s = _need(s)
        prompt = s.read_skeleton_pad(pad)
        progress(0.0, desc="Generating a skeleton from your drawing…")
        decode = _decode(seed, temperature, max_joints)
        if method not in METHODS:
            raise RigError(f"Unknown skeleton method {method!r}; choose one of {METHODS}.")
        decode.update(_METHOD_ARGS[METHODS.index(method)])
        skeleton = self.rigger.generate_skeleton(s.mesh, prompt, s.view, progress=_report(progress), **decode)
        s.push(skeleton, "prompt")
        return self._refresh(s, f"Generated {skeleton.num_joints} joints from the drawing.", rigidity_pad=False)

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
    def derive_rigidity(self, s: Session | None) -> tuple:
        """Fill the rigidity pad from the current weights (normalized entropy → red / yellow / blue)."""
        s = _need(s)
        canvas = _files(s.rigidity_canvas(from_weights=True), s.workdir)
        return "Rigidity map derived from the current weights; edit it and predict again.", canvas

    @guarded(N)
    def predict(self, s: Session | None, pad: dict | None, joint: int | None, progress=PROGRESS) -> tuple:
        """Stage 2: skinning weights for the current skeleton, steered by the rigidity paint when there is some."""
        s = _need(s)
        if s.skeleton is None:
            raise RigError("Make a skeleton first (auto rig, or draw one and generate), then predict skinning.")
        prompt = s.read_rigidity_pad(pad)
        progress(0.0, desc="Predicting skinning weights…")
        weights = self.rigger.predict_skinning(s.mesh, s.skeleton, prompt, s.view, progress=_report(progress))
        s.set_weights(weights)
        how = "with your rigidity paint" if prompt is not None else "without a rigidity prompt"
        return self._refresh(s, f"Predicted weights {how}.", skeleton_pad=False, rigidity_pad=False, joint=joint)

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
        progress(0.0, desc="Writing the rigged GLB…")
        glb, txt = s.export()
        return f"Exported {Path(glb).name} and {Path(txt).name}.", glb, [glb, txt]


def _need(s: Session | None) -> Session:
    if s is None:
        raise RigError("Load a mesh first: upload one or pick an example.")
    return s


def _report(progress: gr.Progress):
    """The Rigger's ``progress(fraction, message)`` callback, shown on Gradio's progress bar."""
    return lambda fraction, message: progress(fraction, desc=message)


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


def _end_session(request: gr.Request) -> None:
    shutil.rmtree(SESSIONS / (request.session_hash or "local"), ignore_errors=True)


def _pad(label: str, colors: list, size: int, elem_id: str) -> gr.ImageEditor:
    return gr.ImageEditor(
        label=label, elem_id=elem_id, type="pil", image_mode="RGBA", format="png", layers=False,
        sources=(), transforms=(), canvas_size=(CANVAS_SIZE,) * 2, fixed_canvas=True, height=CANVAS_SIZE + 80,
        brush=gr.Brush(colors=[_hex(c) for c in colors], color_mode="fixed", default_size=size),
        eraser=gr.Eraser(default_size=10),
    )  # fmt: skip


def build_demo(rigger: Rigger, example: str | None = None) -> gr.Blocks:
    """The Gradio app around a loaded `Rigger`.

    Args:
        rigger: the pipeline (`viprig.load()`).
        example: an ``assets/examples`` file name to load when a page opens, or None for an empty start.

    Returns:
        The ``gr.Blocks`` demo (not launched).
    """
    h = Handlers(rigger)
    gen = rigger.generate_skeleton
    # delete_cache: Gradio keeps every served file otherwise; drop them an hour after they were made
    with gr.Blocks(title="ViP-Rig", delete_cache=(600, 3600)) as demo:
        gr.Markdown(f"# ViP-Rig: sketch a skeleton, paint rigidity, get a rigged GLB\nWeights: `{rigger.description}`")
        state = gr.State(None)
        status = gr.Markdown("Upload a mesh or pick an example.", elem_id="status")
        with gr.Row():
            upload = gr.File(label="Mesh", file_types=list(MESH_EXTENSIONS), type="filepath", elem_id="upload")
            example_menu = gr.Dropdown(example_names(), value=example, label="Example", elem_id="example")
            view = gr.Dropdown(["auto", *View.CANONICAL], value="auto", label="View", elem_id="view")
        rounds = gr.Markdown(elem_id="rounds")
        with gr.Row():
            with gr.Column():
                gr.Markdown("### 1. Skeleton: red dots for joints, green lines for bones")
                skeleton_pad = _pad("Skeleton drawing", [JOINT_COLOR, BONE_COLOR], 4, "skeleton-pad")
                with gr.Row():
                    auto_btn = gr.Button("Auto rig", elem_id="auto-rig")
                    gen_btn = gr.Button("Generate skeleton", variant="primary", elem_id="generate")
                    undo_btn = gr.Button("Undo round", elem_id="undo")
                    clear_sk_btn = gr.Button("Clear drawing", elem_id="clear-skeleton")
                with gr.Accordion("Sampling", open=False):
                    seed = gr.Number(0, label="Seed", precision=0)
                    temperature = gr.Slider(
                        0.0, 2.0, value=_default(gen, "temperature", 0.0), step=0.05, label="Temperature (0: greedy)"
                    )
                    max_joints = gr.Slider(
                        2, MAX_JOINTS, value=_default(gen, "max_joints", MAX_JOINTS), step=1, label="Max joints"
                    )
                    method = gr.Radio(list(METHODS), value=METHODS[0], label="Skeleton from the drawing")
            with gr.Column():
                gr.Markdown("### 2. Skinning: red rigid, yellow transitional, blue flexible")
                rigidity_colors = [RIGIDITY_COLORS[k] for k in (RIGID, TRANSITIONAL, FLEXIBLE)]
                rigidity_pad = _pad("Rigidity painting", rigidity_colors, 12, "rigidity-pad")
                with gr.Row():
                    clear_rg_btn = gr.Button("Clear painting", elem_id="clear-rigidity")
                    derive_btn = gr.Button("Derive from weights", elem_id="derive")
                    predict_btn = gr.Button("Predict skinning", variant="primary", elem_id="predict")
        with gr.Row():
            skeleton_plot = gr.Plot(label="Mesh and skeleton", elem_id="skeleton-plot")
            with gr.Column():
                joint = gr.Dropdown([], label="Joint", type="value", elem_id="joint")
                weights_plot = gr.Plot(label="Weights of the joint", elem_id="weights-plot")
            rigidity_plot = gr.Plot(label="Rigidity field", elem_id="rigidity-plot")
        gr.Markdown("### 3. Export")
        with gr.Row():
            with gr.Column(scale=1):
                export_btn = gr.Button("Export rigged GLB + rig.txt", variant="primary", elem_id="export")
                files = gr.File(label="Downloads", file_count="multiple", interactive=False, elem_id="downloads")
            preview = gr.Model3D(
                label="Rigged GLB (plays its preview animation)", height=420, elem_id="preview", scale=2
            )

        outputs = [status, state, skeleton_pad, rigidity_pad, rounds, skeleton_plot, joint, weights_plot, rigidity_plot]
        decode = [seed, temperature, max_joints]
        upload.upload(h.open_file, [upload, view], outputs, api_name="upload")
        example_menu.input(h.open_example, [example_menu, view], outputs, api_name="example")
        view.input(h.set_view, [state, view], outputs, api_name="view")
        auto_btn.click(h.auto_rig, [state, *decode], outputs, api_name="auto_rig")
        gen_btn.click(h.generate, [state, skeleton_pad, *decode, method], outputs, api_name="generate")
        undo_btn.click(h.undo, [state], outputs, api_name="undo")
        clear_sk_btn.click(h.clear_skeleton_pad, [state], [status, skeleton_pad], api_name="clear_drawing")
        clear_rg_btn.click(h.clear_rigidity_pad, [state], [status, rigidity_pad], api_name="clear_painting")
        derive_btn.click(h.derive_rigidity, [state], [status, rigidity_pad], api_name="derive")
        predict_btn.click(h.predict, [state, rigidity_pad, joint], outputs, api_name="predict")
        joint.input(h.show_joint, [state, joint], [status, weights_plot], api_name="joint")
        export_btn.click(h.export, [state], [status, preview, files], api_name="export")
        if example:
            demo.load(h.open_example, [example_menu, view], outputs, api_name=False)
        demo.unload(_end_session)
    return demo


def main() -> None:
    """Parse the command line, load the weights, launch."""
    parser = argparse.ArgumentParser(description="ViP-Rig web app")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0 for the network)")
    parser.add_argument("--port", type=int, default=7860)
    parser.add_argument("--share", action="store_true", help="create a public gradio.live link")
    parser.add_argument("--example", default=None, help=f"example to load on start (default: {DEFAULT_EXAMPLE})")
    parser.add_argument("--weights", default=None, help="checkpoint folder (default: the embedded weights)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO)
    names = example_names()
    if args.example is not None and args.example not in names:
        parser.error(f"unknown example '{args.example}'; choose from: {', '.join(names) or '(none installed)'}")
    rigger = load(args.weights)
    default = DEFAULT_EXAMPLE if DEFAULT_EXAMPLE in names else (names[0] if names else None)
    demo = build_demo(rigger, example=args.example or default)
    demo.queue().launch(server_name=args.host, server_port=args.port, share=args.share)


if __name__ == "__main__":
    main()
