"""The app under load: 8 concurrent sessions through gradio_client against ``python app.py`` on 127.0.0.1.

The server runs `app.main()` in a subprocess (its real queue and launch settings) with stand-in models: a
deterministic chain skeleton and nearest-joint weights, each call held for a moment and counted, so the
test runs before trained weights ship and stays well under two minutes. Checked:

- every session runs the whole workflow (upload → auto rig → predict → joint plot → derive → export);
- no state mixing: each session's export has its own mesh (vertex count) and its own skeleton (joint
  count and offset chosen by that session);
- the Gradio queue serializes model calls: at most `MODEL_CONCURRENCY` generate / predict calls run at
  once although 8 sessions ask together;
- no temp files are left: each session's folder is removed when its client disconnects, nothing else
  is written to the server's temp dir, and Gradio's own upload/output cache stays within a per-session bound.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import trimesh
from _procs import stop

import viprig

REPO = Path(__file__).resolve().parents[1]
SESSIONS = 8
MODEL_CONCURRENCY = 1  # Gradio's default_concurrency_limit; app.main() keeps the default
HOLD_S = 0.4  # each stand-in model call takes this long, so unqueued calls would overlap
DEADLINE_S = 110.0
CACHE_FILES_PER_SESSION = 12  # measured 8: the upload, pad images, plots' none, the GLB and rig.txt

SERVER = r"""
import json, os, sys, threading, time
sys.path.insert(0, sys.argv[1])
import numpy as np
import app
from viprig.pipeline import Rigger
from viprig.skeleton import Skeleton

STATS, HOLD = sys.argv[3], float(sys.argv[4])
lock = threading.Lock()
active, peak, calls = {}, {}, {}


class Counting:
    def __init__(self, name):
        self.name = name

    def __enter__(self):
        with lock:
            active[self.name] = active.get(self.name, 0) + 1
            peak[self.name] = max(peak.get(self.name, 0), active[self.name])
            calls[self.name] = calls.get(self.name, 0) + 1

    def __exit__(self, *exc):
        with lock:
            active[self.name] -= 1
            with open(STATS + ".tmp", "w") as f:
                json.dump({"peak": peak, "calls": calls}, f)
            os.replace(STATS + ".tmp", STATS)


class StandIn(Rigger):
    # A chain of `max_joints` joints along the mesh's y extent, shifted in x by 0.01 * seed.
    def generate_skeleton(self, mesh, prompt=None, view=None, seed=0, **decode):
        with Counting("generate_skeleton"):
            time.sleep(HOLD)
            n = int(decode.get("max_joints", 3))
            lo, hi = np.asarray(mesh.vertices).min(0), np.asarray(mesh.vertices).max(0)
            y = np.linspace(lo[1] * 0.9, hi[1] * 0.9, n)
            joints = np.stack([np.full(n, 0.01 * seed), y, np.zeros(n)], 1)
            return Skeleton(joints, np.arange(n) - 1)

    def predict_skinning(self, mesh, skeleton, prompt=None, view=None, progress=None):
        with Counting("predict_skinning"):
            time.sleep(HOLD)
            d = ((np.asarray(mesh.vertices)[:, None] - skeleton.joints[None]) ** 2).sum(-1)
            return np.eye(skeleton.num_joints, dtype=np.float32)[d.argmin(1)]


app.load = lambda weights=None: StandIn(info={"skeleton": "stand-in", "skinning": "stand-in"})
sys.argv = ["app.py", "--host", "127.0.0.1", "--port", sys.argv[2]]
app.main()
"""


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _files(folder: Path) -> list[Path]:
    # os.walk skips folders that vanish while it runs (the server deletes session folders as we look)
    return [Path(root, f) for root, _, files in os.walk(folder) for f in files]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """``app.main()`` with stand-in models in a subprocess; yields its URL and folders."""
    root = tmp_path_factory.mktemp("load")
    tmp, cache = root / "tmp", root / "gradio"
    tmp.mkdir()
    port = _free_port()
    (root / "server.py").write_text(SERVER)
    env = {
        **os.environ,
        "TMPDIR": str(tmp),  # app.SESSIONS and any tempfile use land here, where leaks are counted
        "GRADIO_TEMP_DIR": str(cache),
        "GRADIO_HEARTBEAT_INTERVAL": "1",  # disconnects (and so unload) are noticed within about a second
        "GRADIO_ANALYTICS_ENABLED": "False",
        "PYOPENGL_PLATFORM": "egl",
        "PYTHONPATH": str(REPO),
    }
    log = open(root / "server.log", "w")  # a file, not a pipe: a full pipe would block the server
    stats = root / "stats.json"
    cmd = [sys.executable, str(root / "server.py"), str(REPO), str(port), str(stats), str(HOLD_S)]
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=root)
    url = f"http://127.0.0.1:{port}/"
    start = time.monotonic()
    while True:
        try:
            urllib.request.urlopen(url, timeout=2)
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() - start > 90:
                proc.kill()
                log.close()
                pytest.fail("app did not start:\n" + (root / "server.log").read_text()[-3000:])
            time.sleep(0.5)
    yield {"url": url, "tmp": tmp, "cache": cache, "stats": stats, "root": root, "log": root / "server.log"}
    stop(proc, timeout=15)
    log.close()


def _mesh_file(folder: Path, k: int) -> tuple[Path, int]:
    """Session k's own mesh: a tube with 8 + k sides, so every session has a different vertex count."""
    tube = trimesh.creation.cylinder(radius=0.25, height=2.0, sections=8 + k)
    tube.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    path = folder / f"tube_{k}.obj"
    tube.export(path)
    return path, len(viprig.load_mesh(path).vertices)


