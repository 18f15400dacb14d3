"""Tiny characters for tests: a bent tube on a three-joint chain (app, CLI, plots) and a capsule cross (sketches)."""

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
