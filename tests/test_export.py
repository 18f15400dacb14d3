"""GLB export: Khronos validator, round trip through load_rig, Blender import, determinism."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pygltflib
import pytest
from _toy import bent_cylinder_rig

from viprig.export import PREVIEW_DEGREES, export_glb, top4_influences
from viprig.rig import Rig
from viprig.rig_io import load_rig

REPO = Path(__file__).resolve().parents[1]
VALIDATOR = REPO / "tools" / "validate_gltf.mjs"
BLENDER_CHECK = REPO / "tools" / "blender_check.py"
HAVE_VALIDATOR = (REPO / "tools" / "node_modules" / "gltf-validator").is_dir() and shutil.which("node") is not None


def validate(path: str) -> dict:
    out = subprocess.run(["node", str(VALIDATOR), path], capture_output=True, text=True, timeout=60)
    assert out.returncode in (0, 1), out.stderr
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def cesium_rig():
    raw = REPO.parent / "shared" / "real-rigs" / "raw" / "CesiumMan.glb"
    if not raw.is_file():
        pytest.skip("../shared/real-rigs is not present on this machine")
    return load_rig(raw)


@pytest.fixture(params=["bent3", "bent6", "cesium"])
def rig(request, cesium_rig) -> Rig:
    return cesium_rig if request.param == "cesium" else bent_cylinder_rig(int(request.param[-1]))


@pytest.mark.skipif(not HAVE_VALIDATOR, reason="gltf-validator not installed: run `cd tools && npm install`")
def test_validator_reports_no_issues(rig: Rig, tmp_path: Path) -> None:
    report = validate(export_glb(rig, tmp_path / "out.glb"))
    assert report["numErrors"] == 0, report["issues"]
    assert report["numWarnings"] == 0, report["issues"]
    assert report["info"]["hasSkins"] and report["info"]["animationCount"] == 1


def test_round_trip_through_load_rig(rig: Rig, tmp_path: Path) -> None:
    path = rig.export_glb(tmp_path / "out.glb")
    back = load_rig(path)
    assert back.skeleton.names == rig.skeleton.names
    assert list(back.skeleton.parents) == list(rig.skeleton.parents)
    np.testing.assert_allclose(back.skeleton.joints, rig.skeleton.joints, atol=1e-4)
    np.testing.assert_allclose(back.mesh.vertices, rig.mesh.vertices, atol=1e-4)
    np.testing.assert_array_equal(back.mesh.faces, rig.mesh.faces)
    j4, w4 = top4_influences(rig.weights)
    dense = np.zeros_like(rig.weights)
    np.add.at(dense, (np.repeat(np.arange(len(j4)), 4), j4.ravel()), w4.ravel())
    np.testing.assert_allclose(back.weights, dense, atol=1e-3)
    # The file is in the user's coordinates.
    gltf = pygltflib.GLTF2().load(path)
    acc = gltf.accessors[gltf.meshes[0].primitives[0].attributes.POSITION]
    user = rig.mesh.metadata["normalization"].to_user(rig.mesh.vertices)
    np.testing.assert_allclose(acc.min, user.min(0), rtol=1e-6)
    np.testing.assert_allclose(acc.max, user.max(0), rtol=1e-6)
    assert gltf.accessors[gltf.meshes[0].primitives[0].attributes.JOINTS_0].componentType == pygltflib.UNSIGNED_BYTE
    assert 0 in gltf.scenes[0].nodes and all(0 not in (n.children or []) for n in gltf.nodes)


def test_top4_keeps_largest_and_sums_to_one() -> None:
    w = np.array([[0.1, 0.2, 0.3, 0.25, 0.15], [1.0, 0.0, 0.0, 0.0, 0.0]])
    j4, w4 = top4_influences(w)
    assert j4[0].tolist() == [2, 3, 1, 4] and j4[1].tolist() == [0, 0, 0, 0]
    assert w4.dtype == np.float32 and np.all(w4.sum(1, dtype=np.float32) == np.float32(1.0))
    np.testing.assert_allclose(w4[0], np.array([0.3, 0.25, 0.2, 0.15]) / 0.9, atol=1e-6)


def test_preview_animation_bends_chain(tmp_path: Path) -> None:
    rig = bent_cylinder_rig(3)
    gltf = pygltflib.GLTF2().load(export_glb(rig, tmp_path / "a.glb"))
    (anim,) = gltf.animations
    assert [c.target.node for c in anim.channels] == [2]  # the middle joint: non-root, with a child
    sampler = anim.samplers[0]
    assert sampler.interpolation == "LINEAR"
    assert gltf.accessors[sampler.input].max == [2.0]
    data = gltf.binary_blob()
    acc = gltf.accessors[sampler.output]
    view = gltf.bufferViews[acc.bufferView]
    q = np.frombuffer(data, np.float32, acc.count * 4, view.byteOffset).reshape(-1, 4)
    angle = np.degrees(2 * np.arccos(np.clip(q[:, 3], -1, 1)))
    assert angle.max() == pytest.approx(PREVIEW_DEGREES, abs=2.0)
    np.testing.assert_allclose(q[0], q[-1], atol=1e-6)  # loops
    still = pygltflib.GLTF2().load(export_glb(rig, tmp_path / "b.glb", animation=False))
    assert not still.animations


def test_same_rig_same_bytes(tmp_path: Path) -> None:
    rig = bent_cylinder_rig(6)
    a = Path(export_glb(rig, tmp_path / "a.glb")).read_bytes()
    b = Path(export_glb(bent_cylinder_rig(6), tmp_path / "b.glb")).read_bytes()
    assert a == b


def test_save_rignet_from_rig(tmp_path: Path) -> None:
    rig = bent_cylinder_rig(3)
    txt, obj = rig.save_rignet(tmp_path / "out", name="tube")
    back = load_rig(txt)
    np.testing.assert_allclose(back.skeleton.joints, rig.skeleton.joints, atol=1e-4)
    np.testing.assert_allclose(back.weights, rig.weights, atol=1e-4)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("blender") is None, reason="blender is not on PATH (apt-get install blender)")
@pytest.mark.parametrize("which", ["bent6", "cesium"])
def test_blender_imports_bones_and_groups(which: str, cesium_rig, tmp_path: Path) -> None:
    rig = cesium_rig if which == "cesium" else bent_cylinder_rig(6)
    glb = export_glb(rig, tmp_path / "out.glb")
    out = tmp_path / "blender.json"
    cmd = ["blender", "-b", "--factory-startup", "--python", str(BLENDER_CHECK), "--", glb, str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and out.is_file(), proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads(out.read_text())
    assert report["bones"] == rig.skeleton.num_joints
    assert report["vertex_groups"] == rig.skeleton.num_joints
    assert sorted(report["bone_names"]) == sorted(rig.skeleton.names)
    assert report["vertices"] == len(rig.mesh.vertices)
    assert report["actions"] >= 1


def _accessor(gltf: pygltflib.GLTF2, index: int, dtype, width: int) -> np.ndarray:
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    return np.frombuffer(gltf.binary_blob(), dtype, acc.count * width, view.byteOffset).reshape(acc.count, width)


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_preview_animation_deforms_the_skin(tmp_path: Path) -> None:
    """Skin the exported file by its own data at a key: the tube bends visibly."""
    rig = bent_cylinder_rig(6)
    gltf = pygltflib.GLTF2().load(export_glb(rig, tmp_path / "a.glb"))
    prim = gltf.meshes[0].primitives[0]
    pos = _accessor(gltf, prim.attributes.POSITION, np.float32, 3).astype(np.float64)
    j4 = _accessor(gltf, prim.attributes.JOINTS_0, np.uint8, 4)
    w4 = _accessor(gltf, prim.attributes.WEIGHTS_0, np.float32, 4)
    ibm = _accessor(gltf, gltf.skins[0].inverseBindMatrices, np.float32, 16).reshape(-1, 4, 4).transpose(0, 2, 1)
    rot = {c.target.node: _accessor(gltf, s.output, np.float32, 4) for c, s in
           zip(gltf.animations[0].channels, gltf.animations[0].samplers)}  # fmt: skip
    key = 5  # t = 0.5 s
    parent = {c: i for i, n in enumerate(gltf.nodes) for c in (n.children or [])}
    world: dict[int, np.ndarray] = {}

    def global_of(node: int) -> np.ndarray:
        if node not in world:
            m = np.eye(4)
            m[:3, 3] = gltf.nodes[node].translation
            if node in rot:
                m[:3, :3] = _quat_matrix(rot[node][key].astype(np.float64))
            world[node] = (global_of(parent[node]) if node in parent else np.eye(4)) @ m
        return world[node]

    skin = np.stack([global_of(n) @ m for n, m in zip(gltf.skins[0].joints, ibm)])
    blend = np.einsum("vk,vkab->vab", w4, skin[j4])
    posed = np.einsum("vab,vb->va", blend[:, :3, :3], pos) + blend[:, :3, 3]
    moved = np.linalg.norm(posed - pos, axis=1)
    diag = np.linalg.norm(pos.max(0) - pos.min(0))
    assert moved.max() > 0.05 * diag
    root = gltf.skins[0].skeleton
    np.testing.assert_allclose(global_of(root)[:3, 3], gltf.nodes[root].translation)  # the root stays put
