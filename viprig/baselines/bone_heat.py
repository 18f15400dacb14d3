"""Bone-heat skinning (Pinocchio; Baran & Popović 2007), per joint in the glTF convention.

Each joint j owns the segments from j to its children; a leaf owns its own point (or a short tip
along its parent→leaf direction, ``leaf_tip``). Weights of joint j solve the heat equilibrium

    (−L + diag(Ã H)) w_j = Ã H p_j,

with L the cotangent Laplacian (``robust_laplacian``, which is −cotmatrix on a clean mesh and
stays well-posed on messy ones), Ã the full one-ring area of each vertex, ``H_ii = k_i / d_i²``
(d_i the distance to the nearest *visible* joint, k_i the number of joints tied at that distance)
and ``p_ij = 1/k_i`` for those joints. A joint is visible from a vertex when the segment from the
vertex to its projection on the joint's nearest segment stays outside the mesh
(one embree ray per candidate pair, `_visibility`) and lies within 60° of the vertex normal (Pinocchio's cone test;
normals are flipped for a mesh wound inside-out).

The mesh is welded first (vertices at exactly the same position merged, `welded`): exported meshes split their
vertices along UV seams and hard edges, which would cut the diffusion there. Above ``MAX_SOLVE_VERTICES`` welded
vertices the system is solved on a vertex-clustered copy (`viprig.mesh.cluster_vertices`) to bound the factor's
memory, and each vertex takes its cluster representative's weights.

Fallbacks (ours, documented): without embree the ray test is skipped (normal cone only); a vertex
that sees no joint gets a weak attachment (``1e-3 · H``) to its nearest joint, so components with
no visible joint (separate accessories) keep the system non-singular; vertices in no face get
their nearest joint one-hot. The system is factored once and solved for all joints in one call; results are
clipped to [0, 1], entries ≤ 1e-8 dropped and rows normalized.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..errors import RigError
from ..mesh import cluster_vertices, drop_collapsed_faces

NEAREST_TIE = 1.0001  # Pinocchio: joints within this factor of the nearest are candidates
VISIBLE_TIE = 1.00001
CONE_COS = 0.5  # 60° normal cone
BLIND_STRENGTH = 1e-3
PROJECTION_BLOCK = 16384  # vertices per block of the (vertices, segments) projections
# Above this many (welded) vertices bone heat is solved on a vertex-clustered mesh and each vertex takes its
# cluster representative's weights: SuperLU's factor of a 164k-vertex Laplacian holds 39M entries (~0.9 GB peak).
MAX_SOLVE_VERTICES = 50_000
# (vertices x joints) of the solves split over two threads: smaller ones gain nothing, larger ones are bound by
# memory (at 164k vertices two at once would raise the peak by 50 MB)
SPLIT_SOLVE_ENTRIES = (200_000, 2_000_000)


def joint_segments(skeleton, *, leaf_tip: float = 0.25) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The segments each joint owns (glTF convention).

    Args:
        skeleton: `viprig.Skeleton`.
        leaf_tip: a leaf's tip length as a fraction of its parent bone (0 = the leaf's point).

    Returns:
        starts (S, 3), ends (S, 3) float64 and owner (S,) int64 joint index per segment.
    """
    joints = skeleton.joints.astype(np.float64)
    starts, ends, owner = [], [], []
    kids = skeleton.children()
    for j in range(skeleton.num_joints):
        if kids[j]:
            for c in kids[j]:
                starts.append(joints[j])
                ends.append(joints[c])
                owner.append(j)
        else:
            p = skeleton.parents[j]
            tip = joints[j] + leaf_tip * (joints[j] - joints[p]) if p >= 0 else joints[j]
            starts.append(joints[j])
            ends.append(tip)
            owner.append(j)
    return np.array(starts), np.array(ends), np.array(owner, dtype=np.int64)


