"""SynthRig shards: write characters to ``.npz`` files in parallel, and load them back as samples.

Shard layout (one ``shard_XXXXX.npz`` per ``shard_size`` consecutive seeds, so the files do not
depend on the number of workers). For character ``i`` of a shard, keys are prefixed ``c{i}__``:

- ``vertices`` (V, 3) float32, ``faces`` (F, 3) int32, ``rigid`` packed bits of the (V,) accessory mask;
- ``info``: JSON string with family, seed, variant names, joint names and the stored (variant, style) pairs;
- ``v{k}__joints`` (J, 3) float32 and ``v{k}__parents`` (J,) int16 for every variant k;
- ``v{k}__s{s}__idx`` (V, 4) uint8 and ``v{k}__s{s}__w`` (V, 4) uint16: the (at most four) non-zero
  weights of each vertex, quantized as round(w · 65535); rows are renormalized on load, so the
  reconstruction error is below 1e-4 per entry and rows sum to 1.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from multiprocessing import Pool
from pathlib import Path

import numpy as np
import trimesh

from ..skeleton import Skeleton
from .character import Character, generate_character, split_of_seed
from .skinning import TOP_K

STYLES_PER_VARIANT = 2
QUANT = 65535.0


@dataclass(eq=False)
class SynthSample:
    """One training sample: a character's mesh with one rig variant and one rigidity style.

    Samples of the same character share their vertex/face/normal arrays. ``weights`` is built on
    access from the stored top-4 influences (``weight_index``, ``weight_value``), to keep memory small.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    skeleton: Skeleton
    family: str
    character: int
    variant: int
    style: int
    variant_name: str
    rigid_mask: np.ndarray
    weight_index: np.ndarray = field(repr=False)  # (V, 4) int
    weight_value: np.ndarray = field(repr=False)  # (V, 4) float32, rows sum to 1

    @property
    def weights(self) -> np.ndarray:
        """(V, J) float32 skinning weights, rows summing to 1."""
        w = np.zeros((len(self.vertices), self.skeleton.num_joints), np.float32)
        np.add.at(w, (np.arange(len(w))[:, None], self.weight_index), self.weight_value)
        return w

    @property
    def mesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices, self.faces, vertex_normals=self.normals, process=False, validate=False)


def stored_styles(ch: Character, variant: int, k: int = STYLES_PER_VARIANT) -> list[int]:
    """The styles saved for one variant: ``k`` distinct ones drawn from (seed, variant)."""
    rng = np.random.default_rng([ch.seed, 4, variant])
    return sorted(rng.choice(ch.num_styles, size=min(k, ch.num_styles), replace=False).tolist())


def _sparse(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = min(TOP_K, w.shape[1])
    idx = np.argsort(-w, axis=1, kind="stable")[:, :k]
    val = np.take_along_axis(w, idx, 1)
    q = np.round(val * QUANT).astype(np.uint16)
    return idx.astype(np.uint8), q


def character_arrays(ch: Character, prefix: str, styles_per_variant: int) -> tuple[dict, dict]:
    """The npz entries of one character, and a small record for meta.json statistics."""
    out = {
        f"{prefix}vertices": np.asarray(ch.mesh.vertices, np.float32),
        f"{prefix}faces": np.asarray(ch.mesh.faces, np.int32),
        f"{prefix}rigid": np.packbits(ch.rigid_mask),
    }
    pairs = []
    for k, sk in enumerate(ch.variants):
        out[f"{prefix}v{k}__joints"] = sk.joints
        out[f"{prefix}v{k}__parents"] = sk.parents.astype(np.int16)
        for s in stored_styles(ch, k, styles_per_variant):
            idx, q = _sparse(ch.skin(k, s))
            out[f"{prefix}v{k}__s{s}__idx"], out[f"{prefix}v{k}__s{s}__w"] = idx, q
            pairs.append([k, s])
    info = {
        "family": ch.family,
        "seed": ch.seed,
        "variant_names": ch.variant_names,
        "pairs": pairs,
        "joint_names": [sk.names for sk in ch.variants],
        "num_vertices": len(ch.mesh.vertices),
    }
    out[f"{prefix}info"] = np.array(json.dumps(info))
    record = {
        "seed": ch.seed,
        "family": ch.family,
        "faces": len(ch.mesh.faces),
        "vertices": len(ch.mesh.vertices),
        "variants": {name: sk.num_joints for name, sk in zip(ch.variant_names, ch.variants)},
        "accessory_vertices": int(ch.rigid_mask.sum()),
    }
    return out, record


def _write_shard(task: tuple[Path, list[int], int]) -> list[dict]:
    path, seeds, styles_per_variant = task
    arrays, records = {"count": np.array(len(seeds))}, []
    for i, seed in enumerate(seeds):
        t0 = time.perf_counter()
        ch = generate_character(seed)
        a, rec = character_arrays(ch, f"c{i}__", styles_per_variant)
        rec["seconds"] = time.perf_counter() - t0
        arrays.update(a)
        records.append(rec)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)  # never leave a half-written shard under the final name
    return records


