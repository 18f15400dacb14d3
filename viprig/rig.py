"""`Rig`: a mesh, its skeleton and per-vertex skinning weights, validated together."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import trimesh

from .errors import RigError
from .skeleton import Skeleton

ROW_SUM_TOLERANCE = 1e-3


def check_weights(weights: np.ndarray, num_vertices: int, num_joints: int) -> np.ndarray:
    """Validate a (V, J) weight matrix and return it as float32.

    Raises:
        RigError: wrong shape, non-finite or negative entries, or rows not summing to 1.
    """
    w = np.asarray(weights)
    if w.shape != (num_vertices, num_joints):
        raise RigError(f"Weights must have shape (vertices, joints) = ({num_vertices}, {num_joints}); got {w.shape}.")
    w = w.astype(np.float32)
    if not np.isfinite(w).all():
        raise RigError("Weights contain NaN or infinite values; replace them (e.g. np.nan_to_num) and renormalize.")
    if (w < -1e-6).any():
        raise RigError("Weights must be non-negative; clip or renormalize them.")
    err = np.abs(w.sum(1) - 1.0)
    if len(err) and err.max() > ROW_SUM_TOLERANCE:
        bad = int((err > ROW_SUM_TOLERANCE).sum())
        raise RigError(
            f"Each vertex's weights must sum to 1; {bad} of {num_vertices} rows do not "
            f"(worst sum {w.sum(1)[err.argmax()]:.4f}). Normalize the rows first."
        )
    return w


@dataclass(eq=False)
class Rig:
    """A rigged mesh.

    Args:
        mesh: the mesh (model frame of `viprig.load_mesh`; its metadata keeps the normalization).
        skeleton: the joint tree, in the same frame as the mesh.
        weights: (V, J) skinning weights; weight of joint j is the influence of j's transform.
    """

    mesh: trimesh.Trimesh
    skeleton: Skeleton
    weights: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.mesh, trimesh.Trimesh):
            raise RigError(f"Rig.mesh must be a trimesh.Trimesh; got {type(self.mesh).__name__}.")
        if not isinstance(self.skeleton, Skeleton):
            raise RigError(f"Rig.skeleton must be a viprig.Skeleton; got {type(self.skeleton).__name__}.")
        self.weights = check_weights(self.weights, len(self.mesh.vertices), self.skeleton.num_joints)

    def export_glb(self, path: str | os.PathLike, *, animation: bool = True) -> str:
        """Write a skinned, animated ``.glb`` in the file's original coordinates. Returns the path."""
        from .export import export_glb

        return export_glb(self, path, animation=animation)

    def save_rignet(self, directory: str | os.PathLike, *, name: str = "model") -> tuple[str, str]:
        """Write RigNet ``rig.txt`` + ``.obj`` into a directory. Returns the two paths."""
        from .rignet import write_rignet

        return write_rignet(self, directory, name=name)
