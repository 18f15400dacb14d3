"""viprig as an installed package: the `.venv`'s console command and ``import viprig`` from any directory.

Everything runs in a temporary directory with no ``PYTHONPATH``, through the entry points set-up installs
(``bash tools/setup.sh`` puts viprig into ``.venv`` with ``pip install -e .``), so nothing here works by
being started from the repository root.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from _procs import stop
from _toy import toy_rig

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent  # the .venv the tests run in
VIPRIG = BIN / "viprig"


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.setdefault("PYOPENGL_PLATFORM", "egl")
    env["GRADIO_ANALYTICS_ENABLED"] = "False"
    return env


def _run(*cmd: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(list(cmd), cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def elsewhere(tmp_path_factory) -> Path:
    """A directory outside the checkout holding a mesh, with the console command installed."""
    if not VIPRIG.exists():
        pytest.fail(f"no console command at {VIPRIG}: run `bash tools/setup.sh` (it installs viprig into .venv)")
    d = tmp_path_factory.mktemp("elsewhere")
    assert REPO not in d.parents
    toy_rig().mesh.export(d / "tube.obj")
    return d


def test_import_and_load_from_another_directory(elsewhere):
    code = "import viprig; r = viprig.load(); print(viprig.__file__); print(r.description)"
    proc = _run(str(BIN / "python"), "-c", code, cwd=elsewhere)
    assert proc.returncode == 0, proc.stderr
    where, description = proc.stdout.splitlines()[:2]
    assert Path(where).parent == REPO / "viprig"  # the editable install points at this checkout
    assert "skeleton: stage 1" in description  # the embedded weights were found from here


def test_console_command_help(elsewhere):
    proc = _run(str(VIPRIG), "--help", cwd=elsewhere)
    assert proc.returncode == 0, proc.stderr
    for command in ("render", "rig", "app"):
        assert command in proc.stdout
    proc = _run(str(VIPRIG), "app", "--help", cwd=elsewhere)
    assert proc.returncode == 0 and "--example" in proc.stdout and "--weights" in proc.stdout, proc.stderr


def test_console_command_renders_and_rigs(elsewhere):
    proc = _run(str(VIPRIG), "render", "tube.obj", "-o", "canvas.png", "--view", "front", cwd=elsewhere)
    assert proc.returncode == 0, proc.stderr
    assert (elsewhere / "canvas.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    proc = _run(str(VIPRIG), "rig", "tube.obj", "-o", "out.glb", cwd=elsewhere)
    assert proc.returncode == 0, proc.stderr
    assert (elsewhere / "out.glb").read_bytes()[:4] == b"glTF"
    assert "skeleton:" in proc.stderr and "skinning:" in proc.stderr
    proc = _run(str(VIPRIG), "rig", "missing.obj", "-o", "out.glb", cwd=elsewhere)
    assert proc.returncode == 2 and proc.stderr.startswith("viprig: error: "), proc.stderr


def test_console_command_serves_the_app(elsewhere):
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    log = open(elsewhere / "app.log", "w")  # a file, not a pipe: a full pipe would block the server
    cmd = [str(VIPRIG), "app", "--port", str(port), "--example", "synth_biped.glb"]
    proc = subprocess.Popen(cmd, cwd=elsewhere, env=_env(), stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 180
        while True:
            try:
                page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5).read().decode()
                break
            except OSError:
                assert proc.poll() is None, (elsewhere / "app.log").read_text()[-3000:]
                assert time.monotonic() < deadline, "the app did not answer within 3 minutes"
                time.sleep(1.0)
        config = urllib.request.urlopen(f"http://127.0.0.1:{port}/config", timeout=10).read().decode()
        assert "ViP-Rig" in page + config
        assert "__viprigEditors" in config  # launched with the page script the drawing buttons rely on
    finally:
        stop(proc, timeout=20)
        log.close()
    proc = _run(str(VIPRIG), "app", "--example", "nope.glb", cwd=elsewhere)
    assert proc.returncode == 2 and "unknown example 'nope.glb'" in proc.stderr, proc.stderr
