"""Surface sampling for the shape encoder (numpy, seeded; no torch, no global RNG)."""

from __future__ import annotations

import numpy as np

from ..errors import RigError


def sample_surface(mesh, n: int, seed: int = 0, *, faces: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted random points on a triangle mesh, with the normal of the face each lies on.

    Args:
        mesh: a `trimesh.Trimesh` (or anything with ``vertices`` and ``faces``), or a (V, 3) vertex
            array together with ``faces``.
        n: number of samples.
        seed: seeds a private ``numpy.random.Generator``; the same seed gives the same samples.
        faces: (F, 3) triangle indices when ``mesh`` is a vertex array.

    Returns:
        points (n, 3) float32 and unit normals (n, 3) float32.

    Raises:
        RigError: when the mesh has no triangle with positive area.
    """
    if faces is None:
        vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    else:
        vertices = np.asarray(mesh)
    vertices = vertices.astype(np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise RigError("The mesh has no triangles to sample; load a triangle mesh.")
    tri = vertices[faces]  # (F, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (F, 3)
    area2 = np.linalg.norm(cross, axis=1)  # twice the area
    total = area2.sum()
    if not np.isfinite(total) or total <= 0:
        raise RigError("The mesh has zero surface area; load a mesh with non-degenerate triangles.")
    rng = np.random.default_rng(seed)
    face = rng.choice(len(faces), size=n, p=area2 / total)
    # uniform barycentric coordinates: fold the unit square onto the triangle
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    normals = cross[face] / np.maximum(area2[face], 1e-20)[:, None]
    return points.astype(np.float32), normals.astype(np.float32)


def surface_features(mesh, n: int, seed: int = 0, *, faces: np.ndarray | None = None) -> np.ndarray:
    """`sample_surface` as the (n, 6) xyz + normal array the shape encoder takes (same arguments)."""
    points, normals = sample_surface(mesh, n, seed, faces=faces)
    return np.concatenate([points, normals], axis=1)
