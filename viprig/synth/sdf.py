"""Signed-distance primitives, smooth union on a sparse grid, and marching-cubes meshing.

Every SDF is negative inside. Primitives are evaluated only on the grid block around their own
bounding box (plus the blend margin), which keeps a character's grid evaluation to a few tens of
milliseconds: outside that block the primitive cannot change the smooth union.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from skimage.measure import marching_cubes

_IDENTITY = np.eye(3, dtype=np.float32)


@dataclass
class Primitive:
    """One SDF primitive attached to an anatomy chain.

    Args:
        kind: ``"cone"`` (capsule with linearly varying radius), ``"ellipsoid"`` or ``"box"`` (rounded).
        chain: index of the anatomy chain the primitive belongs to (for skinning regions).
        a: cone start, or ellipsoid/box centre.
        b: cone end (ignored otherwise).
        ra: cone radius at ``a``; box rounding radius.
        rb: cone radius at ``b``.
        size: ellipsoid semi-axes or box half extents, in the local frame.
        rot: (3, 3) rotation whose columns are the local axes in world coordinates.
        blend: smooth-min width used when adding the primitive to the union (0 = hard union).
    """

    kind: str
    chain: int
    a: np.ndarray
    b: np.ndarray | None = None
    ra: float = 0.0
    rb: float = 0.0
    size: np.ndarray | None = None
    rot: np.ndarray = field(default_factory=lambda: _IDENTITY.copy())
    blend: float = 0.0

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned (lo, hi) box that contains the primitive's interior."""
        if self.kind == "cone":
            r = max(self.ra, self.rb)
            return np.minimum(self.a, self.b) - r, np.maximum(self.a, self.b) + r
        # a rotated box/ellipsoid fits in the box spanned by |R| @ half-size
        ext = np.abs(self.rot) @ np.asarray(self.size, np.float32)
        return self.a - ext, self.a + ext

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Signed distance (approximate for tapered cones and ellipsoids) at points ``p`` (N, 3)."""
        if self.kind == "cone":
            return _cone(p, self.a, self.b, self.ra, self.rb)
        q = (p - self.a) @ self.rot  # world -> local coordinates
        if self.kind == "ellipsoid":
            return _ellipsoid(q, self.size)
        return _rounded_box(q, self.size, self.ra)


def _cone(p: np.ndarray, a: np.ndarray, b: np.ndarray, ra: float, rb: float) -> np.ndarray:
    ba = b - a
    denom = max(float(ba @ ba), 1e-12)
    t = np.clip((p - a) @ ba / denom, 0.0, 1.0)
    q = p - a - t[:, None] * ba
    return np.sqrt((q * q).sum(1)) - (ra + t * (rb - ra))


def _ellipsoid(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    # Inigo Quilez's bound: exact on the axes, a good approximation elsewhere, sign always right.
    k0 = np.sqrt(((q / r) ** 2).sum(1))
    k1 = np.sqrt(((q / (r * r)) ** 2).sum(1))
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)


def _rounded_box(q: np.ndarray, half: np.ndarray, rounding: float) -> np.ndarray:
    d = np.abs(q) - (half - rounding)
    outside = np.sqrt((np.maximum(d, 0.0) ** 2).sum(1))
    return outside + np.minimum(d.max(1), 0.0) - rounding


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (never above ``min(a, b)``, so the union only grows)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def union_sdf(prims: list[Primitive], p: np.ndarray) -> np.ndarray:
    """Hard union of all primitives at points ``p`` (N, 3); slightly conservative vs the blended surface."""
    out = np.full(len(p), np.inf, np.float32)
    for prim in prims:
        out = np.minimum(out, prim.sdf(p))
    return out


def primitive_distances(prims: list[Primitive], p: np.ndarray) -> np.ndarray:
    """(N, P) SDF of every primitive at every point."""
    return np.stack([prim.sdf(p) for prim in prims], axis=1).astype(np.float32)


def evaluate_grid(prims: list[Primitive], h: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample the smooth union of ``prims`` on a regular grid with spacing ``h``.

    Returns:
        (values (nx, ny, nz) float32, origin (3,)). Values far from every primitive are a positive
        constant; only the sign and the values near the zero level matter for meshing.
    """
    los, his = zip(*(prim.bounds() for prim in prims))
    lo = np.min(los, 0) - 3 * h
    hi = np.max(his, 0) + 3 * h
    shape = np.ceil((hi - lo) / h).astype(int) + 1
    kmax = max(prim.blend for prim in prims)
    far = np.float32(kmax + 4 * h)
    grid = np.full(tuple(shape), far, np.float32)
    axes = [lo[i] + h * np.arange(shape[i], dtype=np.float32) for i in range(3)]
    for prim, plo, phi in zip(prims, los, his):
        margin = prim.blend + 2 * h
        i0 = np.clip(np.floor((plo - margin - lo) / h).astype(int), 0, shape - 1)
        i1 = np.clip(np.ceil((phi + margin - lo) / h).astype(int) + 1, 1, shape)
        xs, ys, zs = (axes[i][i0[i] : i1[i]] for i in range(3))
        pts = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)
        d = prim.sdf(pts).reshape(len(xs), len(ys), len(zs))
        block = grid[i0[0] : i1[0], i0[1] : i1[1], i0[2] : i1[2]]
        block[...] = smooth_min(block, d, prim.blend)
    return grid, lo.astype(np.float32)


def _mc(prims: list[Primitive], h: float) -> tuple[np.ndarray, np.ndarray]:
    grid, origin = evaluate_grid(prims, h)
    # with skimage's default ('descent') winding, a field that grows outwards gives outward-facing
    # counter-clockwise triangles (positive volume); 'ascent' would flip them inwards
    verts, faces, _, _ = marching_cubes(grid, 0.0, spacing=(h, h, h))
    return (verts + origin).astype(np.float32), faces.astype(np.int32)


def mesh_primitives(
    prims: list[Primitive], target_faces: int, min_radius: float, face_range: tuple[int, int] = (5000, 30000)
) -> tuple[np.ndarray, np.ndarray]:
    """Mesh the smooth union with marching cubes at a resolution chosen for ``target_faces``.

    A coarse pass measures how many faces the shape gives at a known spacing (faces scale as 1/h²),
    then the fine pass uses the spacing predicted for the target, refined so the thinnest part
    (``min_radius``) spans at least ~1.5 voxels, and clamped into ``face_range``.

    Returns:
        (vertices (V, 3) float32, faces (F, 3) int32) of one closed surface.
    """
    los, his = zip(*(prim.bounds() for prim in prims))
    extent = float((np.max(his, 0) - np.min(los, 0)).max())
    h_coarse = extent / 36.0
    _, f_coarse = _mc(prims, h_coarse)
    density = len(f_coarse) * h_coarse**2  # faces * h^2 is ~constant for a given shape

    def spacing(n_faces: float) -> float:
        return float(np.sqrt(density / n_faces))

    lo_f, hi_f = face_range
    h = min(spacing(target_faces), min_radius / 1.5)
    h = float(np.clip(h, spacing(hi_f * 0.9), spacing(lo_f * 1.15)))
    verts, faces = _mc(prims, h)
    if not lo_f <= len(faces) <= hi_f:  # the 1/h² law is approximate; one corrective pass
        h *= float(np.sqrt(len(faces) / np.clip(len(faces), lo_f * 1.2, hi_f * 0.85)))
        verts, faces = _mc(prims, h)
    return verts, faces
