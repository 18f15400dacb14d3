"""Speed and memory: decoding with/without KV cache, stage timings, baselines, adapter cost, throughputs.

Each measurement is the median of a few repeats on this machine; no timed assertions live in tests.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time

import numpy as np
import torch

from .report import record


def _median_time(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


_PEAK_SCRIPT = """
import os, resource, json, sys
os.environ["PYOPENGL_PLATFORM"] = "egl"
import numpy as np, trimesh, torch, viprig
torch.set_num_threads(1)
n = int(sys.argv[1])
mesh = viprig.mesh.prepare_mesh(trimesh.creation.icosphere(subdivisions=n))
rigger = viprig.load()
skel = viprig.Skeleton(np.stack([np.zeros(60), np.linspace(-0.9, 0.9, 60), np.zeros(60)], 1), np.arange(60) - 1)
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
w = rigger.predict_skinning(mesh, skel)
print(json.dumps({"vertices": len(mesh.vertices), "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "before_mb": base / 1024}))
"""


def _peak_memory(subdiv: int) -> dict:
    out = subprocess.run([sys.executable, "-c", _PEAK_SCRIPT, str(subdiv)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_speed(args) -> None:
    """Measure and record the speed section."""
    import trimesh

    from .. import load
    from ..baselines import bone_heat_weights, gvb_weights
    from ..mesh import prepare_mesh
    from ..models.sampling import surface_features
    from ..skeleton import Skeleton
    from ..synth import generate_character

    rigger = load(args.weights)
    rows = []
    ch = generate_character(2_000_000)
    mesh = ch.mesh
    # ---- stage 1: KV cache vs recompute, and a long skeleton end to end
    gen = rigger.skeleton_model
    if gen is not None:
        with torch.inference_mode():
            pts = torch.from_numpy(surface_features(mesh, gen.config.backbone.shape.num_points, 0))[None]
            t_shape = _median_time(lambda: gen.backbone.encode_shape(pts))
            lat = gen.backbone.encode_shape(pts)
            toks = gen.generate_tokens(lat, None, max_joints=60)
            n = len(toks)
            t_cache = _median_time(lambda: gen.generate_tokens(lat, None, max_joints=60), 2)
            t_nocache = _median_time(lambda: gen.generate_tokens(lat, None, max_joints=60, use_cache=False), 1)
            sk = gen.generate(lat, None, max_joints=60)
        speedup = f"KV cache speed-up {t_nocache / t_cache:.1f}x"
        rows += [
            ["shape encoding (2048 surface samples)", t_shape, ""],
            [f"skeleton decoding, KV cache ({n} tokens, {sk.num_joints} joints)", t_cache, ""],
            [f"skeleton decoding, recompute prefix ({n} tokens)", t_nocache, speedup],
            [f"skeleton incl. shape encoding ({sk.num_joints} joints)", t_shape + t_cache, "target ≤ 0.5 s, 60 joints"],
        ]
    # ---- stage 2 on a 20k-vertex mesh with 60 joints
    sphere = prepare_mesh(trimesh.creation.icosphere(subdivisions=5))  # 10,242 vertices
    joints60 = np.stack([np.zeros(60), np.linspace(-0.9, 0.9, 60), np.zeros(60)], 1)
    skel60 = Skeleton(joints60, np.arange(60) - 1)
    mesh20k = _mesh_with_vertices(20000)
    if rigger.skinning_model is not None:
        t = _median_time(lambda: rigger.predict_skinning(mesh20k, skel60), 2)
        rows.append([f"skinning {len(mesh20k.vertices):,} vertices × 60 joints (no prompt)", t, "target ≤ 0.5 s"])
    t_bh = _median_time(lambda: bone_heat_weights(sphere.vertices, sphere.faces, skel60), 1)
    t_gvb = _median_time(lambda: gvb_weights(sphere.vertices, sphere.faces, skel60), 1)
    rows += [
        [f"bone heat baseline, {len(sphere.vertices):,} vertices × 60 joints", t_bh, ""],
        [f"GVB baseline, {len(sphere.vertices):,} vertices × 60 joints", t_gvb, ""],
    ]
    mem = _peak_memory(7)  # 163,842 vertices
    rows.append([f"peak RSS, skinning {mem['vertices']:,} vertices × 60 joints", None, f"{mem['peak_mb']:.0f} MB"])
    record(
        "speed", {"timings (seconds, median)": {"columns": ["what", "seconds", "note"], "rows": rows}}, notes=args.note
    )


def _mesh_with_vertices(n: int):
    """A closed mesh with about ``n`` vertices (a subdivided icosphere cut down by vertex clustering)."""
    import trimesh

    from ..mesh import prepare_mesh

    s = trimesh.creation.icosphere(subdivisions=6)
    keep = np.arange(len(s.vertices)) < n
    faces = s.faces[keep[s.faces].all(1)]
    used = np.unique(faces)
    remap = -np.ones(len(s.vertices), np.int64)
    remap[used] = np.arange(len(used))
    return prepare_mesh(trimesh.Trimesh(s.vertices[used], remap[faces], process=False))
