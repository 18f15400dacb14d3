"""Training and benchmark prompts for SynthRig samples, and an on-disk cache of them.

A sample is anything with ``.mesh`` (trimesh), ``.skeleton`` (`viprig.Skeleton`) and ``.weights`` (V, J)
- `viprig.synth` samples, or a small handmade object in tests. ``.character``, ``.variant`` and ``.style``
name the cache files when present.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from PIL import Image

from ..render import render_buffers
from ..view import View
from ..view_select import select_view
from .rigidity import RigidityPerturbation, rigidity_prompt
from .skeletal import Perturbation, skeleton_prompt


def prompt_pairs(sample, seed: int | None = 0, *, size: int = 224) -> tuple[View, Image.Image, Image.Image]:
    """The selected view and the sample's skeletal and rigidity prompts in it.

    Args:
        sample: object with ``.mesh``, ``.skeleton``, ``.weights``.
        seed: perturbation seed (person-like skeletal drawing, conservative rigidity changes); None gives the
            clean prompts used for benchmarks. The view does not depend on it.
        size: image side.

    Returns:
        ``(view, skeletal_prompt, rigidity_prompt)``, the images ``PIL.Image`` RGB.
    """
    view, _ = select_view(sample.mesh, sample.skeleton, size=size)
    buffers = render_buffers(sample.mesh, view)
    sk_p = None if seed is None else Perturbation(seed=int(seed))
    rg_p = None if seed is None else RigidityPerturbation(seed=int(seed))
    skel = skeleton_prompt(sample.mesh, sample.skeleton, view, sk_p, buffers=buffers)
    rig = rigidity_prompt(sample.mesh, sample.weights, view, rg_p, buffers=buffers)
    return view, skel, rig


def sample_key(sample, index: int) -> str:
    """A file-name-safe key: the index in its shard plus character / variant / style when the sample has them."""
    parts = [f"{index:05d}"] + [
        str(getattr(sample, a)) for a in ("character", "variant", "style") if hasattr(sample, a)
    ]
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", "_".join(parts))[:120]


def cache_prompts(
    shard_dir: str | os.PathLike,
    out_dir: str | os.PathLike | None = None,
    workers: int = 1,
    *,
    seeds: Sequence[int | None] = (None, 0),
    size: int = 224,
    loader: Callable[[Path], Iterable] | None = None,
) -> list[Path]:
    """Render and store every sample's prompts as ``prompts_<key>.npz`` (uint8), skipping existing files.

    Each file holds ``rendering (S, S, 3)``, ``skeletal (P, S, S, 3)``, ``rigidity (P, S, S, 3)`` for the P
    ``seeds`` (-1 stands for the clean None seed in the ``seeds`` array), and the view (``view_*`` fields,
    see `load_prompt_cache`).

    Args:
        shard_dir: folder of SynthRig shards.
        out_dir: where to write (default: next to the shards).
        workers: processes (each has its own OpenGL context; 1 = in this process).
        seeds: perturbation seeds per sample.
        size: image side.
        loader: ``dir -> samples``; default ``viprig.synth.load_samples``.

    Returns:
        The cache paths, one per sample, in sample order.
    """
    shard_dir = Path(shard_dir)
    out = Path(out_dir) if out_dir is not None else shard_dir
    out.mkdir(parents=True, exist_ok=True)
    if loader is None:
        from ..synth import load_samples as loader  # the synth package owns the shard format
    samples = list(loader(shard_dir))
    paths = [out / f"prompts_{sample_key(s, i)}.npz" for i, s in enumerate(samples)]
    todo = [(s, p) for s, p in zip(samples, paths) if not p.exists()]
    jobs = [(s, str(p), tuple(seeds), size) for s, p in todo]
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            _cache_one(*job)
    else:
        # spawn: a forked child would inherit the parent's OpenGL/EGL state, which is not fork-safe.
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            list(pool.map(_cache_one, *zip(*jobs)))
    return paths


def load_prompt_cache(path: str | os.PathLike) -> dict:
    """Read a `cache_prompts` file: its arrays plus ``"view"``, the `View` it was rendered in."""
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    d["view"] = View(
        direction=tuple(d["view_direction"]),
        up=tuple(d["view_up"]),
        target=tuple(d["view_target"]),
        extent=float(d["view_extent"]),
        size=int(d["view_size"]),
        projection=str(d["view_projection"]),
        fov_deg=float(d["view_fov_deg"]),
        name=str(d["view_name"]),
    )
    return d


def _cache_one(sample, path: str, seeds: tuple, size: int) -> str:
    view, _ = select_view(sample.mesh, sample.skeleton, size=size)
    buffers = render_buffers(sample.mesh, view)
    skel, rig = [], []
    for seed in seeds:
        sk_p = None if seed is None else Perturbation(seed=int(seed))
        rg_p = None if seed is None else RigidityPerturbation(seed=int(seed))
        skel.append(np.asarray(skeleton_prompt(sample.mesh, sample.skeleton, view, sk_p, buffers=buffers)))
        rig.append(np.asarray(rigidity_prompt(sample.mesh, sample.weights, view, rg_p, buffers=buffers)))
    tmp = path + ".tmp.npz"  # write then rename: a reader never sees half a file
    np.savez_compressed(
        tmp,
        rendering=buffers.color,
        skeletal=np.stack(skel).astype(np.uint8),
        rigidity=np.stack(rig).astype(np.uint8),
        seeds=np.asarray([-1 if s is None else int(s) for s in seeds], np.int64),
        view_direction=np.asarray(view.direction),
        view_up=np.asarray(view.up),
        view_target=np.asarray(view.target),
        view_extent=np.float64(view.extent),
        view_size=np.int64(view.size),
        view_projection=np.str_(view.projection),
        view_fov_deg=np.float64(view.fov_deg),
        view_name=np.str_(view.name),
    )
    os.replace(tmp, path)
    return path
