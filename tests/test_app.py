"""The web app: `Session` logic, and the launched app driven through gradio_client like a person would.

Until trained weights ship, the model buttons answer with the rigger's message; everything else
(upload, render, drawing pads, plots, export of a loaded rig) must work end to end.
"""

import base64
import io
import json
import os
import socket
from pathlib import Path

import numpy as np
import pytest
from _toy import toy_rig
from PIL import Image

from viprig import RigError
from viprig.prompts.drawing import read_rigidity_drawing
from viprig.prompts.rigidity import RIGIDITY_COLORS
from viprig.prompts.skeletal import strokes_from_skeleton
from viprig.session import CANVAS_SIZE, Session

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("app")
    rig = toy_rig()
    rig.mesh.export(d / "tube.obj")
    rig.export_glb(d / "tube.glb")
    (d / "broken.glb").write_bytes(b"glTF not really")
    return {"dir": d, "obj": d / "tube.obj", "glb": d / "tube.glb", "broken": d / "broken.glb"}


# ---- Session (no server) ------------------------------------------------------------------------


def test_session_loads_the_rig_inside_a_glb(files, tmp_path):
    s = Session.open(files["glb"], tmp_path, view="front")
    assert s.skeleton.num_joints == 3 and s.weights.shape == (len(s.mesh.vertices), 3)
    assert s.view_name == "front" and s.rendering().size == (CANVAS_SIZE, CANVAS_SIZE)
    pad = s.skeleton_canvas()
    assert len(pad["layers"]) == 1 and pad["layers"][0].mode == "RGBA"
    assert np.asarray(pad["layers"][0])[..., 3].any()  # the rig is drawn on the pad


def test_session_rounds_and_undo(files, tmp_path):
    s = Session.open(files["obj"], tmp_path, view="front")
    assert s.skeleton is None and s.skeleton_canvas()["layers"] == []
    with pytest.raises(RigError, match="no skeleton"):
        s.rig  # noqa: B018
    first = toy_rig().skeleton
    s.push(first, "auto rig")
    s.set_weights(toy_rig().weights)
    s.push(first.transformed(1.0, np.array([0.0, 0.1, 0.0])), "prompt")
    assert s.weights is None and "round 2 of 2 (prompt)" in s.describe_rounds()
    s.undo()
    assert s.skeleton is first and s.weights is not None  # weights come back with their round
    with pytest.raises(RigError, match="Nothing to undo"):
        s.undo()


def test_derived_rigidity_reads_back_as_a_prompt(files, tmp_path):
    s = Session.open(files["glb"], tmp_path, view="front")
    pad = s.rigidity_canvas(from_weights=True)
    layer = np.asarray(pad["layers"][0])
    colours = {tuple(c) for c in layer[layer[..., 3] > 0][:, :3]}
    assert colours and colours <= set(RIGIDITY_COLORS.values())  # flat brush colours, editable as paint
    prompt = s.read_rigidity_pad(pad)
    assert prompt.image.size == (s.view.size, s.view.size) and (prompt.levels >= 0).any()
    assert s.read_rigidity_pad(s.rigidity_canvas()) is None  # nothing painted: no prompt
    assert np.asarray(read_rigidity_drawing(pad, size=64)).shape == (64, 64, 3)


def test_export_writes_glb_and_rig_txt(files, tmp_path):
    s = Session.open(files["glb"], tmp_path, view="front")
    glb, txt = s.export()
    assert glb.endswith(".glb") and txt.endswith("_rig.txt")
    assert os.path.getsize(glb) > 0 and os.path.getsize(txt) > 0


# ---- the launched app ----------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def client():
    from gradio_client import Client

    from viprig import ui
    from viprig.pipeline import load

    demo = ui.build_demo(load())
    port = _free_port()
    ui.launch(demo, server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True)
    yield Client(f"http://127.0.0.1:{port}/", verbose=False)
    demo.close()


def _fresh(client):
    # Each test gets its own browser-like session (its own gr.State and temp folder).
    from gradio_client import Client

    return Client(client.src, verbose=False)


def _is_warning(status: str) -> bool:
    return status.startswith("**⚠") and "Traceback" not in status