def segment_projection(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on segments and distances.

    Args:
        points: (V, 3); a, b: (S, 3) segment ends.

    Returns:
        distances (V, S) and closest-point parameters t (V, S) in [0, 1].
    """
    # One coordinate at a time on (V, S) arrays, summed x, y, z in that order as a reduction over a length-3
    # axis (and np.linalg.norm) does: the same numbers without (V, S, 3) temporaries, several times faster.
    ab = b - a  # (S, 3)
    ab2 = np.maximum((ab * ab).sum(1), 1e-20)
    rel = [points[:, k, None] - a[None, :, k] for k in range(3)]  # (V, S) each
    t = np.clip((rel[0] * ab[:, 0] + rel[1] * ab[:, 1] + rel[2] * ab[:, 2]) / ab2, 0.0, 1.0)  # (V, S)
    e = [points[:, k, None] - (a[None, :, k] + t * ab[:, k]) for k in range(3)]
    return np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]), t


def owned_distances(points: np.ndarray, skeleton, *, leaf_tip: float = 0.25) -> np.ndarray:
    """(V, J) distance from each point to each joint's owned segments: `joint_distances` without the index."""
    a, b, owner = joint_segments(skeleton, leaf_tip=leaf_tip)
    d_seg, _ = segment_projection(points, a, b)
    return np.minimum.reduceat(d_seg, _first_segments(owner), axis=1)  # the minimum over each joint's run


def _first_segments(owner: np.ndarray) -> np.ndarray:
    """(J,) the first column of each joint's segments: `joint_segments` lists them together, joints in order, at
    least one each, so joint j's segments are the run of columns from ``first[j]`` to ``first[j + 1]``."""
    return np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])


def joint_distances(points: np.ndarray, skeleton, *, leaf_tip: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each point to each joint's owned segments.

    Returns:
        dist (V, J) and nearest segment index (V, J) into `joint_segments`.
    """
    a, b, owner = joint_segments(skeleton, leaf_tip=leaf_tip)
    return _nearest_owned(segment_projection(points, a, b)[0], owner, skeleton.num_joints)


def _nearest_owned(d_seg: np.ndarray, owner: np.ndarray, J: int) -> tuple[np.ndarray, np.ndarray]:
    """`joint_distances` from the (V, S) segment distances: the minimum over each joint's segments, and which
    (only branching joints own more than one)."""
    first = _first_segments(owner)
    dist = np.minimum.reduceat(d_seg, first, axis=1)
    seg = np.tile(first, (len(d_seg), 1))
    ends = np.r_[first[1:], len(owner)]
    for j in np.flatnonzero(ends - first > 1):
        seg[:, j] += d_seg[:, first[j] : ends[j]].argmin(1)  # the first of tied segments, as a strict < scan gives
    return dist, seg


def mesh_arrays(vertices: np.ndarray, faces: np.ndarray, method: str) -> tuple[np.ndarray, np.ndarray]:
    """The mesh as a baseline reads it: float64 vertices and int64 faces, both C-contiguous (libigl wants that).

    Args:
        vertices: (V, 3) positions; faces: (F, 3) triangle indices.
        method: the baseline's name, for the error message.

    Returns:
        ``(V, F)``.

    Raises:
        RigError: when the mesh has no faces (both baselines work on the surface).
    """
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    if len(F) == 0:
        raise RigError(f"{method} needs a triangle mesh; the mesh has no faces.")
    return V, F


def _vertex_normals(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward area-weighted vertex normals (V, 3) and full one-ring areas (V,).

    A mesh wound inside-out (negative signed volume) gets its normals flipped, so the cone test
    still looks outwards.
    """
    cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # (F, 3), |cross| = 2·area
    n = np.zeros_like(V)
    for k in range(3):
        np.add.at(n, F[:, k], cross)
    if (V[F[:, 0]] * cross).sum() < 0:  # 6 × signed volume
        n = -n
    area = np.bincount(F.ravel(), weights=np.repeat(0.5 * np.linalg.norm(cross, axis=1), 3), minlength=len(V))
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20), area


