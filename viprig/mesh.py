"""Mesh loading and the [-1, 1] normalization (UniRig convention) that every stage works in."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from .errors import RigError

MESH_EXTENSIONS = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off")
MAX_FACES = 2_000_000


@dataclass(frozen=True)
class Normalization:
    """Maps the user's coordinates to the model frame: ``x_model = (x_user - center) * scale``.

    Kept in ``mesh.metadata["normalization"]`` so results map back to the file's units on export.
    """

    center: tuple[float, float, float]
    scale: float

    def to_model(self, points: np.ndarray) -> np.ndarray:
        return ((np.asarray(points, np.float64) - np.asarray(self.center)) * self.scale).astype(np.float32)

    def to_user(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, np.float64) / self.scale + np.asarray(self.center)).astype(np.float32)

    @staticmethod
    def identity() -> Normalization:
        return Normalization((0.0, 0.0, 0.0), 1.0)

    @staticmethod
    def fit(points: np.ndarray) -> Normalization:
        """Centre of the AABB to the origin, longest side to 2."""
        lo, hi = points.min(0).astype(np.float64), points.max(0).astype(np.float64)
        extent = float((hi - lo).max())
        if not np.isfinite(extent) or extent <= 1e-12:
            raise RigError("The mesh has zero size (all vertices coincide); load a mesh with some extent.")
        return Normalization(tuple(float(c) for c in (lo + hi) / 2), 2.0 / extent)


def normalization_of(mesh: trimesh.Trimesh) -> Normalization:
    """The normalization stored on a mesh by `load_mesh` (identity when there is none)."""
    norm = mesh.metadata.get("normalization") if mesh.metadata else None
    return norm if isinstance(norm, Normalization) else Normalization.identity()


def load_mesh(path: str | os.PathLike, *, normalize: bool = True, max_faces: int = MAX_FACES) -> trimesh.Trimesh:
    """Load a triangle mesh and normalize it to the [-1, 1] cube.

    Scenes are flattened with their node transforms. Vertices keep the file's order (no merging or
    decimation), so per-vertex weights line up with the file.

    Args:
        path: a ``.glb .gltf .obj .ply .stl .off`` file.
        normalize: map the AABB centre to the origin and the longest side to 2.
        max_faces: refuse larger meshes (memory bound); decimate them first.

    Returns:
        A ``trimesh.Trimesh`` with ``metadata["normalization"]`` (a `Normalization`) and
        ``metadata["source"]`` (the path).

    Raises:
        RigError: for a missing, unsupported, corrupt, empty or non-finite file.
    """
    path = Path(path)
    if not path.is_file():
        raise RigError(f"No mesh file at '{path}'. Check the path.")
    ext = path.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise RigError(f"Unsupported mesh format '{ext}'. Use one of: {' '.join(MESH_EXTENSIONS)}.")
    if path.stat().st_size == 0:
        raise RigError(f"The file '{path.name}' is empty (0 bytes); re-export or re-download it.")
    if ext in (".glb", ".gltf"):
        skinned = _skinned_gltf_geometry(path)
        if skinned is not None:  # glTF ignores a skinned mesh's node transform: use the bind pose, as load_rig does
            return prepare_mesh(skinned, normalize=normalize, max_faces=max_faces, source=str(path))
    try:
        loaded = trimesh.load(str(path), file_type=ext[1:], process=False, maintain_order=True, force="scene")
    except Exception as exc:  # trimesh raises many types for corrupt files
        # trimesh reaches for an optional text-encoding detector on bytes that are not UTF-8: say so plainly.
        detail = (
            "it holds bytes that are neither valid text nor the binary layout" if isinstance(exc, ImportError) else exc
        )
        raise RigError(f"Could not read '{path.name}' as {ext[1:].upper()}: {detail}. Is the file corrupt?") from None
    mesh = _flatten(loaded, path.name)
    return prepare_mesh(mesh, normalize=normalize, max_faces=max_faces, source=str(path))


def prepare_mesh(
    mesh: trimesh.Trimesh, *, normalize: bool = True, max_faces: int = MAX_FACES, source: str = "<memory>"
) -> trimesh.Trimesh:
    """Validate an in-memory mesh and normalize it as `load_mesh` does (vertex order kept)."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(vertices) == 0 or len(faces) == 0:
        raise RigError(f"'{source}' has no triangles; rigging needs a surface mesh, not points or lines.")
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise RigError(
            f"'{source}' needs (V, 3) vertices and (F, 3) triangles; got {vertices.shape} and {faces.shape}."
        )
    if len(faces) > max_faces:
        raise RigError(
            f"'{source}' has {len(faces):,} faces, over the limit of {max_faces:,}. "
            "Decimate it (e.g. Blender's Decimate modifier) and try again."
        )
    if not np.isfinite(vertices).all():
        raise RigError(f"'{source}' has NaN or infinite vertex coordinates; repair the mesh and try again.")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise RigError(f"'{source}' has faces that index missing vertices; the file is corrupt.")
    norm = Normalization.fit(vertices) if normalize else Normalization.identity()
    out = trimesh.Trimesh(norm.to_model(vertices), faces, process=False, validate=False)
    if (out.area_faces > 0).sum() == 0:
        raise RigError(f"'{source}' has zero surface area (all faces degenerate); load a real surface.")
    out.metadata["normalization"] = norm
    out.metadata["source"] = source
    return out