def test_upload_renders_and_plots(client, files):
    from gradio_client import handle_file

    status, skeleton_pad, rigidity_pad, rounds, skeleton_plot, joint, *_ = client.predict(
        handle_file(str(files["obj"])), "front", api_name="/upload"
    )
    assert status.startswith("Loaded tube.obj"), status
    assert Image.open(skeleton_pad["background"]).size == (CANVAS_SIZE, CANVAS_SIZE)
    assert skeleton_pad["layers"] == [] and "front" in rounds
    assert skeleton_plot["type"] == "plotly"


def test_bad_input_gives_messages_not_tracebacks(client, files):
    from gradio_client import handle_file
    from gradio_client.exceptions import AppError

    c = _fresh(client)
    assert "Load a mesh first" in c.predict(0, 1.0, 64, api_name="/auto_rig")[0]
    assert "Load a mesh first" in c.predict(api_name="/export")[0]
    status = c.predict(handle_file(str(files["broken"])), "auto", api_name="/upload")[0]
    assert _is_warning(status) and "broken.glb" in status
    c.predict(handle_file(str(files["obj"])), "front", api_name="/upload")
    assert "Nothing to undo" in c.predict(api_name="/undo")[0]
    assert _is_warning(c.predict(api_name="/derive")[0])  # no weights yet
    assert "Make a skeleton first" in c.predict(None, None, api_name="/predict")[0]
    with pytest.raises(AppError, match="not in the list of choices"):  # Gradio checks menus itself
        c.predict("sideways", api_name="/view")


def test_rigged_glb_round_trip(client, files):
    from gradio_client import handle_file

    c = _fresh(client)
    out = c.predict(handle_file(str(files["glb"])), "front", api_name="/upload")
    assert "its rig was loaded" in out[0]
    assert len(out[1]["layers"]) == 1  # the rig's skeleton is on the pad, editable
    assert [name for name, _ in out[5]["choices"]] == ["root", "mid", "tip"]
    status, plot = c.predict(1, api_name="/joint")
    assert plot["type"] == "plotly"
    status, rigidity_pad = c.predict(api_name="/derive")
    assert "derived" in status and len(rigidity_pad["layers"]) == 1
    status, preview, downloads = c.predict(api_name="/export")
    assert status.startswith("Exported"), status
    assert preview.endswith(".glb") and {os.path.splitext(p)[1] for p in downloads} == {".glb", ".txt"}


def test_model_buttons_work_or_explain(client, files, tmp_path):
    from gradio_client import handle_file

    c = _fresh(client)
    c.predict(handle_file(str(files["glb"])), "front", api_name="/upload")
    rig = toy_rig()
    s = Session.open(files["glb"], tmp_path, view="front")
    layer = tmp_path / "strokes.png"
    strokes_from_skeleton(rig.skeleton, s.canvas_view).save(layer)
    background = tmp_path / "bg.png"
    s.rendering().save(background)
    pad = {"background": handle_file(str(background)), "layers": [handle_file(str(layer))], "composite": None}
    results = [
        c.predict(pad, 0, 1.0, 64, api_name="/generate")[0],
        c.predict(0, 1.0, 64, api_name="/auto_rig")[0],
        c.predict(None, 0, api_name="/predict")[0],
    ]
    for status in results:
        # Either the model ran, or the rigger's own message says why not (no weights yet).
        assert not status.startswith("**⚠") or ("weights" in status and "Traceback" not in status), status
    from viprig.ui import METHODS

    joints = {}
    for m in METHODS:  # held to the drawing, free, and the geometric lift
        status = c.predict(pad, 0, 0.0, 64, m, api_name="/generate")[0]
        assert status.startswith("Generated"), (m, status)
        joints[m] = int(status.split()[1])
    held, _free, lift = METHODS
    assert joints[held] == joints[lift] == rig.skeleton.num_joints, joints


def _data_url(image: Image.Image) -> str:
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode()


