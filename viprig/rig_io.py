"""Reading rigs (skinned glTF, RigNet ``rig.txt`` + ``.obj``) into a `Rig`, and writing RigNet files.

Conventions shared by every reader:

* the mesh keeps the file's vertices and their order (no welding), normalized to [-1, 1] like
  `viprig.load_mesh`, and the joints are mapped by the same `Normalization`;
* weight rows are renormalized to sum to 1; a vertex with no influence at all gets weight 1 on the
  joint nearest to it (Euclidean distance in bind pose), so that every row is a valid distribution;
* the skeleton is one tree: glTF files whose skin joints form several trees get the nearest common
  ancestor node of those trees (e.g. the armature) as an added, zero-weight root joint.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from .errors import RigError
from .gltf_read import RawRig, read_skinned_gltf
from .mesh import prepare_mesh
from .rig import Rig
from .skeleton import MAX_JOINTS, Skeleton

RIG_EXTENSIONS = (".glb", ".gltf")  # the formats that can carry a skin

# A zero-weight leaf joint farther than this fraction of the bbox diagonal from the surface is a
# control joint (IK or pole target) rather than part of the deforming skeleton.
CONTROL_JOINT_DISTANCE = 0.015
# Our own exports carry no control joints; their zero-weight leaves are real (predicted) joints.
OWN_GENERATOR = "ViP-Rig"


def load_rig(
    path: str | os.PathLike,
    *,
    mesh: str | os.PathLike | None = None,
    normalize: bool = True,
    drop_control_joints: bool = True,
) -> Rig:
    """Load a rigged model: a skinned ``.glb``/``.gltf``, or a RigNet ``rig.txt`` with its ``.obj``.

    Args:
        path: a skinned glTF file, a RigNet rig file (``.txt``), or an ``.obj`` with a rig file beside it.
        mesh: for a rig file, the ``.obj`` it skins; by default it is looked up beside the rig file
            (``x_rig.txt`` → ``x.obj``, or the only ``.obj`` in that folder).
        normalize: map the mesh AABB to the [-1, 1] cube (as `viprig.load_mesh` does); joints follow.
        drop_control_joints: remove zero-weight control joints of glTF rigs: leaves lying off the
            surface (IK and pole targets) and zero-weight trees beside the main skeleton.

    Returns:
        A `Rig` whose ``mesh.metadata`` holds ``normalization``, ``source`` and ``rig_notes``.

    Raises:
        RigError: missing, corrupt or truncated files, a file without a skin, or an invalid rig.
    """
    path = Path(path)
    if not path.is_file():
        raise RigError(f"No rig file at '{path}'. Check the path.")
    ext = path.suffix.lower()
    if ext in (".glb", ".gltf"):
        return _load_gltf_rig(path, normalize=normalize, drop_control_joints=drop_control_joints)
    if ext in (".txt", ".obj"):
        from .rignet import find_rignet_pair, read_rignet

        rig_txt, obj = find_rignet_pair(path, mesh)
        verts, faces, joints, parents, names, weights, notes = read_rignet(rig_txt, obj)
        return _finish(verts, faces, joints, parents, names, weights, notes, str(rig_txt), normalize)
    raise RigError(f"Unsupported rig format '{ext}'. Use a skinned .glb/.gltf, or a RigNet rig.txt with its .obj.")


def try_load_rig(path: str | os.PathLike) -> Rig | None:
    """The rig stored in a glTF file, or None when the file has no skin (a plain mesh) or no rig can be read."""
    path = Path(path)
    if path.suffix.lower() not in RIG_EXTENSIONS:
        return None
    try:
        return load_rig(path)
    except RigError:
        return None


def _load_gltf_rig(path: Path, *, normalize: bool, drop_control_joints: bool) -> Rig:
    raw = read_skinned_gltf(path)
    notes = list(raw.notes)
    keep = np.ones(len(raw.names), bool)
    if drop_control_joints and not raw.generator.startswith(OWN_GENERATOR):
        keep = control_joint_mask(raw.joints, raw.parents, raw.weights, raw.vertices, raw.faces)
        if not keep.all():
            dropped = [raw.names[i] for i in np.flatnonzero(~keep)]
            notes.append(f"dropped {len(dropped)} zero-weight control joints: {', '.join(dropped)}")
    joints, parents, names, weights = _subset(raw, keep)
    roots = np.flatnonzero(parents < 0)
    if len(roots) > 1:
        joints, parents, names, weights, note = _add_root(
            raw, [raw.node_ids[i] for i in np.flatnonzero(keep)], joints, parents, names, weights
        )
        notes.append(note)
    return _finish(raw.vertices, raw.faces, joints, parents, names, weights, notes, str(path), normalize)


def _subset(raw: RawRig, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    """Keep the joints in ``keep``; a removed joint's children move to its nearest kept ancestor."""
    new_index = np.cumsum(keep) - 1
    parents = []
    for j in np.flatnonzero(keep):
        p = raw.parents[j]
        while p >= 0 and not keep[p]:
            p = raw.parents[p]
        parents.append(int(new_index[p]) if p >= 0 else -1)
    names = [raw.names[j] for j in np.flatnonzero(keep)]
    return raw.joints[keep], np.asarray(parents, np.int64), names, raw.weights[:, keep]


