"""The anatomy graph: chains (polylines with radii) that both the SDF body and every rig variant follow.

A character is a tree of chains (spine, neck, head, limbs, tail, ...). Each child chain starts at a
point on its parent chain. SDF primitives are laid along the chain polylines with radii > 0, so any
joint placed on a polyline lies inside the body; rig variants differ only in where on the chains
joints go, which chains get joints, how branches attach and which joint is the root.

World frame while building: y up, +z forward (the character's front), +x the character's left.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from .sdf import Primitive


@dataclass
class Chain:
    """A polyline of the anatomy graph.

    Args:
        name: joint-name prefix, e.g. ``"arm_L"``; joints become ``arm_L_0``, ``arm_L_1``, ...
        kind: region kind used by rigidity styles (``"arm"``, ``"spine"``, ``"tail"``, ...).
        points: (K, 3) knots; ``points[0]`` lies on the parent chain at ``attach``.
        radii: (K,) body radius at each knot (the SDF tube radius; ≥ the character's minimum).
        parent: index of the parent chain, -1 for the root chain (always chain 0).
        attach: arc-length fraction on the parent chain where this chain starts.
        smooth: True for flexible chains (spine, neck, tail) whose joints are resampled uniformly by
            arc length; False for limbs whose joints sit on the knots (elbow, knee, ...).
        segs: (compact, detailed) joint counts for smooth chains.
        optional: present only in detailed-style variants (fingers, toes, ears, jaw).
        drop_first: the first knot (clavicle, hip bone) may be left without a joint.
        optional_knots: knot indices that only detailed variants use (e.g. the ball of the foot).
    """

    name: str
    kind: str
    points: np.ndarray
    radii: np.ndarray
    parent: int = -1
    attach: float = 0.0
    smooth: bool = False
    segs: tuple[int, int] = (1, 1)
    optional: bool = False
    drop_first: bool = False
    optional_knots: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, np.float32)
        self.radii = np.asarray(self.radii, np.float32)
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(cum[-1])
        self.knot_t = (cum / max(self.length, 1e-9)).astype(np.float64)

    def point_at(self, t: float | np.ndarray) -> np.ndarray:
        """Point(s) at arc-length fraction ``t`` in [0, 1]."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        out = np.stack([np.interp(t, self.knot_t, self.points[:, i]) for i in range(3)], -1)
        return out.astype(np.float32)

    def radius_at(self, t: float) -> float:
        return float(np.interp(t, self.knot_t, self.radii))


@dataclass
class Accessory:
    """A separate, rigid, closed mesh component riding on one point of a chain."""

    vertices: np.ndarray
    faces: np.ndarray
    chain: int
    t: float


@dataclass
class Anatomy:
    """Chains + SDF primitives + accessories of one character, in the building (world) frame."""

    family: str
    chains: list[Chain] = field(default_factory=list)
    prims: list[Primitive] = field(default_factory=list)
    accessories: list[Accessory] = field(default_factory=list)
    min_radius: float = 0.05
    front_attach: float = 1.0  # spine fraction nearest the front limbs: the "chest" root

    def add(self, chain: Chain) -> int:
        """Append a chain (its parent must already exist) and return its index."""
        if chain.parent >= len(self.chains):
            raise ValueError("parent chains must be added before their children")
        chain.radii = np.maximum(chain.radii, self.min_radius)
        self.chains.append(chain)
        return len(self.chains) - 1

    def start(self, parent: int, attach: float) -> np.ndarray:
        """The point where a child chain attached at ``attach`` on ``parent`` starts."""
        return self.chains[parent].point_at(attach)[0]

    def tube(self, ci: int, blend: float | None = None, first: int = 0) -> None:
        """Lay tapered capsules along chain ``ci`` from knot ``first`` on."""
        ch = self.chains[ci]
        for k in range(first, len(ch.points) - 1):
            ra, rb = float(ch.radii[k]), float(ch.radii[k + 1])
            k_blend = 0.35 * min(ra, rb) if blend is None else blend
            self.prims.append(Primitive("cone", ci, ch.points[k], ch.points[k + 1], ra, rb, blend=k_blend))

    def blob(self, ci: int, centre, size, rot=None, blend: float = 0.05, kind: str = "ellipsoid", rounding=0.0):
        """Add an ellipsoid or rounded box belonging to chain ``ci``."""
        size = np.maximum(np.asarray(size, np.float32), self.min_radius)
        rot = np.eye(3, dtype=np.float32) if rot is None else np.asarray(rot, np.float32)
        self.prims.append(
            Primitive(kind, ci, np.asarray(centre, np.float32), size=size, rot=rot, ra=rounding, blend=blend)
        )

    def accessory(self, mesh: trimesh.Trimesh, ci: int, t: float) -> None:
        self.accessories.append(Accessory(np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces), ci, t))


# ---------------------------------------------------------------- small geometry helpers used by builders


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], np.float32)


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], np.float32)


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float32)


def frame(direction, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Rotation whose local z axis points along ``direction`` (columns are the local axes)."""
    z = np.asarray(direction, np.float64)
    z = z / max(np.linalg.norm(z), 1e-12)
    up = np.asarray(up, np.float64)
    if abs(z @ up) > 0.95:
        up = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], 1).astype(np.float32)


def transform(rot: np.ndarray, centre) -> np.ndarray:
    """4x4 homogeneous matrix from a rotation and a translation."""
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = centre
    return m


def random_rotation(rng: np.random.Generator, max_angle_deg: float) -> np.ndarray:
    """A rotation about a random axis by at most ``max_angle_deg``."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = np.deg2rad(rng.uniform(-max_angle_deg, max_angle_deg))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return (np.eye(3) + np.sin(ang) * k + (1 - np.cos(ang)) * k @ k).astype(np.float32)


def mirror(p) -> np.ndarray:
    """Mirror a point to the other side (x -> -x)."""
    q = np.array(p, np.float32)
    q[..., 0] *= -1
    return q