def test_the_canvas_sent_with_the_click_wins_over_a_stale_pad(client, files, tmp_path):
    """What the browser's canvas showed at the click is what generate and predict read (viprig.ui.canvas)."""
    from gradio_client import handle_file

    from viprig.ui import METHODS

    c = _fresh(client)
    c.predict(handle_file(str(files["glb"])), "front", api_name="/upload")
    s = Session.open(files["glb"], tmp_path, view="front")
    background = tmp_path / "bg.png"
    s.rendering().save(background)
    # The editor's own value lags behind: the cleared pad the server last sent, no strokes.
    stale = {"background": handle_file(str(background)), "layers": [], "composite": None}
    strokes = strokes_from_skeleton(toy_rig().skeleton, s.canvas_view)
    canvas = json.dumps([_data_url(strokes)])
    assert "pad is empty" in c.predict(stale, 0, 0.0, 64, METHODS[2], "", api_name="/generate")[0]
    status = c.predict(stale, 0, 0.0, 64, METHODS[2], canvas, api_name="/generate")[0]
    assert status.startswith(f"Generated {toy_rig().skeleton.num_joints} joints"), status
    # An empty canvas is an empty drawing, even when the editor's value still holds strokes.
    strokes.save(tmp_path / "strokes.png")
    drawn = {"background": handle_file(str(background)), "layers": [handle_file(str(tmp_path / "strokes.png"))]}
    blank = json.dumps([_data_url(Image.new("RGBA", strokes.size))])
    status = c.predict({**drawn, "composite": None}, 0, 0.0, 64, METHODS[2], blank, api_name="/generate")[0]
    assert "pad is empty" in status, status
    # The rigidity pad: paint sent with the click steers the prediction; no canvas, no paint.
    paint = s.rigidity_canvas(from_weights=True)["layers"][0]
    status = c.predict(stale, 0, json.dumps([_data_url(paint)]), api_name="/predict")[0]
    assert status.startswith("Predicted weights with your rigidity paint"), status
    status = c.predict(stale, 0, "", api_name="/predict")[0]
    assert status.startswith("Predicted weights without a rigidity prompt"), status


def test_a_canvas_that_is_not_png_data_urls_is_refused():
    from viprig.ui.canvas import pad_with_canvas

    pad = {"background": None, "layers": [], "composite": None}
    assert pad_with_canvas(pad, "") is pad and pad_with_canvas(None, None) is None
    for bad in ("not json", json.dumps({"a": 1}), json.dumps(["data:image/png;base64,@@@"]), json.dumps(["x"])):
        with pytest.raises(RigError, match="Could not read the drawing"):
            pad_with_canvas(pad, bad)
    with pytest.raises(RigError, match="Could not read the drawing"):  # too many pixels, refused before decoding
        pad_with_canvas(pad, json.dumps([_data_url(Image.new("RGBA", (5000, 8)))]))
    layer = Image.new("RGBA", (16, 16), (255, 0, 0, 255))
    out = pad_with_canvas(pad, json.dumps([_data_url(layer)]))
    assert out["composite"] is None and np.array_equal(np.asarray(out["layers"][0]), np.asarray(layer))


def test_long_stages_report_progress(files, tmp_path):
    """Reading the drawing, decoding, skinning and export each say what they do on the progress bar."""
    from viprig.pipeline import load
    from viprig.ui import METHODS, Handlers

    seen = []

    def progress(fraction, desc=None):
        seen.append((float(fraction), desc))

    h = Handlers(load())
    s = Session.open(files["glb"], tmp_path, view="front")
    status = h.generate(s, s.skeleton_canvas(), 0, 0.0, 64, METHODS[0], "", progress=progress)[0]
    assert status.startswith("Generated"), status
    messages = [m for _, m in seen]
    assert messages[0] == "Reading your drawing…" and len(messages) > 3, messages  # the rigger's stages too
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and 0 <= fractions[0] and fractions[-1] <= 1, seen
    for call, first in (
        (lambda p: h.predict(s, s.rigidity_canvas(), None, "", progress=p), "Reading your rigidity painting…"),
        (lambda p: h.export(s, progress=p), "Writing the rigged GLB and RigNet rig.txt…"),
    ):
        seen.clear()
        status = call(progress)[0]
        assert not status.startswith("**⚠"), status
        assert seen and seen[0][1] == first, seen