def write_shards(
    directory: str | Path,
    seeds: list[int],
    *,
    workers: int = 1,
    shard_size: int = 25,
    styles_per_variant: int = STYLES_PER_VARIANT,
    progress: bool = True,
) -> dict:
    """Generate characters for ``seeds`` and write them as shards plus ``meta.json``.

    Args:
        directory: output folder (created).
        seeds: character seeds (see `split_seeds`); shard k holds seeds[k·shard_size : (k+1)·shard_size].
        workers: processes (the shards' bytes do not depend on it).
        shard_size: characters per shard.
        styles_per_variant: rigidity styles stored for every rig variant.
        progress: show a tqdm bar (characters done).

    Returns:
        The metadata written to ``meta.json``.
    """
    from tqdm import tqdm

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in seeds]
    tasks = [
        (directory / f"shard_{k:05d}.npz", seeds[i : i + shard_size], styles_per_variant)
        for k, i in enumerate(range(0, len(seeds), shard_size))
    ]
    records: list[dict] = []
    t0 = time.perf_counter()
    bar = tqdm(total=len(seeds), unit="char", disable=not progress)
    if workers <= 1:
        for task in tasks:
            records += _write_shard(task)
            bar.update(len(task[1]))
    else:
        with Pool(workers) as pool:
            for recs in pool.imap_unordered(_write_shard, tasks):
                records += recs
                bar.update(len(recs))
    bar.close()
    wall = time.perf_counter() - t0
    records.sort(key=lambda r: r["seed"])
    meta = {
        "generator": "viprig.synth",
        "splits": sorted({split_of_seed(s) for s in seeds}),
        "num_characters": len(seeds),
        "seeds": [min(seeds), max(seeds)] if seeds else [],
        "shards": [t[0].name for t in tasks],
        "shard_size": shard_size,
        "styles_per_variant": styles_per_variant,
        "workers": workers,
        "wall_seconds": wall,
        "characters_per_second": len(seeds) / max(wall, 1e-9),
        "characters": records,
    }
    (directory / "meta.json").write_text(json.dumps(meta, indent=1))
    return meta


def load_samples(directory: str | Path) -> list[SynthSample]:
    """Every (character, variant, style) sample of every ``.npz`` shard under ``directory``, in order."""
    samples: list[SynthSample] = []
    for path in sorted(Path(directory).rglob("*.npz")):
        if path.name.endswith(".tmp.npz"):
            continue
        with np.load(path) as z:
            for i in range(int(z["count"])):
                samples += _character_samples(z, f"c{i}__")
    return samples


def _character_samples(z, p: str) -> list[SynthSample]:
    info = json.loads(str(z[f"{p}info"]))
    verts, faces = z[f"{p}vertices"], z[f"{p}faces"]
    rigid = np.unpackbits(z[f"{p}rigid"])[: len(verts)].astype(bool)
    normals = np.asarray(trimesh.Trimesh(verts, faces, process=False, validate=False).vertex_normals, np.float32)
    skeletons = [
        Skeleton(z[f"{p}v{k}__joints"], z[f"{p}v{k}__parents"].astype(np.int64), info["joint_names"][k])
        for k in range(len(info["variant_names"]))
    ]
    out = []
    for k, s in info["pairs"]:
        idx = z[f"{p}v{k}__s{s}__idx"].astype(np.int64)
        val = z[f"{p}v{k}__s{s}__w"].astype(np.float32)
        val /= val.sum(1, keepdims=True)
        out.append(
            SynthSample(
                verts,
                faces,
                normals,
                skeletons[k],
                info["family"],
                info["seed"],
                k,
                s,
                info["variant_names"][k],
                rigid,
                idx,
                val,
            )
        )
    return out
