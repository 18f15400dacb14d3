"""Bad input at every entry point gives a `RigError` that says what to do; nothing else is raised.

Covers corrupt, truncated, empty, zero-area, non-finite, huge and wrongly named mesh files; awkward but
valid geometry (non-manifold, several bodies, inside-out); skeletons of 0/1/200/257 joints, cycles and
several roots; weights that do not sum to 1; drawings that are empty, off-canvas, of the wrong size or
mode, or in unknown colours; the CLI; and a short `viprig.fuzz` run.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image, ImageDraw

import viprig
from viprig import Rig, RigError, Skeleton
from viprig.fuzz import run_fuzz
from viprig.fuzz_inputs import MESH_FORMATS, base_meshes, encode_mesh, extension_of, small_rig
from viprig.mesh import MAX_FACES, prepare_mesh
from viprig.prompts import JOINT_COLOR, RIGIDITY_COLORS
from viprig.skeleton import MAX_JOINTS
from viprig.sketch import parse_sketch

# A message "says what to do" when it names an action or the likely cause a person can act on.
HINT = re.compile(
    r"\b(use|check|re-?export|re-?download|repair|decimate|draw|paint|(re)?normali[sz]e|replace|expected|load|pass|"
    r"connect|fix|simplify|try|save|remove|give|join|copy|pick|choose|clip|press|derive|add|corrupt|must|needs?|only|"
    r"at most)\b",
    re.I,
)


def refused(call, *args, match: str | None = None, **kwargs) -> str:
    """Run ``call``; it must raise RigError with an actionable message (matching ``match``). Returns it."""
    with pytest.raises(RigError) as info:
        call(*args, **kwargs)
    msg = str(info.value)
    assert HINT.search(msg), f"message gives no hint what to do: {msg!r}"
    if match:
        assert re.search(match, msg, re.I), msg
    return msg


@pytest.fixture(scope="module")
def seeds(tmp_path_factory) -> dict[str, bytes]:
    work = tmp_path_factory.mktemp("seeds")
    sphere = base_meshes()["sphere"]
    return {fmt: encode_mesh(sphere, fmt, work) for fmt in MESH_FORMATS}


# ------------------------------------------------------------------------------------------ mesh files
@pytest.mark.parametrize("fmt", MESH_FORMATS)
def test_seed_files_load(seeds, tmp_path, fmt):
    path = tmp_path / f"ok{extension_of(fmt)}"
    path.write_bytes(seeds[fmt])
    mesh = viprig.load_mesh(path)
    assert len(mesh.faces) == 80 and np.abs(mesh.vertices).max() <= 1.0 + 1e-6


@pytest.mark.parametrize("fmt", MESH_FORMATS)
@pytest.mark.parametrize("how", ["empty", "truncated", "random", "header_only"])
def test_corrupt_files_refused(seeds, tmp_path, fmt, how):
    data = seeds[fmt]
    rng = np.random.default_rng(0)
    data = {
        "empty": b"",
        "truncated": data[: len(data) // 3],
        "random": rng.bytes(2048),
        "header_only": data[:64],
    }[how]
    path = tmp_path / f"bad{extension_of(fmt)}"
    path.write_bytes(data)
    msg = refused(viprig.load_mesh, path)
    assert path.name in msg  # the person knows which file is meant


def test_empty_file_message(tmp_path):
    (tmp_path / "e.obj").write_bytes(b"")
    refused(viprig.load_mesh, tmp_path / "e.obj", match="empty.*re-export")


@pytest.mark.parametrize(
    "text, match",
    [
        ("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "zero surface area"),  # collinear: zero area
        ("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", "zero size"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no triangle"),  # points only
        ("v 0 0 0\nv 1 0 0\nl 1 2\n", "no triangle"),  # lines only
        ("v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or infinite"),
        ("v 0 0 inf\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or infinite"),
        ("v 0 0\nv 1 0\nv 0 1\nf 1 2 3\n", "3 coordinates|corrupt"),
    ],
)
def test_degenerate_obj_refused(tmp_path, text, match):
    path = tmp_path / "m.obj"
    path.write_text(text)
    refused(viprig.load_mesh, path, match=match)


def test_nan_vertices_in_binary_ply(tmp_path):
    m = base_meshes()["sphere"]
    v = m.vertices.copy()
    v[3] = np.nan
    path = tmp_path / "nan.ply"
    trimesh.Trimesh(v, m.faces, process=False).export(path)
    refused(viprig.load_mesh, path, match="NaN")


@pytest.mark.parametrize("name", ["mesh.fbx", "mesh.blend", "mesh", "mesh.txt"])
def test_unsupported_extension_names_the_formats(seeds, tmp_path, name):
    (tmp_path / name).write_bytes(seeds["obj"])
    refused(viprig.load_mesh, tmp_path / name, match=r"\.glb .*\.off")


@pytest.mark.parametrize("real, named", [("glb", ".obj"), ("obj", ".ply"), ("ply", ".stl"), ("stl", ".glb")])
def test_wrong_extension(seeds, tmp_path, real, named):
    path = tmp_path / f"mislabelled{named}"
    path.write_bytes(seeds[real])
    refused(viprig.load_mesh, path, match=named[1:].upper() + "|corrupt|triangle|glTF")


def test_missing_file_and_directory(tmp_path):
    refused(viprig.load_mesh, tmp_path / "nope.glb", match="check the path")
    refused(viprig.load_mesh, tmp_path, match="check the path")


@pytest.mark.parametrize("name", ["non_manifold", "multi_body", "inside_out", "partly_flat"])
def test_awkward_but_valid_meshes_load_and_export(tmp_path, name):
    """Rigging does not need a closed, single, outward surface: these load with their vertex order kept."""
    mesh = base_meshes()[name]
    path = tmp_path / f"{name}.ply"
    mesh.export(path)
    loaded = viprig.load_mesh(path)
    assert len(loaded.vertices) == len(mesh.vertices) and len(loaded.faces) == len(mesh.faces)
    rig = small_rig(loaded)
    back = viprig.load_rig(rig.export_glb(tmp_path / "out.glb"))
    np.testing.assert_allclose(back.weights, rig.weights, atol=1e-6)


def test_face_limit_is_named_and_refused_up_front():
    big = trimesh.creation.icosphere(subdivisions=3)  # 1280 faces
    msg = refused(prepare_mesh, big, max_faces=1000, match="over the limit of 1,000")
    assert "Decimate" in msg
    assert MAX_FACES == 2_000_000


@pytest.mark.slow
def test_two_million_face_file_refused(tmp_path):
    """A real file just over `MAX_FACES`, written directly as binary PLY (fast), is refused with the limit named."""
    n = MAX_FACES + 1
    verts = np.random.default_rng(0).random((n + 2, 3), dtype=np.float32)
    faces = np.zeros(n, dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    faces["n"] = 3
    faces["idx"] = np.arange(n)[:, None] + np.arange(3)
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {n + 2}\nproperty float x\nproperty float y\n"
        f"property float z\nelement face {n}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    path = tmp_path / "huge.ply"
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(verts.tobytes())
        f.write(faces.tobytes())
    refused(viprig.load_mesh, path, match="2,000,001 faces.*limit of 2,000,000")


# ------------------------------------------------------------------------------------------- skeletons
def chain(n: int) -> Skeleton:
    return Skeleton(np.stack([np.zeros(n), np.linspace(-0.9, 0.9, n), np.zeros(n)], 1), np.arange(n) - 1)


@pytest.mark.parametrize(
    "joints, parents, match",
    [
        (np.zeros((0, 3)), [], "at least one joint"),
        (np.zeros((MAX_JOINTS + 1, 3)), np.arange(MAX_JOINTS + 1) - 1, "at most 256"),
        (np.zeros((4, 3)), [-1, 2, 3, 1], "cycle"),
        (np.zeros((3, 3)), [1, 2, 0], "exactly one root"),
        (np.zeros((4, 3)), [-1, 0, -1, 2], "exactly one root.*Connect"),
        (np.zeros((2, 3)), [-1, 0.5], "integer"),
        (np.zeros((2, 3)), ["-1", "0"], "integer"),
        ([[0, 0, 0], [1, 1]], [-1, 0], "numeric"),
        ([["a", "b", "c"]], [-1], "numeric"),
    ],
)
def test_bad_skeletons(joints, parents, match):
    refused(Skeleton, joints, parents, match=match)


@pytest.mark.parametrize("n", [1, 2, 200, MAX_JOINTS])
def test_small_and_large_skeletons_export(tmp_path, n):
    mesh = prepare_mesh(base_meshes()["sphere"])
    sk = chain(n)
    d = ((mesh.vertices[:, None] - sk.joints[None]) ** 2).sum(-1)
    w = np.eye(n, dtype=np.float32)[d.argmin(1)]
    back = viprig.load_rig(Rig(mesh=mesh, skeleton=sk, weights=w).export_glb(tmp_path / "r.glb"))
    assert back.skeleton.num_joints == n


# --------------------------------------------------------------------------------------------- weights
@pytest.mark.parametrize(
    "change, match",
    [
        (lambda w: w * 1.3, "sum to 1.*Normalize"),
        (lambda w: w * 0.0, "sum to 1"),
        (lambda w: np.where(np.arange(w.size).reshape(w.shape) == 5, np.nan, w), "NaN"),
        (lambda w: w - 0.5, "non-negative"),
        (lambda w: w[:-1], r"shape"),
        (lambda w: w.T, r"shape"),
    ],
)
def test_bad_weights(change, match):
    rig = small_rig(base_meshes()["sphere"])
    refused(Rig, mesh=rig.mesh, skeleton=rig.skeleton, weights=change(rig.weights), match=match)


def test_bad_weights_for_prompts_and_metrics():
    rig = small_rig(base_meshes()["sphere"])
    view = viprig.View.canonical("front", size=32)
    refused(viprig.rigidity_prompt, rig.mesh, rig.weights[:10], view, match="one row per vertex")
    refused(viprig.metrics.skinning_prl, rig.weights, rig.weights[:, :2], match="same shape")


# -------------------------------------------------------------------------------------------- drawings
def strokes(size: int, color, box=(0.3, 0.3, 0.7, 0.7), mode="RGBA") -> Image.Image:
    im = Image.new("RGBA", (size, size), (0, 0, 0, 0))
    d = ImageDraw.Draw(im)
    x0, y0, x1, y1 = (c * size for c in box)
    d.line([x0, y0, x1, y1], fill=(*color, 255), width=max(2, size // 40))
    d.ellipse([x0 - 4, y0 - 4, x0 + 4, y0 + 4], fill=(*color, 255))
    return im if mode == "RGBA" else im.convert(mode)


READERS = [viprig.read_skeleton_drawing, viprig.read_rigidity_drawing]


@pytest.mark.parametrize("reader", READERS)
def test_empty_drawings(reader):
    blank = Image.new("RGBA", (224, 224), (0, 0, 0, 0))
    refused(reader, blank, match="nothing (drawn|painted)")
    refused(reader, {"background": blank.convert("RGB"), "layers": [], "composite": None}, match="nothing")


@pytest.mark.parametrize("reader", READERS)
def test_off_canvas_strokes_read_as_nothing(reader):
    color = JOINT_COLOR if reader is viprig.read_skeleton_drawing else RIGIDITY_COLORS[0]
    refused(reader, strokes(224, color, box=(1.5, 1.5, 3.0, 3.0)), match="nothing")


@pytest.mark.parametrize("reader", READERS)
def test_unknown_colours_name_the_palette(reader):
    msg = refused(reader, strokes(224, (160, 0, 200)), match="outside its palette")
    assert "(" in msg and ")" in msg  # the allowed colours are listed


@pytest.mark.parametrize("reader", READERS)
@pytest.mark.parametrize("shape", [(224, 300), (100, 224), (4, 4), (0, 0)])
def test_wrong_size_drawings(reader, shape):
    arr = np.zeros((*shape, 4), np.uint8)
    refused(reader, arr, match="square|at least 8x8")


@pytest.mark.parametrize("reader", READERS)
@pytest.mark.parametrize("mode", ["RGB", "L", "LA", "P", "1", "I", "F", "CMYK", "I;16"])
def test_any_image_mode_is_read_or_refused(reader, mode):
    color = JOINT_COLOR if reader is viprig.read_skeleton_drawing else RIGIDITY_COLORS[2]
    try:
        img = strokes(448, color, mode="RGBA").convert(mode)
    except ValueError:
        pytest.skip(f"PIL cannot convert RGBA to {mode}")
    try:
        out = reader(img)
    except RigError as exc:
        assert HINT.search(str(exc)), str(exc)
    else:
        assert out.size == (224, 224) and out.mode == "RGB"


@pytest.mark.parametrize("bad", [None, "a string", {"layers": "x"}, np.zeros((5,)), np.zeros((8, 8, 7))])
def test_non_images_refused(bad):
    for reader in READERS:
        refused(reader, bad)
    refused(parse_sketch, bad if bad is not None else np.zeros((2, 2)))


def test_mismatched_layer_sizes():
    layers = [strokes(224, JOINT_COLOR), strokes(112, JOINT_COLOR)]
    refused(viprig.read_skeleton_drawing, {"background": None, "layers": layers, "composite": None}, match="size")


# ------------------------------------------------------------------------------------------ CLI + fuzz
def test_cli_prints_one_line_and_exits_2(tmp_path, capsys):
    from viprig.__main__ import main

    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00")
    assert main(["render", str(bad), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("viprig: error:") and "Traceback" not in err[0]
    assert not (tmp_path / "x.png").exists()


def test_short_fuzz_run_has_no_crashes(tmp_path):
    report = run_fuzz(240, seed=11, work_dir=tmp_path, log=lambda m: None)
    assert sum(report.tried.values()) == 240
    assert report.total_crashes == 0, report.crashes
    assert report.files_left == 0
    assert not list(Path(tmp_path).iterdir())  # the fuzz removed its own temp dir
