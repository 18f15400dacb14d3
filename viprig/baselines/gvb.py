"""Geodesic voxel binding (GVB; Dionne & de Lasa 2013), per joint in the glTF convention.

1. Voxelize the mesh's bounding box at ``resolution`` voxels along its longest side. A voxel is in
   the volume when its centre's |winding number| exceeds 0.5 (``igl.fast_winding_number``, robust to
   holes; replaces the paper's projection voting) or when the surface passes within half a voxel
   diagonal of its centre (``igl.point_mesh_squared_distance``; the boundary voxels).
2. For each joint, the volume voxels its owned segments pass through are seeds at distance 0;
   shortest paths run through the volume voxels over 26 neighbours with the centre-to-centre
   length as the step (``scipy.sparse.csgraph.dijkstra``, ``min_only``).
3. A vertex's distance is the distance of its voxel plus the voxel-centre-to-vertex offset,
   divided by the bounding-box diagonal; ``w = (1 / ((1−α)·d + α·d²))²``.
4. Keep the ``top_k`` largest, renormalize, zero those below ``prune`` and renormalize again.

Fallbacks (ours): a joint whose segments miss the volume is seeded at the volume voxel nearest to
them; a vertex that no joint reaches (a separate component) uses straight-line distances.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from ..errors import RigError
from .bone_heat import joint_segments, mesh_arrays, owned_distances

_OFFSETS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) > (0, 0, 0)])


def _volume_voxels(V: np.ndarray, F: np.ndarray, resolution: int) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """Grid origin (3,), voxel size, grid shape (3,) and a boolean volume mask (nx, ny, nz)."""
    import igl

    lo, hi = V.min(0), V.max(0)
    h = float((hi - lo).max()) / resolution
    if h <= 0:
        raise RigError("GVB needs a mesh with some extent; all vertices coincide.")
    origin = lo - h  # one voxel of padding around the box
    shape = np.ceil((hi - lo) / h).astype(np.int64) + 2
    centres = origin + (np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1) + 0.5) * h
    centres = centres.reshape(-1, 3)
    # |winding number|: a mesh wound inside-out has −1 inside
    inside = np.abs(igl.fast_winding_number(V, F, centres)) > 0.5
    sq, _, _ = igl.point_mesh_squared_distance(centres, V, F)
    boundary = sq <= 0.75 * h * h  # (half diagonal)² = 3h²/4
    return origin, h, shape, (inside | boundary).reshape(tuple(shape))


def voxel_graph(volume: np.ndarray, h: float) -> tuple[sp.csr_matrix, np.ndarray]:
    """26-neighbour graph over volume voxels; returns (graph, node index per grid cell or -1)."""
    shape = np.array(volume.shape)
    node = np.full(volume.shape, -1, dtype=np.int64)
    cells = np.argwhere(volume)  # (n, 3)
    node[tuple(cells.T)] = np.arange(len(cells))
    src, dst, wts = [], [], []
    for off in _OFFSETS:
        nb = cells + off
        ok = ((nb >= 0) & (nb < shape)).all(1)
        tgt = np.full(len(cells), -1, dtype=np.int64)
        tgt[ok] = node[tuple(nb[ok].T)]
        keep = tgt >= 0
        src.append(np.flatnonzero(keep))
        dst.append(tgt[keep])
        wts.append(np.full(keep.sum(), h * np.linalg.norm(off)))
    src, dst, wts = np.concatenate(src), np.concatenate(dst), np.concatenate(wts)
    n = len(cells)
    g = sp.coo_matrix((wts, (src, dst)), shape=(n, n)).tocsr()
    return g, node


def gvb_weights(
    vertices: np.ndarray,
    faces: np.ndarray,
    skeleton,
    *,
    resolution: int = 64,
    alpha: float = 0.5,
    top_k: int = 4,
    prune: float = 0.2,
    leaf_tip: float = 0.25,
) -> np.ndarray:
    """Geodesic-voxel-binding skinning weights, one column per joint.

    Args:
        vertices: (V, 3) positions; faces: (F, 3) triangle indices.
        skeleton: `viprig.Skeleton` in the mesh's frame.
        resolution: voxels along the bounding box's longest side.
        alpha: falloff (bind smoothness) α in [0, 1].
        top_k: influences kept per vertex.
        prune: after top-k, weights below this are zeroed, then rows renormalized (0.2 as Xu et al.
            ran Maya's GVB: `skinPercent(pruneWeights=0.2)`).
        leaf_tip: a leaf's tip length as a fraction of its parent bone (0 = the leaf's point).

    Returns:
        (V, J) float32 weights, rows summing to 1.

    Raises:
        RigError: when the mesh has no faces or no extent.
    """
    V, F = mesh_arrays(vertices, faces, "GVB")
    J = skeleton.num_joints
    if J == 1:
        return np.ones((len(V), 1), np.float32)
    origin, h, shape, volume = _volume_voxels(V, F, resolution)
    graph, node = voxel_graph(volume, h)
    cells = np.argwhere(volume)
    centres = origin + (cells + 0.5) * h

    # each vertex's voxel (a boundary voxel by construction; nearest volume voxel otherwise)
    vcell = np.clip(np.floor((V - origin) / h).astype(np.int64), 0, shape - 1)
    vnode = node[tuple(vcell.T)]
    if (vnode < 0).any():
        from scipy.spatial import cKDTree

        miss = vnode < 0
        vnode[miss] = cKDTree(centres).query(V[miss])[1]
    offset = np.linalg.norm(centres[vnode] - V, axis=1)

    a, b, owner = joint_segments(skeleton, leaf_tip=leaf_tip)
    D = np.full((len(V), J), np.inf)
    for j in range(J):
        seeds = []
        for s in np.flatnonzero(owner == j):
            n_samples = int(np.ceil(np.linalg.norm(b[s] - a[s]) / (0.5 * h))) + 1
            pts = a[s] + np.linspace(0, 1, n_samples)[:, None] * (b[s] - a[s])
            c = np.floor((pts - origin) / h).astype(np.int64)
            ok = ((c >= 0) & (c < shape)).all(1)
            seeds.append(node[tuple(c[ok].T)])
        seeds = np.unique(np.concatenate(seeds)) if seeds else np.array([], np.int64)
        seeds = seeds[seeds >= 0]
        if len(seeds) == 0:  # the joint's segments lie outside the volume: start at the nearest voxel
            d_c = owned_distances(centres, skeleton, leaf_tip=leaf_tip)
            seeds = np.array([d_c[:, j].argmin()])
        dist = dijkstra(graph, directed=False, indices=seeds, min_only=True)
        D[:, j] = dist[vnode] + offset

    unreached = ~np.isfinite(D).any(1)
    if unreached.any():
        D[unreached] = owned_distances(V[unreached], skeleton, leaf_tip=leaf_tip)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    d = np.maximum(D / diag, 1e-6)
    W = np.where(np.isfinite(d), (1.0 / ((1 - alpha) * d + alpha * d * d)) ** 2, 0.0)
    if top_k < J:
        drop = np.argpartition(W, J - top_k, axis=1)[:, : J - top_k]  # exactly top_k survive, ties included
        np.put_along_axis(W, drop, 0.0, axis=1)
    W = W / W.sum(1, keepdims=True)
    # prune, but never a row's largest weight (equal weights of > 1/prune joints would all go)
    W[(W < prune) & (W < W.max(1, keepdims=True))] = 0.0
    return (W / W.sum(1, keepdims=True)).astype(np.float32)
