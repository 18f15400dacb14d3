"""A volumetric-geodesic skinning prior: per (vertex, joint), the shortest path length from the joint's bones
through a coarse solid voxelization of the mesh (cf. UniRig's voxel-geodesic prior, Dionne & de Lasa's GVB).

Definition (all deterministic, no randomness):

1. Grid: cubic voxels of side ``h = longest AABB side / resolution``, one voxel of padding.
2. Solid: a voxel is solid when the surface passes through it (points sampled on every triangle at a spacing
   of at most h/2 fall in it) or when the surface shell encloses it (not connected to the grid's border through
   non-solid voxels, ``scipy.ndimage.label``). With ``winding=True`` parts left open by holes bigger than a
   voxel are filled too (|winding number| > 0.5, ``igl.fast_winding_number``). Marking only the voxels the
   surface actually crosses, not a distance shell, keeps two limbs apart down to gaps of about one voxel.
3. Seeds: joint j owns the segments from j to each child; a leaf owns its own point (or a short tip along
   its parent's direction, ``leaf_tip``), as in `joint_segments`. Every solid voxel whose centre lies within
   half a voxel diagonal of an owned segment is a seed, at its exact centre-to-segment distance; a joint whose
   segments miss the solid is seeded at the nearest solid voxel (its distance included).
4. Paths: Dijkstra over solid voxels, 26 neighbours, steps of centre-to-centre length; one virtual source per
   joint with directed edges to its seeds, so all joints run in one ``scipy.sparse.csgraph.dijkstra`` call
   and no path can shortcut through another joint's seeds.
5. Vertices: ``d(v, j) = min over the 8 voxel centres around v that are solid of D(voxel, j) + |v − centre|``,
   divided by the AABB diagonal. Paths stop at ``limit``; a (vertex, joint) beyond it, or in another part of the
   mesh, gets ``limit``; a vertex no joint reaches (a separate, boneless part) gets straight-line distances to
   the segments.

A vertex on one leg reaches the other leg's bone only by going up through the body, never through the air
between the legs. `prior_weights` turns the distances into weights, ``softmax_j(−d / σ)``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from ..errors import RigError
from .bone_heat import owned_distances
from .gvb import voxel_graph

_CORNERS = np.array([(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1)])
# softmax temperature of `prior_weights` (AABB-diagonal units), chosen on the real-train *train* split only
# (188 rigs, resolution 40): mean L1 0.768 / 0.763 / 0.761 / 0.769 / 0.930 at σ = 0.001 / 0.002 / 0.003 / 0.005 /
# 0.02 with leaf_tip 0.25; leaf_tip 0 was worse at every σ (0.884 at 0.005)
SIGMA = 0.003
LEAF_TIP = 0.25


def _surface_points(V: np.ndarray, F: np.ndarray, spacing: float) -> np.ndarray:
    """Points on every triangle on a barycentric lattice fine enough that neighbours are ≤ ``spacing`` apart."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    longest = np.maximum(np.maximum(np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1)),
                         np.linalg.norm(a - c, axis=1))  # fmt: skip
    n = np.clip(np.ceil(longest / spacing), 1, 256).astype(np.int64)
    out = [V]
    for m in np.unique(n[n > 1]):
        sel = n == m
        i, j = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
        keep = (i + j) <= m
        u, w = i[keep] / m, j[keep] / m  # (P,) barycentric (u, w, 1 − u − w)
        pa, pb, pc = a[sel], b[sel], c[sel]
        pts = pa[:, None] * (1 - u - w)[None, :, None] + pb[:, None] * u[None, :, None] + pc[:, None] * w[None, :, None]
        out.append(pts.reshape(-1, 3))
    return np.concatenate(out)


def _solid(V: np.ndarray, F: np.ndarray, resolution: int, winding: bool) -> tuple[np.ndarray, float, np.ndarray]:
    """Grid origin (3,), voxel size h and the boolean solid mask (nx, ny, nz)."""
    lo, hi = V.min(0), V.max(0)
    h = float((hi - lo).max()) / resolution
    if not np.isfinite(h) or h <= 0:
        raise RigError("The geodesic prior needs a mesh with some extent; all vertices coincide.")
    origin = lo - h
    shape = np.ceil((hi - lo) / h).astype(np.int64) + 2
    solid = np.zeros(tuple(shape), bool)
    cells = np.clip(np.floor((_surface_points(V, F, 0.5 * h) - origin) / h).astype(np.int64), 0, shape - 1)
    solid[tuple(cells.T)] = True
    # Voxels the surface shell encloses are inside. A hole bigger than a voxel lets the outside in: then that
    # part's solid is its shell alone and paths run along the surface, never through air. ``winding`` finds
    # such leaks with the winding number on the layer just outside the shell (a leaked interior is bounded by
    # the surface, so it touches that layer) and, if there is one, fills every border-connected voxel inside.
    labels, _ = ndimage.label(~solid)
    outside = labels == labels[0, 0, 0]  # the padding makes the corner voxel exterior
    solid |= ~outside
    if winding:
        import igl

        layer = np.argwhere(outside & ndimage.binary_dilation(solid, structure=np.ones((3, 3, 3), bool)))
        if len(layer) and (np.abs(igl.fast_winding_number(V, F, origin + (layer + 0.5) * h)) > 0.5).any():
            idx = np.argwhere(outside)
            inside = np.abs(igl.fast_winding_number(V, F, origin + (idx + 0.5) * h)) > 0.5
            solid[tuple(idx[inside].T)] = True
    return origin, h, solid


