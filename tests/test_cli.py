"""`python -m viprig`: render the drawing canvas, rig headless, and fail with a one-line message."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _toy import toy_rig
from PIL import Image

from viprig.__main__ import main
from viprig.session import CANVAS_SIZE

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("cli")
    rig = toy_rig()
    rig.mesh.export(d / "tube.obj")
    rig.export_glb(d / "tube.glb")
    (d / "not_an_image.png").write_text("hello")
    return {"dir": d, "obj": d / "tube.obj", "glb": d / "tube.glb", "bad_png": d / "not_an_image.png"}


def _run(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYOPENGL_PLATFORM="egl")
    return subprocess.run([sys.executable, "-m", "viprig", *args], cwd=REPO, env=env, capture_output=True, text=True)


def test_render_writes_the_canvas_and_names_the_view(files):
    out = files["dir"] / "view.png"
    proc = _run("render", str(files["obj"]), "-o", str(out), "--view", "front")
    assert proc.returncode == 0, proc.stderr
    assert "view 'front'" in proc.stdout
    img = Image.open(out)
    assert img.size == (CANVAS_SIZE, CANVAS_SIZE)
    assert (np.asarray(img.convert("L")) < 250).any()  # the tube is on it


def test_render_with_the_files_own_skeleton(files, capsys):
    out = files["dir"] / "with_skeleton.png"
    assert main(["render", str(files["glb"]), "-o", str(out), "--view", "front", "--skeleton"]) == 0
    rgb = np.asarray(Image.open(out).convert("RGB")).astype(int)
    green = (rgb[..., 1] > 150) & (rgb[..., 0] < 80) & (rgb[..., 2] < 80)
    assert green.sum() > 50  # the bones are drawn


def test_user_errors_exit_2_without_traceback(files):
    proc = _run("rig", str(files["dir"] / "missing.obj"), "-o", str(files["dir"] / "x.glb"))
    assert proc.returncode == 2
    assert "No mesh file" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["render", "{obj}", "-o", "{dir}/v.png", "--view", "sideways"], "Unknown view"),
        (["render", "{obj}", "-o", "{dir}/v.png", "--skeleton"], "holds no rig"),
        (["rig", "{obj}", "-o", "{dir}/out.fbx"], "must end with .glb"),
        (["rig", "{obj}", "-o", "{dir}/out.glb", "--skeleton-prompt", "{dir}/nope.png"], "No skeleton prompt image"),
        (["rig", "{obj}", "-o", "{dir}/out.glb", "--rigidity-prompt", "{bad_png}"], "Could not read the rigidity"),
    ],
)
def test_user_errors_are_one_line(files, capsys, args, message):
    fmt = {k: str(v) for k, v in files.items()}
    assert main([a.format(**fmt) for a in args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith("viprig: error: ") and err.count("\n") == 1


def test_rig_from_a_drawn_prompt_writes_glb_and_rignet(files, capsys):
    # The canvas with the file's own skeleton drawn on it is a valid skeletal prompt for the same view.
    prompt = files["dir"] / "prompt.png"
    assert main(["render", str(files["glb"]), "-o", str(prompt), "--view", "front", "--skeleton"]) == 0
    out, rignet = files["dir"] / "out.glb", files["dir"] / "rignet"
    args = ["rig", str(files["obj"]), "--skeleton-prompt", str(prompt), "--view", "front", "--seed", "1"]
    assert main([*args, "-o", str(out), "--rignet", str(rignet)]) == 0, capsys.readouterr().err
    assert out.read_bytes()[:4] == b"glTF" and list(rignet.glob("*_rig.txt")) and list(rignet.glob("*.obj"))
    assert main([*args, "-o", str(files["dir"] / "rig.txt")]) == 0
    assert (files["dir"] / "rig.txt").read_text().startswith("joints")
    capsys.readouterr()
    assert main([*args, "--free", "-o", str(files["dir"] / "free.glb")]) == 0  # the model as trained, unguided
    assert "skeleton:" in capsys.readouterr().err


def test_auto_rig_runs_or_says_why_not(files, capsys):
    status = main(["rig", str(files["obj"]), "-o", str(files["dir"] / "auto.glb")])
    err = capsys.readouterr().err
    # Until trained skeleton weights ship, auto rig (no prompt) says so plainly and exits 2.
    assert status == 0 or (status == 2 and "weights" in err and "Traceback" not in err), err
