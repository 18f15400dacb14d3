"""The mirror plane of a joint cloud: `symmetry_frame`, the first step of `viprig.bone_names`.

A character's left and right limbs mirror each other about a vertical plane. The plane is searched over
horizontal normals (preferring x, the model frame's convention, when several fit equally well) and then refined
in heading and lean, so a character turned about the up axis, or leaning some degrees, still gets its sides right.
Joints on the plane (spine, head, tail) pair with nothing and so say nothing about the plane.
"""

from __future__ import annotations

import numpy as np

PLANE_STEPS = 60  # horizontal normals tried, 3° apart (symmetric under x -> -x, so mirroring finds the same plane)
AXIS_PRIOR = 0.01  # symmetry-error penalty for a plane turned 90° away from x: ties prefer the convention
UNINFORMATIVE = 0.05  # the symmetry error of a joint on the plane (it pairs with nothing)
SIDE_TOL = 0.02  # fraction of the skeleton's extent within which a joint (or a subtree) counts as on the plane


def _mirror_error(p: np.ndarray, n: np.ndarray) -> tuple[float, float]:
    """``(error, offset)`` of the mirror plane with normal ``n``.

    A joint off the plane scores the distance from its mirror image to the nearest joint (a fraction of the
    skeleton's extent); a joint on the plane says nothing about symmetry and scores `UNINFORMATIVE`, so a plane
    that most joints merely lie in (a flat skeleton's frontal plane) does not beat the one that pairs its limbs.

    Args:
        p: (N, 3) float64 joint positions.
        n: (3,) unit normal of the plane.

    Returns:
        The mean error per joint and the plane's offset along ``n``.
    """
    scale = max(float(np.ptp(p, 0).max()), 1e-9)
    s = p @ n
    c = float(np.median(s))
    for _ in range(2):  # refine the offset from the mirror matches (the median is only a start)
        mirrored = p - 2.0 * (s - c)[:, None] * n
        d = np.linalg.norm(mirrored[:, None] - p[None], axis=2)
        match = d.argmin(1)
        c = float(np.mean((s + s[match]) / 2.0))
    off = np.abs(s - c) > SIDE_TOL * scale
    return (float(d.min(1)[off].sum()) / scale + UNINFORMATIVE * float((~off).sum())) / len(p), c


def _normal(theta: float, phi: float) -> np.ndarray:
    """The unit normal at heading ``theta`` (0 is +x) tilted by ``phi`` towards +y."""
    return np.array([np.cos(theta) * np.cos(phi), np.sin(phi), np.sin(theta) * np.cos(phi)])


def symmetry_frame(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The near-vertical mirror plane that best maps a point set onto itself.

    Horizontal normals are searched 3° apart, then the best is refined in heading and tilt (a rigged mesh may
    lean by some degrees); the search grids are symmetric, so a mirrored skeleton finds the mirrored plane.

    Args:
        points: (N, 3) joint positions, y up.

    Returns:
        ``(normal, offset)``: a unit normal and the plane's offset along it (its sign not yet meaningful).
    """
    p = np.asarray(points, np.float64)
    best = (np.inf, 0.0, 0.0)
    for k in range(PLANE_STEPS):
        th = np.pi * k / PLANE_STEPS
        err = _mirror_error(p, _normal(th, 0.0))[0] + AXIS_PRIOR * (1.0 - abs(np.cos(th)))
        if err < best[0] - 1e-9:
            best = (err, th, 0.0)
    th0 = best[1]
    for dth in np.radians(np.arange(-3.0, 3.01, 1.0)):
        for phi in np.radians(np.arange(-20.0, 20.01, 2.5)):
            th = th0 + dth
            err = _mirror_error(p, _normal(th, phi))[0] + AXIS_PRIOR * (1.0 - abs(np.cos(th)) * np.cos(phi))
            if err < best[0] - 1e-9:
                best = (err, th, phi)
    n = _normal(best[1], best[2])
    return n, _mirror_error(p, n)[1]
