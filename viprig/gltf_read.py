"""Low-level reading of skinned glTF 2.0 files (``.glb`` / ``.gltf``) with pygltflib.

`read_skinned_gltf` returns the raw rig in the file's bind pose and world units: the bind-shape
vertices of every skinned mesh node (glTF ignores a skinned mesh node's own transform) and joint
positions from the inverse bind matrices, both placed in the scene by the rest-pose transform of
the root joint; the parent of each joint is its nearest skin-joint ancestor in the node hierarchy;
weights are as stored. Tree repair, pruning and normalization live in `rig_io`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pygltflib

from .errors import RigError
from .gltf_access import load_buffers, node_hierarchy, parse_container, primitive_geometry, read_accessor, scene_nodes


@dataclass
class RawRig:
    """A skinned glTF in bind pose and file units, before tree repair and normalization."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    joints: np.ndarray  # (J, 3) float64, bind-pose joint positions
    parents: np.ndarray  # (J,) int64, -1 for every joint without a skin-joint ancestor
    names: list[str]
    weights: np.ndarray  # (V, J) float64, as in the file (not renormalized)
    node_ids: list[int]  # glTF node of each joint
    generator: str = ""
    notes: list[str] = field(default_factory=list)
    # Bind-space 4x4 transform of every node that is an ancestor of a joint (for adding a root joint).
    ancestor_bind: dict[int, np.ndarray] = field(default_factory=dict)
    node_parent: list[int] = field(default_factory=list)
    node_names: list[str] = field(default_factory=list)


def read_skinned_gltf(path: str | Path) -> RawRig:
    """Read every skinned (and joint-parented rigid) mesh of a glTF file into one `RawRig`.

    Args:
        path: a ``.glb`` or ``.gltf`` file (external buffers are read from beside it).

    Returns:
        The raw rig in bind pose and file units.

    Raises:
        RigError: corrupt or truncated file, or a file with no skin.
    """
    path = Path(path)
    gltf, blob = parse_container(path)
    name = path.name
    buffers = load_buffers(gltf, blob, path)
    nodes = gltf.nodes or []
    if not nodes:
        raise RigError(f"'{name}' has no nodes (an empty scene); nothing to load.")
    parent, world = node_hierarchy(gltf, name)
    in_scene = scene_nodes(gltf, parent)
    skinned = [i for i in in_scene if nodes[i].mesh is not None and nodes[i].skin is not None]
    if not skinned or not gltf.skins:
        raise RigError(
            f"'{name}' has no skin (no skinned mesh with joints and weights), so it is not a rig. "
            "Load it as a plain mesh with viprig.load_mesh() and generate a skeleton for it."
        )
    joint_of, bind_arr, skin_ibm = _collect_joints(gltf, buffers, skinned, name)
    parts = _Parts(len(bind_arr))
    for ni in skinned:
        _add_skinned_node(parts, gltf, buffers, ni, joint_of, bind_arr, skin_ibm, name)
    # Rigid meshes under a joint node move with that joint: weight 1, carried from rest into bind pose.
    n_rigid = 0
    for ni in in_scene:
        if nodes[ni].mesh is None or nodes[ni].skin is not None:
            continue
        a = parent[ni]
        while a >= 0 and a not in joint_of:
            a = parent[a]
        if a < 0:
            parts.notes.append(f"ignored mesh node '{nodes[ni].name or ni}' (neither skinned nor under a joint)")
            continue
        m = bind_arr[joint_of[a]] @ np.linalg.inv(world[a]) @ world[ni]
        for prim in _mesh(gltf, nodes[ni].mesh, name).primitives:
            geo = primitive_geometry(gltf, buffers, prim, name)
            if geo is not None:
                w = np.zeros((len(geo[0]), len(bind_arr)))
                w[:, joint_of[a]] = 1.0
                parts.add(geo[0] @ m[:3, :3].T + m[:3, 3], geo[1], w)
        n_rigid += 1
    notes = parts.notes
    if n_rigid:
        notes.append(f"{n_rigid} rigid parts (weight 1 to their parent joint)")
    if not parts.verts:
        raise RigError(f"'{name}': the skinned meshes have no triangles; rigging needs a surface mesh.")
    J = len(bind_arr)
    joint_nodes = sorted(joint_of, key=joint_of.get)
    parents = np.full(J, -1, np.int64)
    for node_id, j in joint_of.items():
        a = parent[node_id]
        while a >= 0 and a not in joint_of:
            a = parent[a]
        parents[j] = joint_of[a] if a >= 0 else -1
    # Bind-space transforms of the joints' non-joint ancestors, taken relative to the rest pose of the
    # joint below them (a root-adding repair needs a position for such an ancestor).
    ancestor_bind: dict[int, np.ndarray] = {}
    for node_id in joint_nodes:
        if parents[joint_of[node_id]] >= 0:
            continue
        rel = bind_arr[joint_of[node_id]] @ np.linalg.inv(world[node_id])
        a = parent[node_id]
        while a >= 0:
            ancestor_bind.setdefault(a, rel @ world[a])
            a = parent[a]
    # The bind pose is placed in the scene where the rest pose puts the main tree's root joint
    # (world = W_root @ IBM_root @ bind): this applies the file's axis and unit nodes (e.g. Z-up
    # corrections) that inverse bind matrices alone leave out.
    roots = np.flatnonzero(parents < 0)
    sizes = [int(np.sum(_descends_from(parents, r))) for r in roots]
    main = int(roots[int(np.argmax(sizes))])
    place = world[joint_nodes[main]] @ np.linalg.inv(bind_arr[main])
    vertices = np.concatenate(parts.verts) @ place[:3, :3].T + place[:3, 3]
    ancestor_bind = {a: place @ m for a, m in ancestor_bind.items()}
    node_names = [nd.name or f"node_{i}" for i, nd in enumerate(nodes)]
    return RawRig(
        vertices=vertices,
        faces=np.concatenate(parts.faces).astype(np.int64),
        joints=(place @ bind_arr)[:, :3, 3].copy(),
        parents=parents,
        names=[node_names[n] for n in joint_nodes],
        weights=np.concatenate(parts.rows),
        node_ids=joint_nodes,
        generator=str(getattr(gltf.asset, "generator", "") or ""),
        notes=sorted(set(notes), key=notes.index),
        ancestor_bind=ancestor_bind,
        node_parent=parent,
        node_names=node_names,
    )