def _workflow(url: str, folder: Path, k: int, barrier: threading.Barrier) -> dict:
    """One person's session from upload to export; returns what the checks need."""
    from gradio_client import Client, handle_file

    path, n_vertices = _mesh_file(folder, k)
    client = Client(url, verbose=False, download_files=str(folder / "downloads"))
    try:
        out = {"k": k, "vertices": n_vertices, "joints": 3 + k}
        status = client.predict(handle_file(str(path)), "front", api_name="/upload")[0]
        assert status.startswith(f"Loaded {path.name} ({n_vertices:,} vertices)"), status
        barrier.wait(timeout=60)  # all sessions ask for the model at once
        status = client.predict(k, 1.0, 3 + k, api_name="/auto_rig")[0]
        assert status.startswith(f"Auto rig: {3 + k} joints"), status
        barrier.wait(timeout=60)
        status = client.predict(None, 0, api_name="/predict")[0]
        assert status.startswith("Predicted weights"), status
        assert client.predict(1, api_name="/joint")[1]["type"] == "plotly"
        status, pad = client.predict(api_name="/derive")
        assert "derived" in status and len(pad["layers"]) == 1, status
        status, preview, downloads = client.predict(api_name="/export")
        assert status.startswith("Exported"), status
        rig = viprig.load_rig(preview)
        out.update(
            got_vertices=len(rig.mesh.vertices),
            got_joints=rig.skeleton.num_joints,
            got_offset=float(rig.skeleton.joints[0, 0]),  # model frame: load_rig re-fits the same normalization
            downloads=sorted(Path(p).suffix for p in downloads),
        )
        return out
    finally:
        client.close()


@pytest.mark.slow
def test_eight_concurrent_sessions(server, tmp_path):
    pytest.importorskip("gradio_client")
    barrier = threading.Barrier(SESSIONS)
    start = time.monotonic()
    for k in range(SESSIONS):
        (tmp_path / f"s{k}").mkdir()
    with ThreadPoolExecutor(SESSIONS) as pool:
        futures = [pool.submit(_workflow, server["url"], tmp_path / f"s{k}", k, barrier) for k in range(SESSIONS)]
        results = [f.result(timeout=max(1.0, DEADLINE_S - (time.monotonic() - start))) for f in futures]
    elapsed = time.monotonic() - start

    # No state mixing: each export holds exactly that session's mesh and skeleton.
    for r in results:
        assert (r["got_vertices"], r["got_joints"]) == (r["vertices"], r["joints"]), r
        assert r["got_offset"] == pytest.approx(0.01 * r["k"], abs=2e-3), r
        assert r["downloads"] == [".glb", ".txt"]
    assert len({r["vertices"] for r in results}) == SESSIONS

    # The queue serialized the model calls that all sessions asked for at the same moment.
    stats = json.loads(server["stats"].read_text())
    assert stats["calls"] == {"generate_skeleton": SESSIONS, "predict_skinning": SESSIONS}
    assert max(stats["peak"].values()) <= MODEL_CONCURRENCY, stats
    assert elapsed >= 2 * SESSIONS * HOLD_S / MODEL_CONCURRENCY * 0.95  # they really waited for each other

    # No leaked files: session folders go when the clients disconnect; only Gradio's cache remains.
    sessions_dir = server["tmp"] / "viprig-sessions"
    deadline = time.monotonic() + 20
    while _files(sessions_dir) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert _files(sessions_dir) == [], "session folders left after the sessions ended"
    others = [p for p in _files(server["tmp"]) if sessions_dir not in p.parents]
    assert others == [], others
    # Gradio keeps uploads and returned files in its own cache (GRADIO_TEMP_DIR) until `delete_cache`
    # ages them out; bound it per session so a handler that writes a new file per call would show here.
    cached = _files(server["cache"])
    assert len(cached) <= CACHE_FILES_PER_SESSION * SESSIONS, len(cached)
    print(f"{SESSIONS} sessions in {elapsed:.1f} s; model peaks {stats['peak']}; Gradio cache files {len(cached)}")
    assert "Traceback" not in server["log"].read_text()
    assert elapsed < DEADLINE_S