def _visibility(V: np.ndarray, F: np.ndarray, origins: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(P,) whether the segment from ``origins[p]`` to vertex ``rows[p]`` stays clear of the mesh (all True without
    embree).

    One ray per (vertex, candidate bone) pair, from the vertex's projection on the bone to the vertex; a hit
    before the vertex blocks it unless the face hit is one of the vertex's own. libigl's ``bone_visible`` casts a
    ray from every vertex to one bone per call, ~15x the work for the one or two bones a vertex is a candidate of;
    the two agree on 98.5-100 % of candidate pairs on real-train rigs (they differ where a bone leaves the mesh).
    """
    vis = np.ones(len(rows), dtype=bool)
    try:
        from igl.embree import EmbreeIntersector
    except ImportError:  # pragma: no cover - libigl wheels ship embree; keep the cone test alone
        return vis
    tracer = EmbreeIntersector()
    tracer.init(np.asfortranarray(V, np.float32), np.asfortranarray(F, np.int32))
    o = origins.astype(np.float32)
    d = (V[rows] - origins).astype(np.float32)  # t = 1 at the vertex
    for p in range(len(rows)):
        face, t = tracer.intersectRay_first(o[p], d[p], 0.0, 1.0)[:2]
        if face >= 0 and t < 1.0 - 1e-4 and rows[p] not in F[face]:
            vis[p] = False
    return vis


def bone_heat_weights(vertices: np.ndarray, faces: np.ndarray, skeleton, *, leaf_tip: float = 0.25) -> np.ndarray:
    """Pinocchio bone-heat skinning weights, one column per joint.

    Args:
        vertices: (V, 3) positions; faces: (F, 3) triangle indices.
        skeleton: `viprig.Skeleton` in the mesh's frame.
        leaf_tip: a leaf's tip length as a fraction of its parent bone (0 = the leaf's point).

    Returns:
        (V, J) float32 weights, rows summing to 1.

    Raises:
        RigError: when the mesh has no faces.
    """
    V, F = mesh_arrays(vertices, faces, "Bone heat")
    if skeleton.num_joints == 1:
        return np.ones((len(V), 1), np.float32)
    Vw, Fw, twin = welded(V, F)
    if len(Vw) > MAX_SOLVE_VERTICES:  # the direct solve's fill-in grows faster than V: solve on clusters
        kept, rep, Fc = cluster_vertices(Vw, Fw, MAX_SOLVE_VERTICES)
        return _bone_heat(Vw[kept], Fc, skeleton, leaf_tip)[rep[twin]]
    return _bone_heat(Vw, Fw, skeleton, leaf_tip)[twin]


def welded(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mesh with vertices at exactly the same position merged, faces that collapse dropped.

    Exported game meshes split every vertex on a UV seam or hard edge (28-83 % of the 21 shared rigs' vertices
    are such twins): split, the Laplacian does not diffuse across the seam and a twin's faces block the
    visibility ray of the vertex beside it. Welded, bone heat sees the surface the artist modelled.

    Returns:
        welded vertices (W, 3), faces (F', 3) into them, and (V,) the welded index of every input vertex.
    """
    Vw, twin = np.unique(V, axis=0, return_inverse=True)
    twin = twin.reshape(-1)
    return Vw, drop_collapsed_faces(twin[F]), twin


