"""End to end in a real browser: pick an example, sketch a skeleton, paint rigidity, export, validate.

Chromium comes from Debian and Playwright drives it (DESIGN §9); WebGL is software-rendered, so every
wait is generous and on a condition of the page (a status line, a pad's toolbar, a download link), never
a fixed sleep. Screenshots of each step go to docs/screenshots/ (they are the README's pictures).

The second test draws and presses the model buttons at once, with every core busy (`cpu_burner`): the
moment a drawing pad is still loading the value the server sent it, and Gradio's editor would send that
value instead of the strokes (`viprig.ui.canvas`). The app must act on what was drawn.
"""

import contextlib
import io
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHOTS = REPO / "docs" / "screenshots"
CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
]  # fmt: skip
EXAMPLE = "synth_quadruped.glb"
WAIT_MS = 90_000  # SwiftShader on two shared cores: a UI round trip can take tens of seconds
BURN_S = 900  # the burner's own bound: longer than the loaded test needs, short if a run is abandoned

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def url():
    pytest.importorskip("playwright")
    if not os.path.exists(CHROMIUM):
        pytest.skip("Debian chromium is not installed (apt-get install chromium)")
    from viprig import ui
    from viprig.pipeline import load

    if EXAMPLE not in ui.example_names():
        pytest.skip(f"assets/examples/{EXAMPLE} is missing (python tools/make_examples.py)")
    demo = ui.build_demo(load())
    port = _free_port()
    ui.launch(demo, server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True)
    yield f"http://127.0.0.1:{port}/"
    demo.close()


@contextlib.contextmanager
def cpu_burner(seconds: float, processes: int = 1):
    """A busy background process: spinning subprocesses that stop by themselves after ``seconds``, killed on exit.

    Args:
        seconds: upper bound on how long they spin, even if the test never reaches its ``finally``.
        processes: how many (one keeps a core busy, as another program on the machine would).

    Yields:
        The `subprocess.Popen` objects.
    """
    code = f"import time\nend = time.monotonic() + {float(seconds)}\nwhile time.monotonic() < end:\n    pass\n"
    procs = []
    try:
        for _ in range(processes):
            procs.append(subprocess.Popen([sys.executable, "-c", code]))
        yield procs
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait(timeout=30)


def _stroke_plan(workdir: Path):
    """Canvas pixels of the example's own joints, so the drawing lands on the body like a person's would."""
    from viprig.session import Session

    s = Session.open(REPO / "assets" / "examples" / EXAMPLE, workdir, view="auto")
    uv = s.canvas_view.project(s.skeleton.joints)[0]
    order = s.skeleton.depth_first_order()[:6]  # root and the first chain: a sparse sketch
    bones = [(int(s.skeleton.parents[j]), j) for j in order if s.skeleton.parents[j] in order]
    return uv, order, bones


class Pad:
    """A gr.ImageEditor on the page: maps canvas pixels to the screen, picks colours, draws."""

    def __init__(self, page, elem_id: str):
        self.page, self.root = page, page.locator(f"#{elem_id}")
        box = self.root.locator("canvas").first.bounding_box()
        zoom = float(re.search(r"(\d+)%", self.root.inner_text()).group(1)) / 100
        self.centre, self.zoom = (box["x"] + box["width"] / 2, box["y"] + box["height"] / 2), zoom

    def xy(self, uv) -> tuple[float, float]:
        from viprig.session import CANVAS_SIZE

        return tuple(c + (float(p) - CANVAS_SIZE / 2) * self.zoom for c, p in zip(self.centre, uv))

    def colour(self, rgb: tuple[int, int, int]) -> None:
        self.root.get_by_role("button", name="Color").click()
        self.root.locator(f'button.color[style*="rgb({rgb[0]}, {rgb[1]}, {rgb[2]})"]').click()

    def line(self, a, b, steps: int = 3) -> None:
        self.page.mouse.move(*self.xy(a))
        self.page.mouse.down()
        for t in np.linspace(0, 1, steps + 1)[1:]:
            self.page.mouse.move(*self.xy(np.asarray(a) + t * (np.asarray(b) - np.asarray(a))))
        self.page.mouse.up()

    def dot(self, p) -> None:
        self.line(p, np.asarray(p) + 1.0, steps=1)


