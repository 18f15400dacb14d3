"""Determinism (same inputs + seed → byte-identical outputs, in-process and across processes) and resource bounds.

The cross-process checks run one small script twice in fresh interpreters with different hash seeds and
compare SHA-256 digests, so nothing may depend on dict/set order, object ids, time or global RNG state.
The resource check measures peak memory of load → view → render → prompts → export on a 200k-face mesh
and holds it to the bound documented in docs/RELIABILITY.md.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

import viprig
from viprig import RigError
from viprig.fuzz import run_fuzz
from viprig.fuzz_inputs import base_meshes, small_rig

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "assets" / "examples" / "CesiumMan.glb"
# Documented in docs/RELIABILITY.md ("Resource limits"); measured ~0.6 GB RSS and ~0.15 GB Python heap.
PEAK_RSS_BOUND_MB = 1200
PEAK_HEAP_BOUND_MB = 400

SCRIPT = r"""
import hashlib, json, os, sys
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
import numpy as np
import viprig
from viprig.fuzz_inputs import nearest_joint_weights

mode, src, out = sys.argv[1], sys.argv[2], sys.argv[3]
digest = lambda b: hashlib.sha256(b).hexdigest()
result = {}
if mode == "export":
    rig = viprig.load_rig(src)
    result["glb"] = digest(open(rig.export_glb(out), "rb").read())
elif mode == "prompts":
    rig = viprig.load_rig(src)
    view = viprig.View.canonical("front", size=96)
    result["render"] = digest(viprig.render(rig.mesh, view).tobytes())
    result["skeleton"] = digest(viprig.skeleton_prompt(rig.mesh, rig.skeleton, view, perturb=7).tobytes())
    result["rigidity"] = digest(viprig.rigidity_prompt(rig.mesh, rig.weights, view, perturb=7).tobytes())
    result["view"] = viprig.select_view(rig.mesh)[0].name
elif mode == "rig":
    rig = viprig.load().rig(viprig.load_mesh(src), seed=3)
    result["glb"] = digest(open(rig.export_glb(out), "rb").read())
print(json.dumps(result))
"""


def sha(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def run_twice(tmp_path: Path, mode: str, src: Path) -> list[dict]:
    """The script in two fresh interpreters (different hash seeds); their JSON results."""
    script = tmp_path / "det.py"
    script.write_text(SCRIPT)
    results = []
    for k in range(2):
        env = {**os.environ, "PYTHONHASHSEED": str(k + 1), "PYTHONPATH": str(REPO), "PYOPENGL_PLATFORM": "egl"}
        env["MKL_CBWR"] = "AVX2,STRICT"  # bitwise-stable MKL, as for the `exact` tests (conftest.py)
        proc = subprocess.run(
            [sys.executable, str(script), mode, str(src), str(tmp_path / f"out{k}.glb")],
            capture_output=True,
            text=True,
            env=env,
            cwd=tmp_path,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    return results


def rigger_with_skeleton_weights() -> viprig.Rigger:
    """The default rigger; skips only when its skeleton weights are not installed (a checkout without assets).

    Without them auto rig has nothing to run and refuses with a `RigError` by design; any other `RigError`
    on the rig path is a regression and must fail the test, so the tests call the pipeline unguarded.
    """
    rigger = viprig.load()
    if rigger.skeleton_model is None:
        pytest.skip("no skeleton weights in assets/checkpoints, so there is no auto rig to repeat")
    return rigger


# -------------------------------------------------------------------------------------------- in-process
def test_export_is_byte_identical_in_process(tmp_path):
    rig = viprig.load_rig(EXAMPLE)
    a = sha(rig.export_glb(tmp_path / "a.glb"))
    b = sha(viprig.load_rig(EXAMPLE).export_glb(tmp_path / "b.glb"))  # a freshly loaded copy, too
    assert a == b == sha(rig.export_glb(tmp_path / "c.glb"))


def test_prompts_deterministic_per_seed():
    rig = small_rig(base_meshes()["sphere"], joints=4)
    view = viprig.View.canonical("front_left", size=64)
    buffers = viprig.render_buffers(rig.mesh, view)
    sk = [viprig.skeleton_prompt(rig.mesh, rig.skeleton, view, perturb=s, buffers=buffers).tobytes() for s in (1, 1, 2)]
    rg = [viprig.rigidity_prompt(rig.mesh, rig.weights, view, perturb=s, buffers=buffers).tobytes() for s in (1, 1, 2)]
    assert sk[0] == sk[1] and rg[0] == rg[1]
    assert sk[0] != sk[2]  # the seed matters
    clean = viprig.skeleton_prompt(rig.mesh, rig.skeleton, view, buffers=buffers).tobytes()
    assert clean == viprig.skeleton_prompt(rig.mesh, rig.skeleton, view, buffers=buffers).tobytes()


def test_rendering_and_view_choice_repeat():
    mesh = viprig.load_mesh(EXAMPLE)
    view = viprig.select_view(mesh)[0]
    assert view == viprig.select_view(mesh)[0]
    small = viprig.View.canonical(view.name, size=64)
    assert viprig.render(mesh, small).tobytes() == viprig.render(mesh, small).tobytes()


def test_drawing_readers_are_pure():
    rig = small_rig(base_meshes()["sphere"], joints=4)
    view = viprig.View.canonical("front", size=64)
    prompt = viprig.skeleton_prompt(rig.mesh, rig.skeleton, view, perturb=3)
    a = viprig.read_skeleton_drawing(prompt, size=64).tobytes()
    assert a == viprig.read_skeleton_drawing(prompt, size=64).tobytes()


def test_fuzz_is_deterministic_per_seed(tmp_path):
    a = run_fuzz(60, seed=5, work_dir=tmp_path, log=lambda m: None)
    b = run_fuzz(60, seed=5, work_dir=tmp_path, log=lambda m: None)
    assert (a.tried, a.accepted, a.rig_errors, a.messages) == (b.tried, b.accepted, b.rig_errors, b.messages)


@pytest.mark.exact
def test_whole_rig_path_in_process(tmp_path):
    first = rigger_with_skeleton_weights().rig(viprig.load_mesh(EXAMPLE), seed=3)  # any RigError here fails
    second = viprig.load().rig(viprig.load_mesh(EXAMPLE), seed=3)
    assert sha(first.export_glb(tmp_path / "a.glb")) == sha(second.export_glb(tmp_path / "b.glb"))


# ------------------------------------------------------------------------------------------ cross-process
@pytest.mark.slow
def test_export_identical_across_processes(tmp_path):
    a, b = run_twice(tmp_path, "export", EXAMPLE)
    assert a["glb"] == b["glb"] == sha(viprig.load_rig(EXAMPLE).export_glb(tmp_path / "here.glb"))


@pytest.mark.slow
def test_prompts_identical_across_processes(tmp_path):
    a, b = run_twice(tmp_path, "prompts", EXAMPLE)
    assert a == b


@pytest.mark.slow
def test_whole_rig_path_identical_across_processes(tmp_path):
    rigger_with_skeleton_weights()  # here, not in the two interpreters: their failure would read as a bug
    a, b = run_twice(tmp_path, "rig", EXAMPLE)
    assert a["glb"] == b["glb"]


# ---------------------------------------------------------------------------------------------- resources
MEMORY_SCRIPT = r"""
import os, resource, sys, tracemalloc
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
import numpy as np
import viprig
from viprig.fuzz_inputs import nearest_joint_weights

