"""The app's page: components, and which handler each button runs (DESIGN §1)."""

from __future__ import annotations

import inspect

import gradio as gr

from ..mesh import MESH_EXTENSIONS
from ..pipeline import Rigger
from ..prompts.rigidity import FLEXIBLE, RIGID, RIGIDITY_COLORS, TRANSITIONAL
from ..prompts.skeletal import BONE_COLOR, JOINT_COLOR
from ..session import CANVAS_SIZE
from ..skeleton import MAX_JOINTS
from ..view import View
from .canvas import read_canvas_js
from .handlers import METHODS, Handlers, end_session, example_names


def _default(fn, name: str, fallback):
    """The default of ``fn``'s keyword ``name`` (so the sliders start where the rigger does)."""
    param = inspect.signature(fn).parameters.get(name)
    return fallback if param is None or param.default in (inspect.Parameter.empty, None) else param.default


def _hex(color) -> str:
    return color if isinstance(color, str) else "#{:02x}{:02x}{:02x}".format(*[int(c) for c in color[:3]])


def _pad(label: str, colors: list, size: int, elem_id: str) -> gr.ImageEditor:
    return gr.ImageEditor(
        label=label, elem_id=elem_id, type="pil", image_mode="RGBA", format="png", layers=False,
        sources=(), transforms=(), canvas_size=(CANVAS_SIZE,) * 2, fixed_canvas=True, height=CANVAS_SIZE + 80,
        brush=gr.Brush(colors=[_hex(c) for c in colors], color_mode="fixed", default_size=size),
        eraser=gr.Eraser(default_size=10),
    )  # fmt: skip


def _canvas_input(elem_id: str) -> gr.Textbox:
    # Carries a pad's canvas layers from `read_canvas_js` to the handler; never shown, empty for API callers.
    return gr.Textbox("", visible=False, elem_id=f"{elem_id}-canvas")


def build_demo(rigger: Rigger, example: str | None = None) -> gr.Blocks:
    """The Gradio app around a loaded `Rigger`.

    Launch it with ``head=viprig.ui.HEAD`` (as `viprig.ui.launch` does): without it the model buttons read
    the editors' own values, which can lag behind what the person drew (see `viprig.ui.canvas`).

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
                skeleton_canvas = _canvas_input("skeleton-pad")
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
                rigidity_canvas = _canvas_input("rigidity-pad")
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
        # Progress shows on the status line only. A pad that is an event's input and output kept the event's
        # progress overlay after it ended (Gradio 6.33), hiding the pad's toolbar until the next event.
        on = {"show_progress_on": [status]}
        upload.upload(h.open_file, [upload, view], outputs, api_name="upload", **on)
        example_menu.input(h.open_example, [example_menu, view], outputs, api_name="example", **on)
        view.input(h.set_view, [state, view], outputs, api_name="view", **on)
        auto_btn.click(h.auto_rig, [state, *decode], outputs, api_name="auto_rig", **on)
        # The canvas input comes last, so API callers may leave it out (they send the pad itself).
        gen_inputs = [state, skeleton_pad, *decode, method, skeleton_canvas]
        gen_js = read_canvas_js("skeleton-pad", len(gen_inputs) - 1)
        gen_btn.click(h.generate, gen_inputs, outputs, api_name="generate", js=gen_js, **on)
        undo_btn.click(h.undo, [state], outputs, api_name="undo", **on)
        clear_sk_btn.click(h.clear_skeleton_pad, [state], [status, skeleton_pad], api_name="clear_drawing", **on)
        clear_rg_btn.click(h.clear_rigidity_pad, [state], [status, rigidity_pad], api_name="clear_painting", **on)
        derive_btn.click(h.derive_rigidity, [state], [status, rigidity_pad], api_name="derive", **on)
        predict_inputs = [state, rigidity_pad, joint, rigidity_canvas]
        predict_js = read_canvas_js("rigidity-pad", len(predict_inputs) - 1)
        predict_btn.click(h.predict, predict_inputs, outputs, api_name="predict", js=predict_js, **on)
        joint.input(h.show_joint, [state, joint], [status, weights_plot], api_name="joint")
        export_btn.click(h.export, [state], [status, preview, files], api_name="export", **on)
        if example:
            demo.load(h.open_example, [example_menu, view], outputs, api_name=False, **on)
        demo.unload(end_session)
    return demo
