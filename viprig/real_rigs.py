"""Artist rigs of ``../shared/real-rigs-train/`` as training samples and benchmark cases, with augmentations.

Each model is one ``.npz`` (vertices, faces, joints, parents, joint_names, weights; bind pose, Y up, file
units) listed in ``manifest.json`` with its ``kind``, ``split`` (train / val), ``rigid`` flag and licence.
Loading puts a model in the model frame exactly as `viprig.load_rig` does for a glTF rig (AABB centre to the
origin, longest side to 2, joints by the same `Normalization`; weight rows cleaned by
`viprig.rig_io.finish_weights`) and renumbers the joints depth-first, parents before children, as SynthRig
skeletons are stored. Control joints were pruned by the converter.

``../shared/real-rigs/`` is the public test set: this loader refuses any path inside it, and any manifest
whose entries carry no train/val ``split`` (the test set's manifest has none).

Augmentations (each seeded, each returns a new `RealRig` re-normalized to the model frame, weights carried
exactly): `rotate_up` (about +Y), `stretch` (per-axis scale; a uniform scale alone is undone by the
re-normalization), `pose_jitter` (small joint rotations, mesh deformed by linear blend skinning with the rig's
own weights) and `decimate` (vertex clustering that keeps a subset of the original vertices with their weights).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import trimesh

from .errors import RigError
from .mesh import cluster_vertices, prepare_mesh
from .rig_io import finish_weights
from .skeleton import Skeleton

SHARED = Path(__file__).resolve().parents[2] / "shared"
REAL_TRAIN = SHARED / "real-rigs-train"
PUBLIC_TEST = SHARED / "real-rigs"
KINDS = ("humanoid", "quadruped", "creature", "fish", "robot")
SPLITS = ("train", "val")


@dataclass(eq=False)
class RealRig:
    """One artist rig in the model frame.

    ``mesh`` carries ``metadata["normalization"]`` (file units → model frame) like `viprig.load_rig`'s meshes;
    ``weights`` is (V, J) float32 with rows summing to 1, columns in ``skeleton``'s (depth-first) joint order.
    """

    name: str
    kind: str
    split: str
    rigid: bool
    licence: str
    mesh: trimesh.Trimesh
    skeleton: Skeleton
    weights: np.ndarray
    index: int = 0  # position in the manifest: a stable id for the model

    def sample(self):
        """This rig as a `viprig.synth.dataset.SynthSample`, the type the training jobs read.

        One valid rig (variant 0) and one weight style (style 0); ``family`` is the manifest's kind and
        ``character`` the manifest index (not a SynthRig seed: never pass it to ``split_of_seed``). The
        weights are stored exactly, as the top-k influences with k the largest influence count of any vertex.
        ``rigid_mask`` is all True for a model flagged rigid, else all False (SynthRig marks accessories).
        """
        from .synth.dataset import SynthSample

        w = self.weights
        k = max(1, int((w > 0).sum(1).max()))
        idx = np.argsort(-w, axis=1, kind="stable")[:, :k]
        val = np.take_along_axis(w, idx, 1).astype(np.float32)
        verts = np.asarray(self.mesh.vertices, np.float32)
        return SynthSample(
            vertices=verts,
            faces=np.asarray(self.mesh.faces, np.int32),
            normals=np.asarray(self.mesh.vertex_normals, np.float32),
            skeleton=self.skeleton,
            family=self.kind,
            character=self.index,
            variant=0,
            style=0,
            variant_name="artist",
            rigid_mask=np.full(len(verts), self.rigid),
            weight_index=idx.astype(np.int64),
            weight_value=val / val.sum(1, keepdims=True),
        )


def _refuse_public_test(path: Path) -> None:
    """Raise when ``path`` lies inside the public test set (never train or tune on it)."""
    p = Path(os.path.abspath(path)).resolve()
    test = PUBLIC_TEST.resolve()
    if p == test or test in p.parents:
        raise RigError(f"'{path}' is in the public test set {PUBLIC_TEST}; the real-rig loader never reads it.")


def read_manifest(root: str | os.PathLike = REAL_TRAIN) -> list[dict]:
    """The manifest entries of a real-rigs-train folder.

    Raises:
        RigError: for the public test set, a folder without ``manifest.json``, or entries without a
            train/val ``split`` (the sign of a set that is not for training).
    """
    root = Path(root)
    _refuse_public_test(root)
    path = root / "manifest.json"
    if not path.is_file():
        raise RigError(f"No manifest.json in '{root}'.")
    entries = json.loads(path.read_text())
    bad = [e.get("name", "?") for e in entries if e.get("split") not in SPLITS]
    if bad:
        raise RigError(f"'{path}' has entries without a train/val split ({', '.join(bad[:3])}…); not a training set.")
    return entries


def load_real_rig(path: str | os.PathLike, entry: dict | None = None, *, index: int = 0) -> RealRig:
    """Load one ``.npz`` rig into the model frame.

    Args:
        path: the model's ``.npz`` file.
        entry: its manifest entry (kind, split, rigid, licence); without it these come from the file's
            ``source`` JSON where present.
        index: the model's manifest position (kept as ``RealRig.index``).

    Returns:
        A `RealRig` normalized as `viprig.load_rig` normalizes a glTF rig, joints in depth-first order.

    Raises:
        RigError: a path inside the public test set, a missing file, or an invalid rig.
    """
    path = Path(path)
    _refuse_public_test(path)
    if not path.is_file():
        raise RigError(f"No rig file at '{path}'.")
    with np.load(path, allow_pickle=False) as z:
        verts = np.asarray(z["vertices"], np.float64)
        faces = np.asarray(z["faces"], np.int64)
        joints = np.asarray(z["joints"], np.float64)
        parents = np.asarray(z["parents"], np.int64)
        names = [str(n) for n in z["joint_names"]]
        raw_w = np.asarray(z["weights"], np.float64)
        source = json.loads(str(z["source"])) if "source" in z.files else {}
    info = {**source, **(entry or {})}
    weights, _ = finish_weights(raw_w, verts, joints)
    mesh = prepare_mesh(trimesh.Trimesh(verts, faces, process=False, validate=False), source=str(path))
    norm = mesh.metadata["normalization"]
    skeleton = Skeleton(norm.to_model(joints), parents, names)
    order = skeleton.depth_first_order()
    return RealRig(
        name=str(info.get("name", path.stem)),
        kind=str(info.get("kind", "unknown")),
        split=str(info.get("split", "unknown")),
        rigid=bool(info.get("rigid", False)),
        licence=str(info.get("licence", info.get("license", "unknown"))),
        mesh=mesh,
        skeleton=skeleton.reindexed(order),
        weights=np.ascontiguousarray(weights[:, order]),
        index=index,
    )


def load_real_rigs(
    root: str | os.PathLike = REAL_TRAIN,
    split: str | None = "train",
    *,
    kinds: tuple[str, ...] | None = None,
    rigid: bool | None = None,
    limit: int | None = None,
) -> list[RealRig]:
    """Every model of one split of a real-rigs-train folder, in manifest order.

    Args:
        root: the folder holding ``manifest.json`` and ``data/``.
        split: ``"train"``, ``"val"`` or None for both.
        kinds: keep only these kinds (default: all).
        rigid: True / False keeps only rigid / blended models; None keeps both.
        limit: at most this many models (after filtering).

    Returns:
        The `RealRig` list.
    """
    root = Path(root)
    if split is not None and split not in SPLITS:
        raise RigError(f"split must be one of {SPLITS} or None; got {split!r}.")
    out = []
    for i, e in enumerate(read_manifest(root)):
        if (split is not None and e["split"] != split) or (kinds is not None and e["kind"] not in kinds):
            continue
        if rigid is not None and bool(e.get("rigid")) != rigid:
            continue
        out.append(load_real_rig(root / e["file"], e, index=i))
        if limit is not None and len(out) >= limit:
            break
    return out


def _rebuilt(rig: RealRig, vertices: np.ndarray, joints: np.ndarray, faces=None, weights=None) -> RealRig:
    """``rig`` with new geometry (in its model frame), re-normalized to the model frame.

    The new mesh's ``metadata["normalization"]`` maps the previous model frame to the new one (an augmented
    rig has no file to map back to), and ``metadata["augmented"]`` is True.
    """
    faces = rig.mesh.faces if faces is None else faces
    source = rig.mesh.metadata.get("source", "<memory>")
    mesh = prepare_mesh(trimesh.Trimesh(vertices, faces, process=False, validate=False), source=source)
    mesh.metadata["augmented"] = True
    norm = mesh.metadata["normalization"]
    skeleton = Skeleton(norm.to_model(joints), rig.skeleton.parents.copy(), list(rig.skeleton.names))
    return replace(rig, mesh=mesh, skeleton=skeleton, weights=rig.weights if weights is None else weights)


def rotate_up(rig: RealRig, seed: int, *, max_degrees: float = 180.0) -> RealRig:
    """Rotate the character about the up axis (+Y) by an angle drawn uniformly in ±``max_degrees``.

    Returns:
        A new `RealRig`, re-normalized (the AABB changes with the rotation); weights unchanged.
    """
    a = np.deg2rad(np.random.default_rng([seed, 101]).uniform(-max_degrees, max_degrees))
    c, s = np.cos(a), np.sin(a)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return _rebuilt(rig, np.asarray(rig.mesh.vertices, np.float64) @ R.T, rig.skeleton.joints.astype(np.float64) @ R.T)


def stretch(rig: RealRig, seed: int, *, max_ratio: float = 0.1) -> RealRig:
    """Scale each axis by a factor drawn in [1 − ``max_ratio``, 1 + ``max_ratio``], then re-normalize.

    A uniform scale is undone by the re-normalization, so only the proportions change.

    Returns:
        A new `RealRig`; weights unchanged.
    """
    f = np.random.default_rng([seed, 102]).uniform(1.0 - max_ratio, 1.0 + max_ratio, size=3)
    return _rebuilt(rig, np.asarray(rig.mesh.vertices, np.float64) * f, rig.skeleton.joints.astype(np.float64) * f)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix about a unit axis."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def pose_jitter(rig: RealRig, seed: int, *, max_degrees: float = 5.0) -> RealRig:
    """Rotate every non-root joint's subtree about that joint by a small random rotation; skin the mesh by LBS.

    Joint j's transform is ``G_j = G_parent · T(p_j) R_j T(−p_j)`` (rest positions p); in the glTF convention the
    weight of joint j is the influence of G_j, so a vertex moves by ``Σ_j w_vj G_j``. Joint j moves with its
    parent's transform. Angles are uniform in ±``max_degrees`` about uniformly random axes.

    Returns:
        A new `RealRig` in the jittered pose, re-normalized; weights unchanged (they stay the artist's).
    """
    rng = np.random.default_rng([seed, 103])
    sk = rig.skeleton
    J = sk.num_joints
    p = sk.joints.astype(np.float64)
    axes = rng.normal(size=(J, 3))
    axes /= np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-12)
    angles = np.deg2rad(rng.uniform(-max_degrees, max_degrees, size=J))
    A = np.zeros((J, 3, 3))
    t = np.zeros((J, 3))
    new_p = p.copy()
    for j in sk.depth_first_order():  # parents first
        par = sk.parents[j]
        Ap, tp = (A[par], t[par]) if par >= 0 else (np.eye(3), np.zeros(3))
        R = _rotation(axes[j], angles[j]) if par >= 0 else np.eye(3)
        new_p[j] = Ap @ p[j] + tp
        A[j] = Ap @ R  # G_p ∘ (x ↦ R(x − p_j) + p_j)
        t[j] = Ap @ (p[j] - R @ p[j]) + tp
    w = rig.weights.astype(np.float64)
    V = np.asarray(rig.mesh.vertices, np.float64)
    M = (w @ A.reshape(J, 9)).reshape(-1, 3, 3)  # blended linear parts, one per vertex
    return _rebuilt(rig, np.einsum("vab,vb->va", M, V) + w @ t, new_p)


def decimate(rig: RealRig, seed: int, *, keep: float = 0.5) -> RealRig:
    """Vertex-clustering decimation that keeps a subset of the original vertices (and so their exact weights).

    Vertices are binned on a grid (randomly offset by ``seed``) whose cell size is chosen so that about
    ``keep`` of the vertices survive; each cell keeps the vertex nearest its vertices' mean, faces are
    remapped, and faces that collapse or repeat are dropped. Thin parts may lose faces, as any decimation does.

    Returns:
        A new `RealRig` (same rig when the mesh is too small to decimate: fewer than 200 vertices).
    """
    V = np.asarray(rig.mesh.vertices, np.float64)
    F = np.asarray(rig.mesh.faces, np.int64)
    if len(V) < 200 or keep >= 1.0:
        return rig
    offset = np.random.default_rng([seed, 104]).uniform(0.0, 1.0, size=3)
    kept, _, Fnew = cluster_vertices(V, F, max(int(keep * len(V)), 50), offset=offset)
    if len(Fnew) == 0:
        return rig
    return _rebuilt(rig, V[kept], rig.skeleton.joints.astype(np.float64), faces=Fnew, weights=rig.weights[kept])


def augment(rig: RealRig, seed: int, *, up: float = 180.0, ratio: float = 0.1, degrees: float = 5.0,
            keep: float | None = None) -> RealRig:  # fmt: skip
    """The augmentations in a fixed order (decimate, pose jitter, stretch, rotate about +Y), all from ``seed``.

    Args:
        rig: the rig to augment.
        seed: one seed for every step (each step draws its own stream from it).
        up: `rotate_up` range in degrees (0 turns it off).
        ratio: `stretch` range (0 turns it off).
        degrees: `pose_jitter` range in degrees (0 turns it off).
        keep: `decimate` vertex share, or None for no decimation.

    Returns:
        A new `RealRig`.
    """
    if keep is not None:
        rig = decimate(rig, seed, keep=keep)
    if degrees > 0:
        rig = pose_jitter(rig, seed, max_degrees=degrees)
    if ratio > 0:
        rig = stretch(rig, seed, max_ratio=ratio)
    if up > 0:
        rig = rotate_up(rig, seed, max_degrees=up)
    return rig
