"""Skinned, animated ``.glb`` export with pygltflib (DESIGN §8).

Layout: node 0 is the mesh (a scene root, not a child of a joint, as the glTF spec advises for
skinned meshes); nodes 1..J are the joints in skeleton order, nested as the skeleton is, with local
translations and identity rotations, so the rest pose is the bind pose. Everything is written in
the user's original coordinates. The output passes the Khronos validator with no issues.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pygltflib
from pygltflib import (
    ANIM_LINEAR,
    ARRAY_BUFFER,
    ELEMENT_ARRAY_BUFFER,
    FLOAT,
    SCALAR,
    TRIANGLES,
    UNSIGNED_BYTE,
    UNSIGNED_INT,
    UNSIGNED_SHORT,
    VEC3,
    VEC4,
)

from .errors import RigError
from .mesh import normalization_of

if TYPE_CHECKING:
    import trimesh

    from .rig import Rig

GENERATOR = "ViP-Rig 0.1 (pygltflib)"  # `rig_io` recognises its own files by this prefix
PREVIEW_SECONDS = 2.0
PREVIEW_KEYS = 21
PREVIEW_DEGREES = 25.0
PREVIEW_PHASE = 0.6  # radians of phase shift per level of depth: a wave travels down each chain


def top4_influences(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The four largest influences per vertex, renormalized as the glTF validator accepts them.

    Weights are rounded to 6 decimals, the first (largest) slot absorbs the rounding so every row
    sums to 1 in float32, and slots with zero weight point at joint 0 (the validator warns otherwise).

    Args:
        weights: (V, J) non-negative weights.

    Returns:
        ``(joints (V, 4) int64, weights (V, 4) float32)``.
    """
    w = np.asarray(weights, np.float64)
    if w.shape[1] < 4:
        w = np.hstack([w, np.zeros((len(w), 4 - w.shape[1]))])
    order = np.argsort(-w, axis=1, kind="stable")[:, :4]
    w4 = np.take_along_axis(w, order, axis=1)
    total = w4.sum(1, keepdims=True)
    if (total <= 0).any():
        raise RigError("Some vertices have no skinning weight at all; every row needs a positive weight.")
    w4 = np.round(w4 / total, 6).astype(np.float32)
    w4[:, 0] = np.float32(1.0) - w4[:, 1:].sum(1, dtype=np.float32)
    j4 = order.astype(np.int64)
    j4[w4 == 0] = 0
    return j4, w4


def _bend_axis(direction: np.ndarray) -> np.ndarray:
    """A unit axis perpendicular to a bone: the cross product with the world axis least aligned with it."""
    candidates = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # ties prefer z, then x
    e = candidates[int(np.argmin(np.abs(candidates @ direction)))]
    axis = np.cross(direction, e)
    return axis / np.linalg.norm(axis)