class _Parts:
    """Mesh parts gathered in file order: vertices, triangles (offset into one list) and weight rows."""

    def __init__(self, num_joints: int) -> None:
        self.num_joints = num_joints
        self.verts: list[np.ndarray] = []
        self.faces: list[np.ndarray] = []
        self.rows: list[np.ndarray] = []
        self.notes: list[str] = []
        self.offset = 0

    def add(self, verts: np.ndarray, tris: np.ndarray, weights: np.ndarray) -> None:
        self.verts.append(verts)
        self.faces.append(tris + self.offset)
        self.rows.append(weights)
        self.offset += len(verts)


def _collect_joints(
    gltf: pygltflib.GLTF2, buffers: list[bytes], skinned: list[int], name: str
) -> tuple[dict[int, int], np.ndarray, dict[int, np.ndarray]]:
    """Union of the used skins' joints by node id (first-seen order) and their bind matrices.

    Returns:
        ``(joint index of each joint node, (J, 4, 4) bind matrices inv(IBM), {skin: (n, 4, 4) IBMs})``.
    """
    nodes = gltf.nodes
    joint_of: dict[int, int] = {}
    bind: list[np.ndarray] = []
    skin_ibm: dict[int, np.ndarray] = {}
    for ni in skinned:
        si = nodes[ni].skin
        if si in skin_ibm:
            continue
        if not 0 <= si < len(gltf.skins):
            raise RigError(f"'{name}': node {ni} uses missing skin {si}; the file is corrupt.")
        skin = gltf.skins[si]
        js = list(skin.joints or [])
        if not js or any(not 0 <= j < len(nodes) for j in js):
            raise RigError(f"'{name}': skin {si} has no joints or invalid joint nodes; the file is corrupt.")
        if skin.inverseBindMatrices is None:
            ibm = np.tile(np.eye(4), (len(js), 1, 1))  # the spec's default: identity
        else:
            ibm = read_accessor(gltf, buffers, skin.inverseBindMatrices, name).astype(np.float64)
            if ibm.shape != (len(js), 16):
                raise RigError(f"'{name}': skin {si} has {len(ibm)} inverse bind matrices for {len(js)} joints.")
            ibm = ibm.reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major in the file
        if not np.isfinite(ibm).all() or np.any(np.abs(np.linalg.det(ibm[:, :3, :3])) < 1e-12):
            raise RigError(f"'{name}': skin {si} has singular or non-finite inverse bind matrices; re-export the file.")
        skin_ibm[si] = ibm
        for j, m in zip(js, ibm):
            if j not in joint_of:
                joint_of[j] = len(bind)
                bind.append(np.linalg.inv(m))
    return joint_of, np.stack(bind), skin_ibm