tracemalloc.start()
mesh = viprig.load_mesh(sys.argv[1])
view = viprig.select_view(mesh)[0]
viprig.render(mesh, view)
n = 20
sk = viprig.Skeleton(np.stack([np.zeros(n), np.linspace(-0.9, 0.9, n), np.zeros(n)], 1), np.arange(n) - 1)
w = nearest_joint_weights(mesh.vertices, sk.joints)
viprig.skeleton_prompt(mesh, sk, view, perturb=1)
viprig.rigidity_prompt(mesh, w, view, perturb=1)
viprig.Rig(mesh=mesh, skeleton=sk, weights=w).export_glb(sys.argv[2])
heap_mb = tracemalloc.get_traced_memory()[1] / 2**20
# VmHWM, not ru_maxrss: Linux carries ru_maxrss across exec, so it would report the (large) pytest
# parent this process was forked from; the high-water mark of this process's own memory is VmHWM.
hwm_kb = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
print(len(mesh.faces), heap_mb, hwm_kb / 1024)
"""


@pytest.mark.slow
def test_peak_memory_of_a_200k_face_mesh(tmp_path):
    mesh = trimesh.creation.uv_sphere(count=[224, 224])  # 198,912 faces
    mesh.export(tmp_path / "big.ply")
    (tmp_path / "mem.py").write_text(MEMORY_SCRIPT)
    proc = subprocess.run(
        [sys.executable, str(tmp_path / "mem.py"), str(tmp_path / "big.ply"), str(tmp_path / "big.glb")],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO), "PYOPENGL_PLATFORM": "egl"},
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    faces, heap_mb, rss_mb = (float(x) for x in proc.stdout.split()[-3:])
    assert faces == 198_912
    print(f"200k faces: peak Python heap {heap_mb:.0f} MB, peak RSS {rss_mb:.0f} MB")
    assert heap_mb < PEAK_HEAP_BOUND_MB and rss_mb < PEAK_RSS_BOUND_MB, (heap_mb, rss_mb)


def test_limits_refused_up_front():
    """Requests over a documented limit fail before any work: faces, joints, view size."""
    from viprig.mesh import prepare_mesh
    from viprig.skeleton import MAX_JOINTS

    with pytest.raises(RigError, match="limit of 100"):
        prepare_mesh(trimesh.creation.icosphere(subdivisions=2), max_faces=100)
    with pytest.raises(RigError, match=f"at most {MAX_JOINTS}"):
        viprig.Skeleton(np.zeros((MAX_JOINTS + 1, 3)), np.arange(MAX_JOINTS + 1) - 1)
    with pytest.raises(RigError, match="size >= 8"):
        viprig.View(size=4)
