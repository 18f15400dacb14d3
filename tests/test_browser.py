"""End to end in a real browser: pick an example, sketch a skeleton, paint rigidity, export, validate.

Chromium comes from Debian and Playwright drives it (DESIGN §9); WebGL is software-rendered, so every
wait is generous and there is one test. Screenshots of each step go to docs/screenshots/ (they are the
README's pictures). Until trained weights ship, "generate" and "predict" answer with the rigger's
message; the export then writes the example's own rig, which must still pass the Khronos validator.
"""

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
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    import app
    from viprig.pipeline import load

    if EXAMPLE not in app.example_names():
        pytest.skip(f"assets/examples/{EXAMPLE} is missing (python tools/make_examples.py)")
    demo = app.build_demo(load())
    port = _free_port()
    demo.launch(server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True)
    yield f"http://127.0.0.1:{port}/"
    demo.close()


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


def test_sketch_paint_export_in_the_browser(url, tmp_path):
    from playwright.sync_api import sync_playwright

    from viprig.prompts.rigidity import FLEXIBLE, RIGID, RIGIDITY_COLORS
    from viprig.prompts.skeletal import BONE_COLOR, JOINT_COLOR

    SHOTS.mkdir(parents=True, exist_ok=True)
    uv, order, bones = _stroke_plan(tmp_path)
    start = time.monotonic()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        page = browser.new_page(viewport={"width": 1400, "height": 1800}, accept_downloads=True)
        page.set_default_timeout(WAIT_MS)
        status = page.locator("#status")

        def ready(*pads: str) -> None:
            # An editor shows its toolbar again once it has loaded the value an event sent it.
            for elem_id in pads:
                page.locator(f"#{elem_id}").get_by_role("button", name="Zoom in").wait_for(state="visible")

        def step(button: str, expect: str, shot: str, pads=("skeleton-pad", "rigidity-pad")) -> str:
            before = status.inner_text()
            page.locator(f"#{button}").click()
            deadline = time.monotonic() + WAIT_MS / 1000
            while (now := status.inner_text()) == before or not re.search(expect, now):
                assert time.monotonic() < deadline, f"no '{expect}' after {button}; status: {now}"
                time.sleep(0.25)
            time.sleep(1.0)  # the pads fade their old value out only after the status changes
            ready(*pads)
            page.screenshot(path=SHOTS / shot, full_page=True)
            return now

        page.goto(url, wait_until="load")
        page.locator("#example input").click()
        page.get_by_role("option", name=EXAMPLE).click()
        status.get_by_text(f"Loaded {EXAMPLE}").wait_for()
        ready("skeleton-pad", "rigidity-pad")
        page.screenshot(path=SHOTS / "01_example_loaded.png", full_page=True)

        # Prompt-first rigging: a clean pad, green bones, then red joint dots on top.
        step("clear-skeleton", "Cleared the drawing", "02_clear_pad.png")
        pad = Pad(page, "skeleton-pad")
        pad.colour(BONE_COLOR)
        for a, b in bones:
            pad.line(uv[a], uv[b])
        pad.colour(JOINT_COLOR)
        for j in order:
            pad.dot(uv[j])
        page.screenshot(path=SHOTS / "03_skeleton_sketch.png", full_page=True)
        generated = step("generate", "Generated|weights", "04_generate_skeleton.png")
        assert "Traceback" not in generated

        # Skinning: flexible paint along the first bone, a rigid dab at the last joint drawn.
        paint = Pad(page, "rigidity-pad")
        paint.colour(RIGIDITY_COLORS[FLEXIBLE])
        paint.line(uv[bones[0][0]], uv[bones[0][1]])
        paint.colour(RIGIDITY_COLORS[RIGID])
        paint.dot(uv[order[-1]])
        page.screenshot(path=SHOTS / "05_rigidity_paint.png", full_page=True)
        predicted = step("predict", "Predicted|weights", "06_predict_skinning.png")
        assert "Traceback" not in predicted
        step("derive", "derived", "07_derive_rigidity.png")

        step("export", "Exported", "08_export.png", pads=())
        link = page.locator("#downloads a[href$='.glb']").first
        with page.expect_download() as download:
            link.click()
        glb = tmp_path / "exported.glb"
        download.value.save_as(glb)
        time.sleep(3.0)  # let the Model3D viewer load the GLB and start its animation
        page.locator("#preview").screenshot(path=SHOTS / "09_glb_preview.png")
        browser.close()

    assert glb.read_bytes()[:4] == b"glTF"
    validator = REPO / "tools" / "validate_gltf.mjs"
    if validator.exists() and shutil.which("node"):
        proc = subprocess.run(["node", str(validator), str(glb)], capture_output=True, text=True, cwd=REPO)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    assert time.monotonic() - start < 180, "the browser session should stay under 3 minutes"