def _add_root(
    raw: RawRig, kept_nodes: list[int], joints: np.ndarray, parents: np.ndarray, names: list[str], weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray, str]:
    """Join several joint trees under their nearest common ancestor node (or a new root at their mean)."""
    roots = np.flatnonzero(parents < 0)
    chains = []
    for r in roots:
        chain, a = [], raw.node_parent[kept_nodes[r]]
        while a >= 0:
            chain.append(a)
            a = raw.node_parent[a]
        chains.append(chain)
    common = [a for a in chains[0] if all(a in c for c in chains[1:])]
    if common and common[0] in raw.ancestor_bind:
        pos = raw.ancestor_bind[common[0]][:3, 3]
        name = raw.node_names[common[0]]
        note = f"added common ancestor node '{name}' as root of {len(roots)} joint trees"
    else:
        # No shared ancestor node: a neutral root between the trees keeps every chain as authored.
        pos = joints[roots].mean(0)
        name = "root"
        note = f"added a root joint at the mean of {len(roots)} separate joint trees"
    while name in names:
        name += "_root"
    parents = parents.copy()
    parents[roots] = len(names)
    parents = np.append(parents, -1)
    joints = np.vstack([joints, pos[None]])
    weights = np.hstack([weights, np.zeros((len(weights), 1))])
    return joints, parents, [*names, name], weights, note


def control_joint_mask(
    joints: np.ndarray, parents: np.ndarray, weights: np.ndarray, vertices: np.ndarray, faces: np.ndarray
) -> np.ndarray:
    """Joints to keep after dropping zero-weight control joints.

    Dropped are (1) whole trees without any weight beside a weighted tree (IK controls parented
    outside the armature) and (2), repeatedly, zero-weight leaves farther than
    `CONTROL_JOINT_DISTANCE` × bbox diagonal from the surface (pole and IK targets). Zero-weight
    joints with children (roots, hips) and zero-weight leaves on the surface (tips) are kept.

    Returns:
        (J,) bool mask of joints to keep.
    """
    J = len(parents)
    keep = np.ones(J, bool)
    colw = np.abs(weights).sum(0)
    children: list[list[int]] = [[] for _ in range(J)]
    for c, p in enumerate(parents):
        if p >= 0:
            children[p].append(c)

    def subtree(j: int) -> list[int]:
        out, stack = [], [j]
        while stack:
            k = stack.pop()
            out.append(k)
            stack.extend(children[k])
        return out

    roots = np.flatnonzero(parents < 0)
    if len(roots) > 1:
        mass = {r: colw[subtree(r)].sum() for r in roots}
        if any(m > 0 for m in mass.values()):
            for r in roots:
                if mass[r] <= 0:
                    keep[subtree(r)] = False
    diag = float(np.linalg.norm(vertices.max(0) - vertices.min(0)))
    zero = np.flatnonzero((colw <= 0) & keep)
    if len(zero) == 0 or diag <= 0:
        return keep
    dist = dict(zip(zero.tolist(), point_mesh_distance(joints[zero], vertices, faces) / diag))
    changed = True
    while changed:
        changed = False
        for j in zero:
            if keep[j] and dist[j] > CONTROL_JOINT_DISTANCE and not any(keep[c] for c in children[j]):
                if keep.sum() > 1:
                    keep[j] = False
                    changed = True
    return keep