def _skinned_gltf_geometry(path: Path) -> trimesh.Trimesh | None:
    """The bind-pose geometry of a skinned glTF (same vertices as `viprig.load_rig`), or None if unskinned."""
    from .gltf_access import parse_container
    from .gltf_read import read_skinned_gltf

    try:
        gltf, _ = parse_container(path)
    except RigError:
        return None  # let trimesh try, and report its own error
    if not gltf.skins:
        return None
    raw = read_skinned_gltf(path)
    return trimesh.Trimesh(raw.vertices, raw.faces, process=False, validate=False)


def _flatten(loaded: trimesh.Scene | trimesh.Trimesh, name: str) -> trimesh.Trimesh:
    """Concatenate every triangle geometry of a scene in world coordinates, in graph order."""
    if isinstance(loaded, trimesh.Trimesh):
        return loaded
    parts = []
    for node in loaded.graph.nodes_geometry:
        transform, geom_name = loaded.graph[node]
        geom = loaded.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        if np.ndim(geom.vertices) != 2 or np.shape(geom.vertices)[1] != 3:  # e.g. OBJ 'v' lines with 2 numbers
            raise RigError(f"'{name}' has vertices without 3 coordinates; the file is corrupt.")
        v = trimesh.transform_points(np.asarray(geom.vertices, np.float64), transform)
        parts.append((v, np.asarray(geom.faces, np.int64)))
    if not parts:
        raise RigError(f"'{name}' contains no triangle meshes (only points, lines or nothing).")
    offset, vs, fs = 0, [], []
    for v, f in parts:
        vs.append(v)
        fs.append(f + offset)
        offset += len(v)
    return trimesh.Trimesh(np.concatenate(vs), np.concatenate(fs), process=False, validate=False)


def drop_collapsed_faces(F: np.ndarray) -> np.ndarray:
    """The (F, 3) faces whose three vertex indices differ (merging vertices collapses the others)."""
    return F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]


def cluster_vertices(
    V: np.ndarray, F: np.ndarray, target: int, *, offset: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex-clustering decimation that keeps a subset of the original vertices.

    Vertices are binned on a grid (shifted by ``offset`` cells) whose cell size is bisected so that about
    ``target`` cells are occupied; each cell keeps the vertex nearest its vertices' mean, faces are remapped,
    and faces that collapse or repeat are dropped. Thin parts may lose faces, as any decimation does.

    Args:
        V: (V, 3) float64 positions; F: (F, 3) int64 faces.
        target: about how many vertices to keep.
        offset: (3,) grid shift in cells (default 0).

    Returns:
        kept (K,) original indices of the kept vertices in ascending order, cell (V,) the index into ``kept`` of
        every vertex's representative, and the remapped faces (F', 3) into ``kept``.
    """
    offset = np.zeros(3) if offset is None else offset
    lo, hi = np.log(1e-4), np.log(1.0)
    for _ in range(20):  # bisect the cell size (log scale) for the target vertex count
        h = np.exp(0.5 * (lo + hi))
        _, cell = np.unique(np.floor(V / h + offset).astype(np.int64), axis=0, return_inverse=True)
        n = int(cell.max()) + 1
        lo, hi = (np.log(h), hi) if n > target else (lo, np.log(h))
    cell = cell.reshape(-1)
    mean = np.zeros((n, 3))
    np.add.at(mean, cell, V)
    mean /= np.bincount(cell, minlength=n)[:, None]
    d = np.linalg.norm(V - mean[cell], axis=1)
    order = np.lexsort((np.arange(len(V)), d, cell))  # per cell, nearest first; ties by index (deterministic)
    first = np.ones(len(V), bool)
    first[1:] = cell[order][1:] != cell[order][:-1]
    rep = order[first]  # the representative original vertex of each cell, cells in ascending order
    kept = np.sort(rep)  # kept vertices stay in their original order
    where = np.searchsorted(kept, rep)[cell]  # (V,) each vertex's representative, as an index into kept
    Fnew = drop_collapsed_faces(where[F])
    _, first_face = np.unique(np.sort(Fnew, axis=1), axis=0, return_index=True)
    return kept, where, Fnew[np.sort(first_face)]