class Page:
    """The app in one browser page: status line, pads, buttons, each wait on a condition of the page."""

    def __init__(self, page, shots: bool = True):
        self.page, self.status, self.shots = page, page.locator("#status"), shots

    def open_example(self, name: str) -> None:
        self.page.locator("#example input").click()
        self.page.get_by_role("option", name=name).click()
        self.status.get_by_text(f"Loaded {name}").wait_for()
        self.settled("skeleton-pad", "rigidity-pad")

    def settled(self, *pads: str) -> None:
        """Wait until each pad shows its toolbar and no longer shows an event's progress (it has its value)."""
        for elem_id in pads:
            self.page.locator(f"#{elem_id}").get_by_role("button", name="Zoom in").wait_for(state="visible")
        busy = "ids => ids.every(id => !/processing|queue:|\\d+\\.\\ds/.test(document.getElementById(id).innerText))"
        self.page.wait_for_function(busy, arg=list(pads), timeout=WAIT_MS)

    def press(self, button: str, expect: str, shot: str | None = None, pads=("skeleton-pad", "rigidity-pad")) -> str:
        """Click a button and wait for its answer: a new status line matching ``expect`` (or a warning) with no
        progress bar left on it, then for the pads it refreshed. Returns the status line."""
        before = self.status.inner_text()
        self.page.locator(f"#{button}").click()
        self.page.wait_for_function(
            "([before, expect]) => { const now = document.getElementById('status').innerText;"
            " const busy = /\\d%|\\d\\.\\ds\\b/.test(now);"  # the progress bar and timer of a running event
            " return now !== before && !busy && (new RegExp(expect).test(now) || now.includes('⚠')); }",
            arg=[before, expect],
            timeout=WAIT_MS,
        )
        now = self.status.inner_text()
        self.settled(*pads)
        self.shot(shot)
        return now

    def shot(self, name: str | None) -> None:
        if self.shots and name:
            self.page.screenshot(path=SHOTS / name, full_page=True)


def _draw_skeleton(page, uv, order, bones) -> None:
    """Green bones, then red joint dots on top, like a person sketching over the rendering."""
    from viprig.prompts.skeletal import BONE_COLOR, JOINT_COLOR

    pad = Pad(page, "skeleton-pad")
    pad.colour(BONE_COLOR)
    for a, b in bones:
        pad.line(uv[a], uv[b])
    pad.colour(JOINT_COLOR)
    for j in order:
        pad.dot(uv[j])


def _paint_rigidity(page, uv, order, bones) -> None:
    """Flexible paint along the first bone, a rigid dab at the last joint drawn."""
    from viprig.prompts.rigidity import FLEXIBLE, RIGID, RIGIDITY_COLORS

    paint = Pad(page, "rigidity-pad")
    paint.colour(RIGIDITY_COLORS[FLEXIBLE])
    paint.line(uv[bones[0][0]], uv[bones[0][1]])
    paint.colour(RIGIDITY_COLORS[RIGID])
    paint.dot(uv[order[-1]])


def _wait_drawn(viewer) -> None:
    """Wait until a 3D viewer shows something on its white background (read back as screenshots)."""
    from PIL import Image

    deadline = time.monotonic() + WAIT_MS / 1000
    while True:
        inside = np.asarray(Image.open(io.BytesIO(viewer.screenshot())).convert("L"))[30:-5, 5:-5]  # no label
        if (inside < 245).mean() > 0.003:  # the mesh covers a few percent of the view; an empty one is flat
            return
        assert time.monotonic() < deadline, "the 3D preview stayed blank"
        time.sleep(0.5)  # the polling interval of the check above


