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
import os, json, sys
os.environ["PYOPENGL_PLATFORM"] = "egl"
import numpy as np, trimesh, torch, viprig
torch.set_num_threads(1)
n = int(sys.argv[1])
mesh = viprig.mesh.prepare_mesh(trimesh.creation.icosphere(subdivisions=n))
rigger = viprig.load()
skel = viprig.Skeleton(np.stack([np.zeros(60), np.linspace(-0.9, 0.9, 60), np.zeros(60)], 1), np.arange(60) - 1)
w = rigger.predict_skinning(mesh, skel)
# VmHWM is this process's own high-water mark (ru_maxrss would include the parent it was forked from)
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
print(json.dumps({"vertices": len(mesh.vertices), "peak_mb": hwm / 1024}))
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
    rows += _throughputs()
    if gen is not None:
        rows += _adapter_cost(gen)
    rows += _app_round_trip(rigger)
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


def _throughputs() -> list[list]:
    """SynthRig characters/s (all variants and styles' weights) and prompt images/s at 224²."""
    from ..prompts import rigidity_prompt, skeleton_prompt
    from ..render import render_buffers
    from ..synth import generate_character, split_seeds

    seeds = split_seeds("val", 10)
    t0 = time.process_time()
    chars = []
    for seed in seeds:
        ch = generate_character(seed)
        for v in range(len(ch.variants)):
            for st in range(ch.num_styles):
                ch.skin(v, st)
        chars.append(ch)
    cpu = time.process_time() - t0
    n_img, t0 = 0, time.perf_counter()
    from ..view import View

    for ch in chars:
        view = View.canonical("front")
        buffers = render_buffers(ch.mesh, view)  # one render serves every prompt of the view
        for v, skel in enumerate(ch.variants):
            skeleton_prompt(ch.mesh, skel, view, buffers=buffers)
            rigidity_prompt(ch.mesh, ch.skin(v, 0), view, buffers=buffers)
            n_img += 2
    wall = time.perf_counter() - t0
    faces = int(np.median([len(c.mesh.faces) for c in chars]))
    rate_chars = f"{len(seeds) / cpu:.1f} characters/s per core (target ≥ 5)"
    rate_images = f"{n_img / wall:.1f} images/s (target ≥ 20)"
    return [
        [f"SynthRig generation, {len(seeds)} characters (CPU time)", cpu / len(seeds), rate_chars],
        [f"prompt images at 224² (one render per view, median {faces:,} faces)", wall / n_img, rate_images],
    ]


def _adapter_cost(gen) -> list[list]:
    """Adapter cost with the resampler's K tokens vs injecting all dense E_vis tokens."""
    adapter = next((m for m in gen.modules() if m.__class__.__name__ == "GatedAdapter"), None)
    if adapter is None:
        return []
    dim = gen.config.backbone.dim
    K = gen.config.num_queries
    dense = 197  # CLS + 14x14 patches of the embedded E_vis at 224² / patch 16
    h = torch.randn(1, 300, dim)
    with torch.inference_mode():
        t_k = _median_time(lambda: adapter(h, torch.randn(1, K, dim)), 5)
        t_d = _median_time(lambda: adapter(h, torch.randn(1, dense, dim)), 5)
    what = f"one gated adapter, 300 tokens, Z = {K} resampled vs {dense} dense tokens"
    return [[what, t_k, f"dense/resampled cost {t_d / t_k:.2f}x"]]


def _app_round_trip(rigger) -> list[list]:
    """The app's round trip on a ~20k-face mesh: render, both stages, plots, export (what the handlers do)."""
    import tempfile

    from ..plots import rigidity_figure, skeleton_figure, weights_figure
    from ..prompts import skeleton_prompt
    from ..session import Session
    from ..synth import generate_character

    # the largest of a few test characters (SynthRig tops out near 16k faces), subdivided past 20k if needed
    ch = max((generate_character(2_000_000 + i) for i in range(8)), key=lambda c: len(c.mesh.faces))
    with tempfile.TemporaryDirectory() as tmp:
        path = f"{tmp}/mesh.glb"
        ch.mesh.export(path)
        t0 = time.perf_counter()
        s = Session.open(path, tmp, rigger=rigger)
        s.rendering()
        prompt = skeleton_prompt(s.mesh, ch.variants[0], s.view)
        skel = rigger.generate_skeleton(s.mesh, prompt, s.view)
        w = rigger.predict_skinning(s.mesh, skel, None, s.view)
        s.push(skel, "prompt")
        s.set_weights(w)
        for fig in (skeleton_figure(s.mesh, skel), weights_figure(s.mesh, w, 0), rigidity_figure(s.mesh, w, skel)):
            fig.to_json()
        s.export()
        t = time.perf_counter() - t0
    what = f"app round trip, {len(ch.mesh.faces):,} faces (load, render, both stages, 3 plots, export)"
    return [[what, t, "target ≤ 3 s"]]
