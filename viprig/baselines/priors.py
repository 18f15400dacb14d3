"""The skinning backbone's geometric priors as one call: per (vertex, joint) distances ``d`` for its bias ``−s · d``.

Two kinds, both deterministic and free of learned parameters:

- ``"geodesic"``: `viprig.baselines.geodesic_prior` (UniRig-style volumetric geodesic distance).
- ``"heat"``: bone heat (`viprig.baselines.bone_heat`, what Blender's *With Automatic Weights* computes) written
  as a distance, ``d = −σ · ln((w + floor) / (1 + floor))``. With the backbone's ``s = 1 / σ`` the bias is
  ``ln(w + floor)`` up to a constant per vertex, so the prior alone *is* bone heat (floored) and the network learns
  what to change about it. The floor keeps a joint bone heat gives nothing at a finite −6.9 logits: a veto the
  network can overturn, not an infinite one.
"""

from __future__ import annotations

import hashlib

import numpy as np

from .bone_heat import bone_heat_weights
from .geodesic_prior import SIGMA, geodesic_prior

PRIOR_KINDS = ("geodesic", "heat")
HEAT_FLOOR = 1e-3


def heat_distances(weights: np.ndarray, *, sigma: float = SIGMA, floor: float = HEAT_FLOOR) -> np.ndarray:
    """Skinning weights as prior distances, ``−σ · ln((w + floor) / (1 + floor))`` (≥ 0; 0 where w = 1).

    Args:
        weights: (V, J) weights in [0, 1].
        sigma: the backbone's initial ``1 / s`` (`SkinningBackboneConfig.prior_sigma`).
        floor: added to every weight before the log.

    Returns:
        (V, J) float64 distances.
    """
    w = np.asarray(weights, np.float64)
    return -sigma * np.log((w + floor) / (1.0 + floor))


def skinning_prior(vertices: np.ndarray, faces: np.ndarray, skeleton, kind: str = "geodesic") -> np.ndarray:
    """The ``kind`` prior's (V, J) distances of a mesh and skeleton (module docstring).

    Args:
        vertices: (V, 3) positions; faces: (F, 3) triangle indices.
        skeleton: `viprig.Skeleton` in the mesh's frame.
        kind: one of `PRIOR_KINDS`.

    Returns:
        (V, J) float64 distances in AABB-diagonal units (geodesic) or log-weight units scaled by σ (heat).

    Raises:
        ValueError: for an unknown kind.
    """
    if kind == "geodesic":
        return geodesic_prior(vertices, faces, skeleton)
    if kind == "heat":
        return heat_distances(bone_heat_weights(vertices, faces, skeleton))
    raise ValueError(f"unknown prior kind {kind!r}; expected one of {PRIOR_KINDS}")


def prior_digest(tag: str, vertices: np.ndarray, faces: np.ndarray, skeleton) -> str:
    """A hash of ``tag`` and a prior's whole input (vertices, faces, joints, parents, exactly): equal digests, equal
    priors. The training caches name their files by it, the pipeline keys its last prior with it."""
    h = hashlib.sha1(tag.encode())
    for a in (np.asarray(vertices, np.float64), np.asarray(faces, np.int64), np.asarray(skeleton.joints, np.float64),
              np.asarray(skeleton.parents, np.int64)):  # fmt: skip
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()
