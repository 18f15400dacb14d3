"""Data of the skinning-backbone job beyond SynthRig (issue 19): the geometric prior per sample, cached on disk,
and augmented real-rig examples; `viprig.train.skinning` mixes them into its epochs.

Everything here is a pure function of its inputs and seeds: a cached prior is keyed by a hash of exactly the
arrays it was computed from, and a real example by (run seed, example index).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from ..models.sampling import surface_features
from ..models.skinning_layers import joint_hops, joint_inputs
from .common import sample_seed


def _arrays(sample) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices and (F, 3) faces of a sample (``.vertices`` / ``.faces``, else its ``.mesh``)."""
    verts = getattr(sample, "vertices", None)
    faces = getattr(sample, "faces", None)
    if verts is None or faces is None:
        verts, faces = sample.mesh.vertices, sample.mesh.faces
    return np.asarray(verts), np.asarray(faces)


# the name and version of each prior kind's definition; a change of definition bumps its version. heat v2: bone heat
# on the welded mesh with its own visibility rays (the same numbers on welded meshes such as SynthRig's and the npz
# rigs', which v1 caches hold)
PRIOR_TAGS = {"geodesic": "geodesic_prior/v1", "heat": "heat_prior/v2"}


def prior_tag(kind: str = "geodesic") -> str:
    """The name and version of a prior kind's definition: it keys the cache and stamps cached features."""
    return PRIOR_TAGS[kind]


def cached_prior(cache: str | Path | None, kind: str = "geodesic") -> Callable:
    """``sample -> (V, J)`` `viprig.baselines.skinning_prior` distances of ``kind``, cached as ``cache/HASH.npy``.

    The hash covers the prior's `prior_tag` and the vertices, faces, joints and parents exactly, so a cached file
    is the prior of exactly that input (``cache=None``: no cache).
    """
    from ..baselines import skinning_prior
    from ..baselines.priors import prior_digest

    def prior(sample) -> np.ndarray:
        verts, faces = _arrays(sample)
        sk = sample.skeleton
        path = None if cache is None else Path(cache) / f"{prior_digest(prior_tag(kind), verts, faces, sk)}.npy"
        if path is not None and path.is_file():
            return np.load(path)
        d = skinning_prior(verts, faces, sk, kind)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.save(path, d)
        return d

    return prior


class RealExamples:
    """Real-rig examples of the backbone job: example k is `augment` of rig ``k mod R``, made on use.

    Args:
        rigs: `viprig.real_rigs.RealRig` list (model frame).
        count: examples per epoch.
        num_points: query vertices per example; num_surface: shape-encoder surface samples.
        seed: the run seed; ``first``: the global index of real example 0 (its subset and seeds follow
            from its global index, as a SynthRig example's do).
        prior: ``sample -> (V, J)`` distances, or None.
    """

    def __init__(self, rigs: Sequence, count: int, num_points: int, num_surface: int, seed: int, first: int,
                 prior: Callable | None = None) -> None:  # fmt: skip
        self.rigs, self.count, self.first = list(rigs), count, first
        self.num_points, self.num_surface, self.seed, self.prior = num_points, num_surface, seed, prior

    def __len__(self) -> int:
        return self.count

    def example(self, k: int) -> dict[str, np.ndarray]:
        """Arrays of real example ``k`` (0-based): points (N, 6), target (N, J), joints (J, 9), hops (J, J),
        surface (Ns, 6), and prior (N, J) when the examples have one; a pure function of (seed, k)."""
        from ..real_rigs import augment

        i = self.first + k
        rig = augment(self.rigs[k % len(self.rigs)], sample_seed(self.seed, i))
        verts = np.asarray(rig.mesh.vertices, np.float32)
        pts = np.concatenate([verts, np.asarray(rig.mesh.vertex_normals, np.float32)], 1)
        V = len(verts)
        v = np.random.default_rng([self.seed, i]).choice(V, self.num_points, replace=V < self.num_points)
        out = {
            "points": pts[v], "target": np.asarray(rig.weights, np.float32)[v], "joints": joint_inputs(rig.skeleton),
            "hops": joint_hops(rig.skeleton), "surface": surface_features(rig.mesh, self.num_surface, i),
        }  # fmt: skip
        if self.prior is not None:
            out["prior"] = self.prior(rig)[v]
        return out


def pad_joints(joints: Sequence[np.ndarray], hops: Sequence[np.ndarray]) -> dict[str, np.ndarray]:
    """Per-sample joint inputs (J_b, 9) and hops (J_b, J_b), zero-padded to the largest J, with a mask (B, J)."""
    J, B = max(len(j) for j in joints), len(joints)
    out = {"joints": np.zeros((B, J, 9), np.float32), "hops": np.zeros((B, J, J), np.int64),
           "mask": np.zeros((B, J), bool)}  # fmt: skip
    for b, (j, h) in enumerate(zip(joints, hops, strict=True)):
        n = len(j)
        out["joints"][b, :n], out["hops"][b, :n, :n], out["mask"][b, :n] = j, h, True
    return out


def stack_examples(examples: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    """Examples of one batch, joints zero-padded to the largest J with a mask (B, J)."""
    out = pad_joints([e["joints"] for e in examples], [e["hops"] for e in examples])
    B, J = out["mask"].shape
    N = len(examples[0]["points"])
    out["target"] = np.zeros((B, N, J), np.float32)
    if "prior" in examples[0]:
        out["prior"] = np.zeros((B, N, J), np.float32)
    for b, e in enumerate(examples):
        n = len(e["joints"])
        out["target"][b, :, :n] = e["target"]
        if "prior" in out:
            out["prior"][b, :, :n] = e["prior"]
    out["points"] = np.stack([e["points"] for e in examples])
    return {k: torch.from_numpy(v) for k, v in out.items()}
