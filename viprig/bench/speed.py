"""Speed and memory: decoding with/without KV cache, stage timings, baselines, adapter cost, throughputs.

Each measurement is the median of a few repeats on this machine; no timed assertions live in tests.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace

import numpy as np
import torch

from ..models.sketch_guidance import STOP_BLOCKED
from ..tokenizer import EOS, VOCAB_SIZE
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


class _NoEarlyEnd:
    """A decoding guide that only forbids ``EOS`` until the grammar forces it at ``max_joints``."""

    def __init__(self) -> None:
        self._phi = np.zeros(VOCAB_SIZE, np.float32)
        self._phi[EOS] = STOP_BLOCKED

    def step(self, token: int) -> None:
        pass

    def log_potential(self) -> np.ndarray:
        return self._phi


def _peak_memory(subdiv: int) -> dict:
    out = subprocess.run([sys.executable, "-c", _PEAK_SCRIPT, str(subdiv)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_speed(args) -> None:
    """Measure and record the speed section."""
    import trimesh

    from .. import load
    from ..baselines import PRIOR_KINDS, bone_heat_weights, gvb_weights, skinning_prior
    from ..mesh import prepare_mesh
    from ..models.sampling import surface_features
    from ..prompts import rigidity_prompt, skeleton_prompt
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
            full = {"max_joints": 60, "guide": _NoEarlyEnd()}  # the target is for 60 joints, wherever it would stop
            toks = gen.generate_tokens(lat, None, **full)
            n = len(toks)
            t_cache = _median_time(lambda: gen.generate_tokens(lat, None, **full), 2)
            t_nocache = _median_time(lambda: gen.generate_tokens(lat, None, use_cache=False, **full), 1)
            sk = gen.generate(lat, None, **full)
        speedup = f"KV cache speed-up {t_nocache / t_cache:.1f}x"
        rows += [
            ["shape encoding (2048 surface samples)", t_shape, ""],
            [f"skeleton decoding, KV cache ({n} tokens, {sk.num_joints} joints)", t_cache, ""],
            [f"skeleton decoding, recompute prefix ({n} tokens)", t_nocache, speedup],
            [f"skeleton incl. shape encoding ({sk.num_joints} joints)", t_shape + t_cache, "target ≤ 0.5 s, 60 joints"],
        ]
        # from a drawing, end to end: reading the sketch, E_vis, the lift for the guide, shape encoding, decoding
        rig = max(ch.variants, key=lambda v: v.num_joints)
        view = rigger.select_view(mesh, rig)
        drawing = skeleton_prompt(mesh, rig, view)
        t = _median_time(lambda: rigger.generate_skeleton(mesh, drawing, view), 2)
        drawn = rigger.generate_skeleton(mesh, drawing, view)
        how = "sketch-guided" if rigger.config.sketch_guidance else "unguided"
        rows.append([f"skeleton from a drawing, end to end ({drawn.num_joints} joints, {how})", t, ""])
    # ---- stage 2 on a 20k-vertex mesh with 60 joints
    sphere = prepare_mesh(trimesh.creation.icosphere(subdivisions=5))  # 10,242 vertices
    joints60 = np.stack([np.zeros(60), np.linspace(-0.9, 0.9, 60), np.zeros(60)], 1)
    skel60 = Skeleton(joints60, np.arange(60) - 1)
    mesh20k = _mesh_with_vertices(20000)
    if rigger.skinning_model is not None:
        # a fresh Rigger (the same models) per call: the first call on a mesh and skeleton computes the prior
        t = _median_time(lambda: replace(rigger).predict_skinning(mesh20k, skel60), 5)
        bb = getattr(rigger.skinning_model, "backbone", rigger.skinning_model)
        prior = " including the geometric prior" if bb.config.prior else ""
        rows.append(
            [f"skinning {len(mesh20k.vertices):,} vertices × 60 joints (no prompt){prior}", t, "target ≤ 0.5 s"]
        )
        # with a rigidity painting: E_vis, the prompt-view positions and (shipped) level matching come on top
        view = rigger.select_view(mesh20k, skel60)
        painting = rigidity_prompt(mesh20k, rigger.predict_skinning(mesh20k, skel60), view)
        t = _median_time(lambda: replace(rigger).predict_skinning(mesh20k, skel60, painting, view), 3)
        rows.append([f"skinning {len(mesh20k.vertices):,} vertices × 60 joints with a rigidity painting", t, ""])
        t = _median_time(lambda: rigger.predict_skinning(mesh20k, skel60, painting, view), 3)
        rows.append(
            [f"skinning {len(mesh20k.vertices):,} vertices × 60 joints, a repaint", t, "the same mesh and skeleton: "
             "the Rigger reuses their prior"]
        )  # fmt: skip
    # each prior alone (issue 19), whether or not the shipped backbone uses it: what it would add to a skinning call
    for kind in PRIOR_KINDS:
        t_prior = _median_time(lambda k=kind: skinning_prior(mesh20k.vertices, mesh20k.faces, skel60, k), 3)
        rows.append([f"{kind} prior alone, {len(mesh20k.vertices):,} vertices × 60 joints", t_prior, ""])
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

    s = trimesh.creation.icosphere(subdivisions=6)  # 40,962 vertices
    k = n
    while True:  # keeping the first k vertices drops those without a whole face: grow k until n survive
        keep = np.arange(len(s.vertices)) < k
        faces = s.faces[keep[s.faces].all(1)]
        used = np.unique(faces)
        if len(used) >= n or k >= len(s.vertices):
            break
        k = int(k * 1.05) + 1
    remap = -np.ones(len(s.vertices), np.int64)
    remap[used] = np.arange(len(used))
    return prepare_mesh(trimesh.Trimesh(s.vertices[used], remap[faces], process=False))


def _throughputs() -> list[list]:
    """SynthRig characters/s (all variants and styles' weights) and prompt images/s at 224²."""
    from types import SimpleNamespace

    from ..prompts import rigidity_prompt, skeleton_prompt
    from ..prompts.dataset import cache_prompts, prompt_pairs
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
    # What training and the prompt cache do per sample (`prompt_pairs`): pick the sample's view, render it
    # once, draw its perturbed skeletal and rigidity prompts: two images per render, view choice included.
    samples = [
        SimpleNamespace(mesh=c.mesh, skeleton=s, weights=c.skin(v, 0)) for c in chars for v, s in enumerate(c.variants)
    ]
    t0 = time.perf_counter()
    for i, sample in enumerate(samples):
        prompt_pairs(sample, seed=i)
    wall_train = time.perf_counter() - t0
    # The prompt cache training reads (`cache_prompts`), one spawned worker per core as on this machine's
    # 2 cores: view choice, one render, a clean and a perturbed skeletal + rigidity prompt, compressed write.
    # Spawning the workers is counted.
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        cache_prompts(tmp, tmp, workers=2, loader=lambda _: samples)
        wall_cache = time.perf_counter() - t0
    faces = int(np.median([len(c.mesh.faces) for c in chars]))
    rate_chars = f"{len(seeds) / cpu:.1f} characters/s per core (target ≥ 5)"
    rate_images = f"{n_img / wall:.1f} images/s (target ≥ 20)"
    rate_train = f"{2 * len(samples) / wall_train:.1f} images/s"
    rate_cache = f"{4 * len(samples) / wall_cache:.1f} images/s (target ≥ 20)"
    return [
        [f"SynthRig generation, {len(seeds)} characters (CPU time)", cpu / len(seeds), rate_chars],
        [f"prompt images at 224² (one render per view, clean, median {faces:,} faces)", wall / n_img, rate_images],
        [
            f"prompt images at 224², training path (`prompt_pairs`: view choice, one render, 2 perturbed prompts "
            f"per sample; {len(samples)} samples)",
            wall_train / (2 * len(samples)),
            rate_train,
        ],
        [
            f"prompt cache for training, 2 worker processes (`cache_prompts`: view choice, one render, 4 prompts "
            f"per sample incl. spawn and compressed write; {len(samples)} samples)",
            wall_cache / (4 * len(samples)),
            rate_cache,
        ],
    ]


def _adapter_cost(gen) -> list[list]:
    """Adapter cost with the resampler's K tokens vs injecting all dense E_vis tokens."""
    from ..models.adapters import GatedAdapter

    adapter = next((m for m in gen.modules() if isinstance(m, GatedAdapter)), None)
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


ROUND_TRIP_SEED = 2_000_029  # the test character with the fewest faces among the first 30 (7,592)


def _app_round_trip(rigger, repeats: int = 3) -> list[list]:
    """The app's round trip on a >= 20k-face mesh, step by step as its handlers run them (no Gradio).

    Open (view choice, both pads, skeleton plot), generate from a drawing on the skeleton pad (pad read,
    stage 1, pads and plot again), predict skinning (stage 2, the three plots), export (GLB, rig.txt).
    Pads are PNG-encoded and figures serialized to JSON, as Gradio does before sending them. The mesh is
    a SynthRig test character subdivided once (each face into four): no generated character reaches 20k
    faces. Median of ``repeats`` round trips; the first one (fresh imports and caches) is noted apart.
    """
    import io
    import tempfile

    import trimesh

    from ..plots import rigidity_figure, skeleton_figure, weights_figure
    from ..prompts import strokes_from_skeleton
    from ..session import Session
    from ..synth import generate_character

    ch = generate_character(ROUND_TRIP_SEED)
    V, F = trimesh.remesh.subdivide(ch.mesh.vertices, ch.mesh.faces)
    mesh = trimesh.Trimesh(V, F, process=False)

    def png(image) -> None:
        image.save(io.BytesIO(), format="PNG")

    def refresh(s, pads: tuple[bool, bool] = (True, True)) -> None:  # app.Handlers._refresh
        d = s.view.direction
        for want, pad in zip(pads, (s.skeleton_canvas, s.rigidity_canvas)):
            if want:
                p = pad()
                for image in (p["background"], *p["layers"], p["composite"]):
                    png(image)
        figs = [skeleton_figure(s.mesh, s.skeleton, title="mesh and skeleton", direction=d)]
        if s.weights is not None:
            j = int(s.weights.sum(0).argmax())
            figs += [weights_figure(s.mesh, s.weights, j, s.skeleton, direction=d)]
            figs += [rigidity_figure(s.mesh, s.weights, s.skeleton, direction=d)]
        for fig in figs:
            fig.to_json()

    def once(tmp: str) -> float:
        os.makedirs(tmp)
        path = f"{tmp}/mesh.glb"
        mesh.export(path)
        t0 = time.perf_counter()
        r = replace(rigger)  # a fresh Rigger (the same models): no prior kept from the run before
        s = Session.open(path, tmp, rigger=r)  # open_file
        refresh(s)
        # generate: a person-like drawing of the character's skeleton on the skeleton pad
        layer = strokes_from_skeleton(ch.variants[0], s.canvas_view, perturb=0)
        pad = {"background": s.rendering(), "layers": [layer], "composite": s.rendering()}
        skel = r.generate_skeleton(s.mesh, s.read_skeleton_pad(pad), s.view)
        s.push(skel, "prompt")
        refresh(s, (True, False))
        w = r.predict_skinning(s.mesh, s.skeleton, s.read_rigidity_pad(None), s.view)  # predict
        s.set_weights(w)
        refresh(s, (False, False))
        s.export()  # export
        return time.perf_counter() - t0

    with tempfile.TemporaryDirectory() as tmp:
        times = [once(f"{tmp}/{i}") for i in range(repeats)]
    what = (
        f"app round trip, SynthRig test character {ROUND_TRIP_SEED} subdivided once, {len(mesh.faces):,} faces "
        "(open, pads, both stages, 3 plots, export)"
    )
    return [[what, statistics.median(times[1:] or times), f"target ≤ 3 s; first run {times[0]:.2f} s"]]