def _bone_heat(V: np.ndarray, F: np.ndarray, skeleton, leaf_tip: float) -> np.ndarray:
    """`bone_heat_weights` of a welded mesh (float64 (V, 3), int64 (F, 3))."""
    import robust_laplacian

    J = skeleton.num_joints
    a, b, owner = joint_segments(skeleton, leaf_tip=leaf_tip)
    normal, area = _vertex_normals(V, F)
    # (V, J) distances, and the candidates (joints tied with the nearest, Pinocchio) with their projection on
    # their nearest segment, in blocks of vertices: the (V, S) temporaries of a 164k-vertex mesh would be ~0.6 GB
    dist, seg = np.empty((len(V), J)), np.empty((len(V), J), np.int64)
    cand = np.empty((len(V), J), dtype=bool)
    rows, cols, origin = [], [], []
    for lo in range(0, len(V), PROJECTION_BLOCK):
        blk = slice(lo, lo + PROJECTION_BLOCK)
        d_seg, t = segment_projection(V[blk], a, b)  # (n, S)
        dist[blk], seg[blk] = _nearest_owned(d_seg, owner, J)  # as `joint_distances`
        cand[blk] = dist[blk] <= NEAREST_TIE * dist[blk].min(1, keepdims=True)
        r, c = np.nonzero(cand[blk])
        s_c = seg[blk][r, c]
        rows.append(r + lo)
        cols.append(c)
        origin.append(a[s_c] + t[r, s_c][:, None] * (b - a)[s_c])  # (P, 3)
    rows, cols, origin = np.concatenate(rows), np.concatenate(cols), np.concatenate(origin)
    to_v = V[rows] - origin
    ok = (to_v * normal[rows]).sum(1) >= CONE_COS * np.linalg.norm(to_v, axis=1)  # normal cone
    visible = np.zeros_like(cand)
    visible[rows[ok], cols[ok]] = _visibility(V, F, origin[ok], rows[ok])  # rays only where the cone passes

    d_vis = np.where(visible, dist, np.inf).min(1)
    blind = ~np.isfinite(d_vis)
    d_att = np.where(blind, dist.min(1), d_vis)
    attach = np.where(blind[:, None], cand, visible & (dist <= VISIBLE_TIE * d_att[:, None]))  # (V, J)
    k = attach.sum(1)
    H = k / (d_att + 1e-8) ** 2 * np.where(blind, BLIND_STRENGTH, 1.0)
    p = attach / np.maximum(k, 1)[:, None]  # (V, J)

    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    remap = np.cumsum(used) - 1
    L, _ = robust_laplacian.mesh_laplacian(V[used], remap[F])  # PSD, i.e. −cotmatrix
    aH = area[used] * H[used]
    # A component whose vertices all have zero area (degenerate faces) makes the system singular; a
    # vanishing diagonal term keeps it solvable, and those vertices fall back to their nearest joint below.
    lu = splu(sp.csc_matrix(L + sp.diags(aH + 1e-9 * max(float(aH.mean()), 1e-12))))
    W = np.zeros((len(V), J))
    W[used] = _solve(lu, aH[:, None] * p[used])
    W[~used] = np.eye(J)[dist[~used].argmin(1)]

    W = np.clip(W, 0.0, 1.0)
    W[W <= 1e-8] = 0.0
    s = W.sum(1, keepdims=True)
    empty = s[:, 0] <= 0
    W[empty] = np.eye(J)[dist[empty].argmin(1)]
    return (W / W.sum(1, keepdims=True)).astype(np.float32)


def _solve(lu, rhs: np.ndarray) -> np.ndarray:
    """``lu.solve(rhs)`` for every joint's column: in one call (3x faster than one per joint), and for a system of
    `SPLIT_SOLVE_ENTRIES` in two halves on two threads (SuperLU's solve releases the GIL; the same numbers to the
    bit)."""
    if not SPLIT_SOLVE_ENTRIES[0] <= rhs.size <= SPLIT_SOLVE_ENTRIES[1] or rhs.shape[1] < 2:
        return lu.solve(rhs)
    from concurrent.futures import ThreadPoolExecutor

    rhs = np.asfortranarray(rhs)  # each half a contiguous block, which SuperLU reads without a copy
    out = np.empty_like(rhs)
    half = rhs.shape[1] // 2

    def solve(cols: slice) -> None:
        out[:, cols] = lu.solve(rhs[:, cols])

    with ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(solve, (slice(half), slice(half, None))))
    return out