def point_mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance from each point to the nearest triangle (few points, any mesh size)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    ab, ac = b - a, c - a
    out = np.empty(len(points))
    for i, p in enumerate(np.asarray(points, np.float64)):
        out[i] = np.sqrt(_point_triangle_sq(p, a, b, c, ab, ac).min()) if len(faces) else np.inf
    return out


def _point_triangle_sq(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, ab: np.ndarray, ac: np.ndarray
) -> np.ndarray:
    """Squared distance from p to every triangle (a, b, c), by the closest-point region tests."""
    ap = p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp, cp = p - b, p - c
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        closest = a + ab * v[:, None] + ac * w[:, None]  # interior
        # Edge regions.
        t_ab = np.clip(np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0), 0, 1)
        t_ac = np.clip(np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0), 0, 1)
        t_bc = np.clip(np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0), 0, 1)
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    on_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    closest = np.where(on_bc[:, None], b + (c - b) * t_bc[:, None], closest)
    closest = np.where(on_ac[:, None], a + ac * t_ac[:, None], closest)
    closest = np.where(on_ab[:, None], a + ab * t_ab[:, None], closest)
    # Vertex regions take precedence over edges.
    closest = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, closest)
    closest = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, closest)
    closest = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, closest)
    return ((closest - p) ** 2).sum(1)


def finish_weights(weights: np.ndarray, vertices: np.ndarray, joints: np.ndarray) -> tuple[np.ndarray, int]:
    """Clip negatives, give unweighted vertices to their nearest joint, renormalize rows.

    Returns:
        ``(weights float32 (V, J), number of vertices that had no influence)``.
    """
    w = np.clip(np.nan_to_num(np.asarray(weights, np.float64), nan=0.0, posinf=0.0), 0.0, None)
    total = w.sum(1)
    empty = np.flatnonzero(total <= 1e-12)
    if len(empty):
        d = ((vertices[empty, None, :] - joints[None, :, :]) ** 2).sum(-1)
        w[empty] = 0.0
        w[empty, d.argmin(1)] = 1.0
        total = w.sum(1)
    return (w / total[:, None]).astype(np.float32), len(empty)


def _finish(
    vertices: np.ndarray,
    faces: np.ndarray,
    joints: np.ndarray,
    parents: np.ndarray,
    names: list[str],
    weights: np.ndarray,
    notes: list[str],
    source: str,
    normalize: bool,
) -> Rig:
    """Shared tail of every reader: weights, normalization, validation into a `Rig`."""
    vertices = np.asarray(vertices, np.float64)
    joints = np.asarray(joints, np.float64)
    if len(names) > MAX_JOINTS:
        raise RigError(f"'{Path(source).name}' has {len(names)} joints; at most {MAX_JOINTS} are supported.")
    if not np.isfinite(joints).all():
        raise RigError(f"'{Path(source).name}' has non-finite joint positions; the file is corrupt.")
    w, n_empty = finish_weights(weights, vertices, joints)
    if n_empty:
        notes = [*notes, f"{n_empty} vertices without influences given to their nearest joint"]
    mesh = prepare_mesh(
        trimesh.Trimesh(vertices, faces, process=False, validate=False), normalize=normalize, source=source
    )
    norm = mesh.metadata["normalization"]
    skeleton = Skeleton(norm.to_model(joints), parents, names)
    mesh.metadata["rig_notes"] = list(notes)
    return Rig(mesh=mesh, skeleton=skeleton, weights=w)
