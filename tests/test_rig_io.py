"""load_rig against the reference conversions in ../shared/real-rigs, RigNet round trips, bad files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pygltflib
import pytest
import trimesh
from scipy.spatial import cKDTree

from viprig.errors import RigError
from viprig.rig import Rig
from viprig.rig_io import control_joint_mask, load_rig, point_mesh_distance
from viprig.skeleton import Skeleton

REAL_RIGS = Path(__file__).resolve().parents[2] / "shared" / "real-rigs"

REFERENCES = sorted((REAL_RIGS / "data").glob("*.npz")) + sorted((REAL_RIGS / "data_repaired").glob("*.npz"))


def raw_file(name: str) -> Path:
    """The original file of a reference model (KayKit is a .gltf folder)."""
    glb = REAL_RIGS / "raw" / f"{name}.glb"
    if glb.is_file():
        return glb
    return next((REAL_RIGS / "raw" / name).glob("*.gltf"))


def match_reference_vertices(ours: np.ndarray, ref: np.ndarray, our_w: np.ndarray, ref_w: np.ndarray, tol: float):
    """Map each of our vertices to a reference vertex at its position (the reference welded them).

    Where the reference kept several vertices at one position (separate parts), the candidate with
    the closest weights is taken. Returns (assignment, distance to the nearest reference vertex).
    """
    tree = cKDTree(ref)
    dist, nearest = tree.query(ours)
    assign = nearest.copy()
    for v, cands in enumerate(tree.query_ball_point(ours, tol)):
        if len(cands) > 1:
            errs = np.abs(ref_w[cands] - our_w[v]).sum(1)
            assign[v] = cands[int(np.argmin(errs))]
    return assign, dist


@pytest.mark.skipif(not REFERENCES, reason="../shared/real-rigs is not present on this machine")
@pytest.mark.parametrize("ref_path", REFERENCES, ids=[p.stem for p in REFERENCES])
def test_matches_reference_conversion(ref_path: Path) -> None:
    ref = np.load(ref_path)
    meta = json.loads(str(ref["meta"]))
    rig = load_rig(raw_file(ref_path.stem))
    norm = rig.mesh.metadata["normalization"]
    verts = norm.to_user(rig.mesh.vertices).astype(np.float64)
    joints = norm.to_user(rig.skeleton.joints).astype(np.float64)
    ref_v = ref["vertices"].astype(np.float64)
    diag = float(np.linalg.norm(ref_v.max(0) - ref_v.min(0)))

    # Joints: same names (control joints pruned as the reference did), positions, parents by name.
    ref_names = [str(n) for n in ref["joint_names"]]
    names = rig.skeleton.names
    assert sorted(names) == sorted(ref_names)
    assert not set(meta["pruned_joints"]) & set(names)
    perm = [names.index(n) for n in ref_names]
    assert np.abs(joints[perm] - ref["joints"]).max() <= 1e-4 * diag
    ours_par = [names[p] if p >= 0 else None for p in rig.skeleton.parents[perm]]
    ref_par = [ref_names[p] if p >= 0 else None for p in ref["parents"]]
    assert ours_par == ref_par
    if meta["added_root"]:
        assert names[rig.skeleton.root] == meta["added_root"]

    # Vertices: the file's own (unwelded) list, lying on the reference's welded vertices.
    assert len(verts) == meta["n_verts_raw"]
    w = rig.weights[:, perm].astype(np.float64)
    ref_w = ref["weights"].astype(np.float64)
    assign, dist = match_reference_vertices(verts, ref_v, w, ref_w, 1e-6 * diag)
    assert dist.max() <= 1e-5 * diag
    # The reference averaged the weights of the vertices it welded: compare group means.
    sums = np.zeros_like(ref_w)
    np.add.at(sums, assign, w)
    count = np.bincount(assign, minlength=len(ref_w))
    hit = count > 0
    err = np.abs(sums[hit] / count[hit, None] - ref_w[hit])
    assert err.max() <= 1e-3
    assert err.sum(1).max() <= 2e-3
    np.testing.assert_allclose(rig.weights.sum(1), 1.0, atol=1e-5)


def _tiny_rig(tmp_path: Path) -> tuple[str, str]:
    """A two-bone strip as RigNet files, with a vertex that has no skin line."""
    obj = tmp_path / "strip.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 2 0\nv 1 2 0\nv 0 4 0\nv 1 4 0\nf 1 2 4 3\nf 3 4 6 5\n")
    txt = tmp_path / "strip_rig.txt"
    txt.write_text(
        "joints hip 0.5 0 0\njoints knee 0.5 2 0\njoints foot 0.5 4 0\nroot hip\n"
        "skin 0 hip 1.0\nskin 1 hip 0.5 knee 0.5\nskin 2 knee 2 hip 2\nskin 3 knee 1\nskin 4 foot 1\n"
        "hier hip knee\nhier knee foot\n"
    )
    return str(txt), str(obj)


def test_rignet_reader_conventions(tmp_path: Path) -> None:
    txt, obj = _tiny_rig(tmp_path)
    rig = load_rig(txt)  # strip.obj is found beside strip_rig.txt
    assert rig.skeleton.names == ["hip", "knee", "foot"]
    assert list(rig.skeleton.parents) == [-1, 0, 1]
    assert len(rig.mesh.vertices) == 6 and len(rig.mesh.faces) == 4  # quads fan-triangulated
    np.testing.assert_allclose(rig.weights[2], [0.5, 0.5, 0.0])  # rows renormalized
    np.testing.assert_allclose(rig.weights[5], [0.0, 0.0, 1.0])  # no skin line: nearest joint (foot)
    assert any("nearest joint" in n for n in rig.mesh.metadata["rig_notes"])
    assert np.abs(rig.mesh.vertices).max() == pytest.approx(1.0)
    raw = load_rig(obj, normalize=False)  # an .obj finds its rig file too
    np.testing.assert_allclose(raw.skeleton.joints[1], [0.5, 2.0, 0.0])
    other = tmp_path / "other"
    other.mkdir()
    (other / "rig.txt").write_text(Path(txt).read_text())
    assert load_rig(other / "rig.txt", mesh=obj).skeleton.num_joints == 3
    (other / "a.obj").write_text("v 0 0 0\n")
    (other / "b.obj").write_text("v 0 0 0\n")
    with pytest.raises(RigError, match="mesh="):
        load_rig(other / "rig.txt")


def test_rignet_round_trip(real_rigs_dir: Path, tmp_path: Path) -> None:
    rig = load_rig(real_rigs_dir / "raw" / "Fox_Khronos.glb")
    txt, obj = rig.save_rignet(tmp_path, name="fox")
    assert Path(txt).is_file() and Path(obj).is_file() and txt.endswith("fox_rig.txt")
    back = load_rig(txt)
    assert back.skeleton.names == rig.skeleton.names
    assert list(back.skeleton.parents) == list(rig.skeleton.parents)
    np.testing.assert_allclose(back.skeleton.joints, rig.skeleton.joints, atol=1e-4)
    np.testing.assert_allclose(back.mesh.vertices, rig.mesh.vertices, atol=1e-4)
    np.testing.assert_allclose(back.weights, rig.weights, atol=1e-4)
    # The files are in the user's units, not the model frame.
    norm = rig.mesh.metadata["normalization"]
    first = next(line for line in Path(obj).read_text().splitlines() if line.startswith("v "))
    np.testing.assert_allclose([float(x) for x in first.split()[1:]], norm.to_user(rig.mesh.vertices[:1])[0], rtol=1e-6)


def test_save_rignet_sanitizes_names(tmp_path: Path) -> None:
    mesh = trimesh.creation.box()
    mesh.metadata["normalization"] = None
    skel = Skeleton(np.array([[0, 0, 0], [0, 0.4, 0]]), np.array([-1, 0]), ["left arm", "left arm"])
    w = np.zeros((len(mesh.vertices), 2), np.float32)
    w[:, 0] = 1
    txt, _ = Rig(mesh, skel, w).save_rignet(tmp_path)
    back = load_rig(txt, normalize=False)
    assert back.skeleton.names == ["left_arm", "left_arm_1"]


@pytest.mark.parametrize(
    "content",
    [b"", b"glTF\x02\x00\x00\x00", b"not a gltf at all \x00\xff", b'{"asset": {"version": "2.0"}, "nodes": 5}'],
    ids=["empty", "header-only", "garbage", "bad-json-structure"],
)
def test_corrupt_files_raise(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.glb"
    path.write_bytes(content)
    with pytest.raises(RigError):
        load_rig(path)


def test_truncated_and_unskinned_files(real_rigs_dir: Path, tmp_path: Path) -> None:
    data = (real_rigs_dir / "raw" / "RiggedSimple.glb").read_bytes()
    cut = tmp_path / "cut.glb"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RigError, match="truncated"):
        load_rig(cut)
    box = tmp_path / "box.glb"
    trimesh.creation.box().export(box)
    with pytest.raises(RigError, match="no skin") as info:
        load_rig(box)
    assert "load_mesh" in str(info.value)
    draco = tmp_path / "draco.gltf"
    draco.write_text('{"asset": {"version": "2.0"}, "extensionsRequired": ["KHR_draco_mesh_compression"]}')
    with pytest.raises(RigError, match="without mesh compression"):
        load_rig(draco)
    with pytest.raises(RigError, match="No rig file"):
        load_rig(tmp_path / "missing.glb")
    bad_txt = tmp_path / "bad_rig.txt"
    bad_txt.write_text("joints a 0 0\n")
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(RigError, match="line 1"):
        load_rig(bad_txt)


def test_control_joints_kept_when_asked(real_rigs_dir: Path) -> None:
    kept = load_rig(real_rigs_dir / "raw" / "Q_Snake.glb", drop_control_joints=False)
    assert "PoleTarget" in kept.skeleton.names
    dropped = load_rig(real_rigs_dir / "raw" / "Q_Snake.glb")
    assert dropped.skeleton.num_joints == kept.skeleton.num_joints - 1


def test_control_joint_mask_rules() -> None:
    # A bar along x; joint 1 is a weighted bone, 2 a zero-weight tip on the surface, 3 a zero-weight
    # target far off it, 4-5 a zero-weight tree beside the main one.
    mesh = trimesh.creation.box(extents=[4, 1, 1])
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    joints = np.array([[-2, 0, 0], [0, 0, 0], [2, 0, 0], [0, 3, 0], [1, 0, 0], [1, 0.2, 0]], float)
    parents = np.array([-1, 0, 1, 1, -1, 4])
    w = np.zeros((len(v), 6))
    w[:, 0] = w[:, 1] = 0.5
    keep = control_joint_mask(joints, parents, w, v, f)
    assert keep.tolist() == [True, True, True, False, False, False]
    np.testing.assert_allclose(point_mesh_distance(np.array([[0, 3, 0], [0, 0, 0]]), v, f), [2.5, 0.5])


def _exported_tube(tmp_path: Path) -> tuple[Rig, pygltflib.GLTF2]:
    from _toy import bent_cylinder_rig

    rig = bent_cylinder_rig(3)
    return rig, pygltflib.GLTF2().load(rig.export_glb(tmp_path / "tube.glb"))


def test_second_skin_with_other_bind_matrices(tmp_path: Path) -> None:
    # A copy of the tube, moved by T and skinned by a second skin whose inverse bind matrices
    # absorb T: in the bind pose both parts coincide, so load_rig must bring them together.
    rig, gltf = _exported_tube(tmp_path)
    blob = bytearray(gltf.binary_blob())
    T = np.eye(4)
    T[:3, 3] = [5.0, -3.0, 2.0]
    T[:3, :3] = trimesh.transformations.rotation_matrix(0.7, [0, 1, 0])[:3, :3]
    user = rig.mesh.metadata["normalization"].to_user(rig.mesh.vertices).astype(np.float64)
    ibm = gltf.accessors[gltf.skins[0].inverseBindMatrices]
    view = gltf.bufferViews[ibm.bufferView]
    ibm0 = np.frombuffer(bytes(blob), np.float32, ibm.count * 16, view.byteOffset).reshape(-1, 4, 4).transpose(0, 2, 1)
    for arr in ((user @ T[:3, :3].T + T[:3, 3]).astype(np.float32), (ibm0 @ np.linalg.inv(T)).astype(np.float32)):
        if arr.ndim == 3:
            arr = np.ascontiguousarray(arr.transpose(0, 2, 1)).reshape(-1, 16)
        gltf.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=arr.nbytes))
        blob.extend(arr.tobytes())
        acc = pygltflib.Accessor(bufferView=len(gltf.bufferViews) - 1, componentType=pygltflib.FLOAT, count=len(arr))
        acc.type = pygltflib.VEC3 if arr.shape[1] == 3 else "MAT4"
        gltf.accessors.append(acc)
    prim = gltf.meshes[0].primitives[0]
    attrs = pygltflib.Attributes(
        POSITION=len(gltf.accessors) - 2, JOINTS_0=prim.attributes.JOINTS_0, WEIGHTS_0=prim.attributes.WEIGHTS_0
    )
    gltf.meshes.append(pygltflib.Mesh(primitives=[pygltflib.Primitive(attributes=attrs, indices=prim.indices)]))
    gltf.skins.append(pygltflib.Skin(joints=gltf.skins[0].joints, inverseBindMatrices=len(gltf.accessors) - 1))
    gltf.nodes.append(pygltflib.Node(mesh=1, skin=1))
    gltf.scenes[0].nodes.append(len(gltf.nodes) - 1)
    gltf.buffers[0].byteLength = len(blob)
    gltf.set_binary_blob(bytes(blob))
    path = tmp_path / "two_skins.glb"
    gltf.save_binary(str(path))
    both = load_rig(path)
    V = len(rig.mesh.vertices)
    assert len(both.mesh.vertices) == 2 * V and both.skeleton.num_joints == 3
    np.testing.assert_allclose(both.mesh.vertices[V:], both.mesh.vertices[:V], atol=1e-4)
    np.testing.assert_allclose(both.weights[V:], both.weights[:V], atol=1e-6)


def test_separate_trees_get_a_root(tmp_path: Path) -> None:
    rig, gltf = _exported_tube(tmp_path)
    gltf.nodes[2].children = []  # detach the tip joint (node 3) into its own scene-level tree
    gltf.scenes[0].nodes.append(3)
    path = tmp_path / "split.glb"
    gltf.save_binary(str(path))
    back = load_rig(path)
    assert back.skeleton.names == ["bone_0", "bone_1", "bone_2", "root"]
    assert list(back.skeleton.parents) == [3, 0, 3, -1]
    expect = (rig.skeleton.joints[0] + rig.skeleton.joints[2]) / 2
    np.testing.assert_allclose(back.skeleton.joints[3], expect, atol=1e-4)
    assert any("separate joint trees" in n for n in back.mesh.metadata["rig_notes"])


def test_gltf_with_embedded_buffer(tmp_path: Path) -> None:
    rig, gltf = _exported_tube(tmp_path)
    gltf.convert_buffers(pygltflib.BufferFormat.DATAURI)
    path = tmp_path / "tube.gltf"
    gltf.save_json(str(path))
    back = load_rig(path)
    np.testing.assert_allclose(back.skeleton.joints, rig.skeleton.joints, atol=1e-4)
    np.testing.assert_allclose(back.mesh.vertices, rig.mesh.vertices, atol=1e-4)