def _graph(solid: np.ndarray, h: float, seeds: list[tuple[np.ndarray, np.ndarray]]) -> tuple[sp.csr_matrix, np.ndarray]:
    """Directed graph: GVB's 26-neighbour graph over the solid voxels, both ways, plus one source node per joint
    with edges to its seeds; and the node index of every grid cell (-1 outside the solid)."""
    grid, node = voxel_graph(solid, h)  # each undirected voxel pair once
    n = grid.shape[0]
    both = (grid + grid.T).tocoo()
    src, dst, wts = [both.row], [both.col], [both.data]
    for j, (s, d) in enumerate(seeds):
        src.append(np.full(len(s), n + j))
        dst.append(s)
        wts.append(np.maximum(d, 1e-9))  # csgraph drops explicit zeros: keep a seed at distance 0 an edge
    m = n + len(seeds)
    graph = sp.csr_matrix((np.concatenate(wts), (np.concatenate(src), np.concatenate(dst))), shape=(m, m))
    return graph, node


def geodesic_prior(
    vertices: np.ndarray,
    faces: np.ndarray,
    skeleton,
    *,
    resolution: int = 40,
    leaf_tip: float = LEAF_TIP,
    winding: bool = False,
    limit: float = 0.3,
) -> np.ndarray:
    """Volumetric geodesic distance from every vertex to every joint's bones, in units of the AABB diagonal.

    Args:
        vertices: (V, 3) positions; faces: (F, 3) triangle indices.
        skeleton: `viprig.Skeleton` in the mesh's frame.
        resolution: voxels along the AABB's longest side (cost grows with its cube).
        leaf_tip: a leaf's owned tip as a fraction of its parent bone (0 = the leaf's point; 0.25, as bone heat
            and GVB use, scored better on the train split).
        winding: also fill the inside of parts whose surface has holes bigger than a voxel (winding number;
            costs a ``fast_winding_number`` tree, about 0.15 s on a 34k-face mesh).
        limit: paths stop at this length (AABB-diagonal units); a farther (vertex, joint) gets ``limit``.
            Far joints carry no weight, and the search stays local.

    Returns:
        (V, J) float32 distances ≥ 0 (deterministic; smaller = closer through the volume).

    Raises:
        RigError: a mesh without faces or without extent.
    """
    V = np.ascontiguousarray(vertices, np.float64)
    F = np.ascontiguousarray(faces, np.int64)
    if len(F) == 0 or len(V) == 0:
        raise RigError("The geodesic prior needs a triangle mesh; the mesh has no faces.")
    J = skeleton.num_joints
    origin, h, solid = _solid(V, F, resolution, winding)
    cells = np.argwhere(solid)
    n = len(cells)
    centres = origin + (cells + 0.5) * h
    d_joint = owned_distances(centres, skeleton, leaf_tip=leaf_tip)  # (n, J) to each joint's owned segments
    seeds = []
    for j in range(J):
        s = np.flatnonzero(d_joint[:, j] <= 0.87 * h)  # the segment passes through (or by a corner of) the voxel
        if len(s) == 0:
            s = np.array([int(d_joint[:, j].argmin())])
        seeds.append((s, d_joint[s, j]))
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    graph, node = _graph(solid, h, seeds)
    dist = dijkstra(graph, directed=True, indices=np.arange(n, n + J), limit=limit * diag)[:, :n]  # (J, n)
    base = np.floor((V - origin) / h - 0.5).astype(np.int64)
    corner = np.clip(base[:, None, :] + _CORNERS[None], 0, np.array(solid.shape) - 1)  # (V, 8, 3)
    cnode = node[corner[..., 0], corner[..., 1], corner[..., 2]]  # (V, 8)
    rel = [origin[k] + (corner[..., k] + 0.5) * h - V[:, None, k] for k in range(3)]  # (V, 8) each
    off = np.sqrt(rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2]).astype(np.float32)  # np.linalg.norm's sum
    off[cnode < 0] = np.inf
    grid = np.ascontiguousarray(dist.T, np.float32)  # (n, J), row-major: the corner loop gathers whole rows
    D = np.full((len(V), J), np.inf, np.float32)
    step = np.empty_like(D)
    for c in range(len(_CORNERS)):  # one corner at a time (into one buffer) keeps memory at (V, J)
        np.take(grid, np.maximum(cnode[:, c], 0), axis=0, out=step)
        step += off[:, c, None]
        np.minimum(D, step, out=D)
    reached = np.isfinite(D)
    np.minimum(D, limit * diag, out=D)  # the last step into the vertex may cross the limit
    lone = np.flatnonzero(~reached.any(1))
    D[~reached] = limit * diag  # beyond the limit (or in another part): far, clamped
    if len(lone):  # no joint reached it (a separate, boneless part): straight lines, so the row keeps an order
        D[lone] = owned_distances(V[lone], skeleton, leaf_tip=leaf_tip)
    return (D / diag).astype(np.float32)


def prior_weights(distances: np.ndarray, sigma: float = SIGMA) -> np.ndarray:
    """Skinning weights from prior distances: ``softmax_j(−d / σ)``, the "prior alone" baseline.

    ``SIGMA`` was picked on the real-train *train* split only (lowest mean L1 over its blended and rigid
    models with the ground-truth skeleton); val and the public test rigs were not looked at.

    Args:
        distances: (V, J) from `geodesic_prior` (AABB-diagonal units).
        sigma: temperature in the same units.

    Returns:
        (V, J) float32 weights, rows summing to 1.
    """
    z = -np.asarray(distances, np.float64) / sigma
    z -= z.max(1, keepdims=True)
    e = np.exp(z)
    return (e / e.sum(1, keepdims=True)).astype(np.float32)