def preview_rotations(joints: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """Key times and per-joint quaternion tracks ``[x, y, z, w]`` of the looping preview sway.

    Every non-root joint with children sways ±`PREVIEW_DEGREES` about an axis perpendicular to its
    bone, phase-shifted by depth; when no such joint exists, the non-root leaves sway instead.

    Returns:
        ``(times (K,) float32, {joint: (K, 4) float32})``; empty tracks for a single joint.
    """
    J = len(parents)
    kids: list[list[int]] = [[] for _ in range(J)]
    for c, p in enumerate(parents):
        if p >= 0:
            kids[p].append(c)
    depth = np.zeros(J, np.int64)
    for j in range(J):
        k = j
        while parents[k] >= 0:
            depth[j] += 1
            k = parents[k]
    movers = [j for j in range(J) if parents[j] >= 0 and kids[j]] or [j for j in range(J) if parents[j] >= 0]
    times = np.linspace(0.0, PREVIEW_SECONDS, PREVIEW_KEYS).astype(np.float32)
    tracks: dict[int, np.ndarray] = {}
    for j in movers:
        d = joints[kids[j]].mean(0) - joints[j] if kids[j] else joints[j] - joints[parents[j]]
        if np.linalg.norm(d) < 1e-9:
            d = joints[j] - joints[parents[j]]
        d = d / np.linalg.norm(d) if np.linalg.norm(d) >= 1e-9 else np.array([0.0, 1.0, 0.0])
        axis = _bend_axis(d)
        theta = np.radians(PREVIEW_DEGREES) * np.sin(2 * np.pi * times / PREVIEW_SECONDS + PREVIEW_PHASE * depth[j])
        q = np.concatenate([axis[None] * np.sin(theta / 2)[:, None], np.cos(theta / 2)[:, None]], 1)
        tracks[j] = (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)
    return times, tracks


class _Blob:
    """Accumulates 4-byte-aligned buffer views and their accessors."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[pygltflib.BufferView] = []
        self.accessors: list[pygltflib.Accessor] = []

    def add(self, array: np.ndarray, ctype: int, atype: str, *, target: int | None = None, bounds: bool = False) -> int:
        raw = np.ascontiguousarray(array).tobytes()
        self.data.extend(b"\0" * (-len(self.data) % 4))
        self.views.append(pygltflib.BufferView(buffer=0, byteOffset=len(self.data), byteLength=len(raw), target=target))
        self.data.extend(raw)
        flat = array.reshape(len(array), -1)
        acc = pygltflib.Accessor(bufferView=len(self.views) - 1, componentType=ctype, count=len(array), type=atype)
        if bounds:
            acc.min = [_num(x) for x in flat.min(0)]
            acc.max = [_num(x) for x in flat.max(0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _num(x) -> float | int:
    return int(x) if np.issubdtype(type(x), np.integer) else float(x)


def _vertex_normals(mesh: trimesh.Trimesh, count: int) -> np.ndarray:
    n = np.asarray(mesh.vertex_normals, np.float64)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    ok = np.isfinite(length[:, 0]) & (length[:, 0] > 1e-12)
    n = np.where(ok[:, None], n / np.where(ok[:, None], length, 1.0), [0.0, 1.0, 0.0])  # unused vertices: +y
    return n.astype(np.float32).reshape(count, 3)


def export_glb(rig: Rig, path: str | os.PathLike, *, animation: bool = True) -> str:
    """Write a rig as a skinned binary glTF.

    Args:
        rig: a `viprig.Rig`.
        path: output ``.glb`` path (folders are created).
        animation: add the looping preview animation (`preview_rotations`; none for one joint).

    Returns:
        The path written, as a string. The same rig always gives the same bytes.
    """
    norm = normalization_of(rig.mesh)
    skel = rig.skeleton
    verts = norm.to_user(rig.mesh.vertices).astype(np.float32)
    joints = norm.to_user(skel.joints).astype(np.float32).astype(np.float64)
    faces = np.asarray(rig.mesh.faces, np.int64)
    V, J = len(verts), skel.num_joints
    j4, w4 = top4_influences(rig.weights)

    blob = _Blob()
    pos = blob.add(verts, FLOAT, VEC3, target=ARRAY_BUFFER, bounds=True)
    nrm = blob.add(_vertex_normals(rig.mesh, V), FLOAT, VEC3, target=ARRAY_BUFFER)
    jdtype, jctype = (np.uint8, UNSIGNED_BYTE) if J <= 256 else (np.uint16, UNSIGNED_SHORT)
    jnt = blob.add(j4.astype(jdtype), jctype, VEC4, target=ARRAY_BUFFER)
    wgt = blob.add(w4, FLOAT, VEC4, target=ARRAY_BUFFER)
    # 65535 is the primitive-restart value, invalid as a ushort index.
    idtype, ictype = (np.uint16, UNSIGNED_SHORT) if V < 65535 else (np.uint32, UNSIGNED_INT)
    idx = blob.add(faces.reshape(-1).astype(idtype), ictype, SCALAR, target=ELEMENT_ARRAY_BUFFER, bounds=True)
    ibm = np.tile(np.eye(4, dtype=np.float32), (J, 1, 1))
    ibm[:, :3, 3] = -joints  # the joints' bind transforms are pure translations
    ibm_acc = blob.add(ibm.transpose(0, 2, 1).reshape(J, 16), FLOAT, "MAT4")  # glTF stores column-major

    kids = skel.children()
    nodes = [pygltflib.Node(name="mesh", mesh=0, skin=0)]
    for j in range(J):
        p = skel.parents[j]
        t = joints[j] - (joints[p] if p >= 0 else 0.0)
        node = pygltflib.Node(name=skel.names[j], translation=[float(x) for x in t])
        if kids[j]:
            node.children = [1 + c for c in kids[j]]
        nodes.append(node)

    animations = []
    if animation and J > 1:
        times, tracks = preview_rotations(joints, skel.parents)
        t_acc = blob.add(times, FLOAT, SCALAR, bounds=True)
        samplers, channels = [], []
        for j, q in tracks.items():
            samplers.append(
                pygltflib.AnimationSampler(input=t_acc, output=blob.add(q, FLOAT, VEC4), interpolation=ANIM_LINEAR)
            )
            target = pygltflib.AnimationChannelTarget(node=1 + j, path="rotation")
            channels.append(pygltflib.AnimationChannel(sampler=len(samplers) - 1, target=target))
        animations.append(pygltflib.Animation(name="preview", samplers=samplers, channels=channels))

    primitive = pygltflib.Primitive(
        attributes=pygltflib.Attributes(POSITION=pos, NORMAL=nrm, JOINTS_0=jnt, WEIGHTS_0=wgt),
        indices=idx,
        material=0,
        mode=TRIANGLES,
    )
    # Metallic 0: the glTF default (1) renders near-black in viewers without an environment map.
    material = pygltflib.Material(
        name="skin",
        doubleSided=True,
        pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
            baseColorFactor=[0.8, 0.8, 0.8, 1.0], metallicFactor=0.0, roughnessFactor=0.8
        ),
    )
    gltf = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0", generator=GENERATOR),
        scene=0,
        scenes=[pygltflib.Scene(nodes=[0, 1 + skel.root])],
        nodes=nodes,
        meshes=[pygltflib.Mesh(name="mesh", primitives=[primitive])],
        materials=[material],
        skins=[
            pygltflib.Skin(
                name="skeleton", joints=list(range(1, J + 1)), inverseBindMatrices=ibm_acc, skeleton=1 + skel.root
            )
        ],
        animations=animations,
        accessors=blob.accessors,
        bufferViews=blob.views,
        buffers=[pygltflib.Buffer(byteLength=len(blob.data))],
    )
    blob.data.extend(b"\0" * (-len(blob.data) % 4))  # the GLB binary chunk length must be a multiple of 4
    gltf.buffers[0].byteLength = len(blob.data)
    gltf.set_binary_blob(bytes(blob.data))
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(b"".join(gltf.save_to_bytes()))
    return str(out)
