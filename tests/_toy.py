"""Tiny characters for tests: a bent tube on a three-joint chain (app, CLI, plots), a capsule cross (sketches),
a bare tube mesh (baselines, skinning) and a tube bent far from the origin (export, rig I/O)."""

import numpy as np
import trimesh

from viprig import Rig, Skeleton
from viprig.mesh import prepare_mesh


def toy_mesh() -> trimesh.Trimesh:
    """A capped cylinder along y, normalized like `viprig.load_mesh` (about a thousand vertices)."""
    tube = trimesh.creation.cylinder(radius=0.25, height=2.0, sections=16)
    tube.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # z-axis -> y-axis
    # Split the long side faces so there are vertices along the tube for the weights to blend over.
    v, f = trimesh.remesh.subdivide_to_size(tube.vertices, tube.faces, max_edge=0.2)
    return prepare_mesh(trimesh.Trimesh(v, f, process=False))


def toy_rig() -> Rig:
    """The tube with a root-mid-tip chain and smooth weights that blend across the middle."""
    mesh = toy_mesh()
    joints = np.array([[0, -1, 0], [0, 0, 0], [0, 1, 0]], np.float32) * 0.9
    skeleton = Skeleton(joints, [-1, 0, 1], names=["root", "mid", "tip"])
    y = np.asarray(mesh.vertices)[:, 1]
    # Joint j owns the bone from j towards its child (DESIGN §3): root below 0, mid above.
    upper = 1 / (1 + np.exp(-y / 0.15))
    weights = np.stack([1 - upper, upper, np.zeros_like(y)], 1)
    return Rig(mesh=mesh, skeleton=skeleton, weights=weights / weights.sum(1, keepdims=True))


def cross() -> tuple[trimesh.Trimesh, Skeleton]:
    """Two capsules crossed like a body and arms, with a six-joint tree: pelvis, spine, chest, two hands, head."""
    body = trimesh.creation.capsule(height=1.4, radius=0.15)
    body.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    arms = trimesh.creation.capsule(height=1.4, radius=0.12)
    arms.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    arms.apply_translation([0, 0.4, 0])
    mesh = prepare_mesh(trimesh.util.concatenate([body, arms]))
    joints = [[0, -0.6, 0], [0, 0, 0], [0, 0.4, 0], [-0.6, 0.4, 0], [0.6, 0.4, 0], [0, 0.8, 0]]
    return mesh, Skeleton(joints, [-1, 0, 1, 2, 2, 2])


def tube(n_rings: int = 41, n_sides: int = 24, radius: float = 0.15, y0: float = -1.0, y1: float = 1.0):
    """A closed tube along y: rings of vertices, quads split in two, capped by a fan at each end."""
    ys = np.linspace(y0, y1, n_rings)
    th = np.linspace(0, 2 * np.pi, n_sides, endpoint=False)
    ring = np.stack([radius * np.cos(th), np.zeros_like(th), radius * np.sin(th)], 1)
    V = np.concatenate([ring + [0, y, 0] for y in ys] + [[[0, y0, 0], [0, y1, 0]]])
    i, k = np.meshgrid(np.arange(n_rings - 1), np.arange(n_sides), indexing="ij")
    a = (i * n_sides + k).ravel()
    b = (i * n_sides + (k + 1) % n_sides).ravel()
    quads = np.concatenate([np.stack([a, a + n_sides, b], 1), np.stack([b, a + n_sides, b + n_sides], 1)])
    bot, top, last = len(V) - 2, len(V) - 1, (n_rings - 1) * n_sides
    kk = np.arange(n_sides)
    caps = np.concatenate(
        [
            np.stack([np.full(n_sides, bot), kk, (kk + 1) % n_sides], 1),
            np.stack([np.full(n_sides, top), last + (kk + 1) % n_sides, last + kk], 1),
        ]
    )
    return V, np.concatenate([quads, caps])


def bent_cylinder_rig(num_joints: int = 3) -> Rig:
    """A tube bent by 90° at its middle, in user units far from the origin, with a joint chain inside.

    Weights are a soft assignment to the bones (joint j owns the bone towards its child), so with
    more than four joints some vertices have more than four influences.
    """
    s = np.linspace(0.0, 1.0, 25)
    # Centre line: up the y axis, then along x, through the bend at s = 0.5.
    centre = np.where(s[:, None] < 0.5, np.stack([0 * s, 2 * s, 0 * s], 1), np.stack([2 * s - 1, 0 * s + 1, 0 * s], 1))
    tangent = np.where(s[:, None] < 0.5, [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
    ring = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    side = np.cross(tangent, [0.0, 0.0, 1.0])
    verts = (
        centre[:, None] + 0.15 * (np.cos(ring)[None, :, None] * side[:, None] + np.sin(ring)[None, :, None] * [0, 0, 1])
    ).reshape(-1, 3)
    faces = []
    for i in range(len(s) - 1):
        for k in range(16):
            a, b = i * 16 + k, i * 16 + (k + 1) % 16
            faces += [[a, b, b + 16], [a, b + 16, a + 16]]
    user = verts * 10.0 + [100.0, -20.0, 5.0]  # the export must restore these units
    mesh = prepare_mesh(trimesh.Trimesh(user, np.array(faces), process=False))
    t = np.linspace(0.0, 1.0, num_joints)
    path = np.where(t[:, None] < 0.5, np.stack([0 * t, 2 * t, 0 * t], 1), np.stack([2 * t - 1, 0 * t + 1, 0 * t], 1))
    joints = mesh.metadata["normalization"].to_model(path * 10.0 + [100.0, -20.0, 5.0])
    skel = Skeleton(joints, np.arange(num_joints) - 1, [f"bone_{i}" for i in range(num_joints)])
    seg = np.repeat(s, 16)
    owner_pos = np.linspace(0, 1, num_joints)[None, :]
    w = np.exp(-(((seg[:, None] - owner_pos) * num_joints * 1.2) ** 2))
    w /= w.sum(1, keepdims=True)
    return Rig(mesh=mesh, skeleton=skel, weights=w.astype(np.float32))