def _add_skinned_node(
    parts: _Parts,
    gltf: pygltflib.GLTF2,
    buffers: list[bytes],
    ni: int,
    joint_of: dict[int, int],
    bind_arr: np.ndarray,
    skin_ibm: dict[int, np.ndarray],
    name: str,
) -> None:
    """Add the primitives of skinned mesh node ``ni`` with all their JOINTS_n/WEIGHTS_n sets."""
    si = gltf.nodes[ni].skin
    js = np.asarray([joint_of[j] for j in gltf.skins[si].joints])
    # Several skins over one skeleton normally share bind matrices; when they do not, carry each vertex
    # into the first skin's bind space through its own blend (exact for linear blend skinning).
    remap = bind_arr[js] @ skin_ibm[si]
    needs_remap = not np.allclose(remap, np.eye(4), atol=1e-6)
    for prim in _mesh(gltf, gltf.nodes[ni].mesh, name).primitives:
        geo = primitive_geometry(gltf, buffers, prim, name)
        if geo is None:
            continue
        pos, tris = geo
        w = np.zeros((len(pos), parts.num_joints))
        attrs = {k: v for k, v in vars(prim.attributes).items() if v is not None}
        k = 0
        while f"JOINTS_{k}" in attrs and f"WEIGHTS_{k}" in attrs:
            jj = read_accessor(gltf, buffers, attrs[f"JOINTS_{k}"], name).astype(np.int64)
            ww = read_accessor(gltf, buffers, attrs[f"WEIGHTS_{k}"], name).astype(np.float64)
            if jj.shape != ww.shape or len(jj) != len(pos) or jj.min() < 0 or jj.max() >= len(js):
                raise RigError(f"'{name}': JOINTS_{k}/WEIGHTS_{k} do not match the skin; the file is corrupt.")
            bad = ~np.isfinite(ww)
            if bad.any():
                parts.notes.append(f"{int(bad.sum())} non-finite weights set to 0")
                ww[bad] = 0.0
            np.add.at(w, (np.repeat(np.arange(len(pos)), jj.shape[1]), js[jj].ravel()), ww.ravel())
            k += 1
        if needs_remap:
            local = w[:, js]
            total = local.sum(1, keepdims=True)
            blend = np.einsum("vj,jab->vab", local / np.maximum(total, 1e-12), remap)
            blend[total[:, 0] <= 0] = np.eye(4)  # unweighted vertices stay where they are
            pos = np.einsum("vab,vb->va", blend[:, :3, :3], pos) + blend[:, :3, 3]
        parts.add(pos, tris, w)


def _mesh(gltf: pygltflib.GLTF2, index: int, name: str) -> pygltflib.Mesh:
    if not 0 <= index < len(gltf.meshes or []):
        raise RigError(f"'{name}': a node uses missing mesh {index}; the file is corrupt.")
    return gltf.meshes[index]


def _descends_from(parents: np.ndarray, root: int) -> np.ndarray:
    """(J,) bool: joints whose chain of parents reaches ``root`` (the root included)."""
    out = np.zeros(len(parents), bool)
    for j in range(len(parents)):
        k = j
        while k >= 0 and k != root:
            k = parents[k]
        out[j] = k == root
    return out