def _browser(pw):
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
    page = browser.new_page(viewport={"width": 1400, "height": 1800}, accept_downloads=True)
    page.set_default_timeout(WAIT_MS)
    return browser, page


def test_sketch_paint_export_in_the_browser(url, tmp_path):
    from playwright.sync_api import sync_playwright

    SHOTS.mkdir(parents=True, exist_ok=True)
    uv, order, bones = _stroke_plan(tmp_path)
    start = time.monotonic()
    with sync_playwright() as pw:
        browser, page = _browser(pw)
        app = Page(page)
        page.goto(url, wait_until="load")
        app.open_example(EXAMPLE)
        app.shot("01_example_loaded.png")

        # Prompt-first rigging: a clean pad, then the sketch.
        app.press("clear-skeleton", "Cleared the drawing", "02_clear_pad.png")
        _draw_skeleton(page, uv, order, bones)
        app.shot("03_skeleton_sketch.png")
        generated = app.press("generate", "Generated", "04_generate_skeleton.png")
        assert generated.startswith("Generated"), generated

        _paint_rigidity(page, uv, order, bones)
        app.shot("05_rigidity_paint.png")
        predicted = app.press("predict", "Predicted", "06_predict_skinning.png")
        assert predicted.startswith("Predicted weights with your rigidity paint"), predicted
        app.press("derive", "derived", "07_derive_rigidity.png")

        app.press("export", "Exported", "08_export.png", pads=())
        link = page.locator("#downloads a[href$='.glb']").first
        with page.expect_download() as download:
            link.click()
        glb = tmp_path / "exported.glb"
        download.value.save_as(glb)
        _wait_drawn(page.locator("#preview"))  # the Model3D viewer shows the rigged mesh
        page.locator("#preview").screenshot(path=SHOTS / "09_glb_preview.png")
        browser.close()

    assert glb.read_bytes()[:4] == b"glTF"
    validator = REPO / "tools" / "validate_gltf.mjs"
    if validator.exists() and shutil.which("node"):
        proc = subprocess.run(["node", str(validator), str(glb)], capture_output=True, text=True, cwd=REPO)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    # About 3 minutes alone on two idle cores; 8 on two cores shared with other test runs. The bound catches
    # a hang or a many-fold slowdown, not the machine's load.
    elapsed = time.monotonic() - start
    print(f"browser session: {elapsed:.0f} s")
    assert elapsed < 900, f"the browser session took {elapsed:.0f} s (about 180 s on two idle cores)"


def test_drawing_reaches_the_model_under_cpu_load(url, tmp_path):
    """Draw the moment a pad shows its new value, press at once, with a core kept busy: the drawing is what counts."""
    from playwright.sync_api import sync_playwright

    uv, order, bones = _stroke_plan(tmp_path)
    with sync_playwright() as pw, cpu_burner(seconds=BURN_S) as burners:
        browser, page = _browser(pw)
        app = Page(page, shots=False)
        page.goto(url, wait_until="load")
        app.open_example(EXAMPLE)
        # The page script holds both editors, so the buttons send the canvases, not the editors' values.
        assert page.evaluate("(window.__viprigEditors || []).length") >= 2
        app.press("clear-skeleton", "Cleared the drawing", pads=("skeleton-pad",))
        _draw_skeleton(page, uv, order, bones)
        assert all(p.poll() is None for p in burners), "the CPU burner stopped before the click"
        generated = app.press("generate", "Generated", pads=("skeleton-pad",))
        assert generated.startswith("Generated"), generated
        app.press("clear-rigidity", "Cleared the painting", pads=("rigidity-pad",))
        _paint_rigidity(page, uv, order, bones)
        assert all(p.poll() is None for p in burners), "the CPU burner stopped before the click"
        predicted = app.press("predict", "Predicted", pads=())
        assert predicted.startswith("Predicted weights with your rigidity paint"), predicted
        browser.close()
