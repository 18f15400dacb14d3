"""Random and corrupted inputs for `viprig.fuzz`: seed meshes and files, byte mutations, skeleton and
weight arrays, drawings. Every function draws only from the generator it is given (deterministic per seed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from PIL import Image, ImageDraw

MESH_FORMATS = ("glb", "gltf", "obj", "ply", "ply_ascii", "stl", "stl_ascii", "off", "skinned_glb")
NASTY_NUMBERS = ("nan", "inf", "-inf", "1e400", "-1e308", "99999999999", "-7", "0", "abc", "", "1e-320")
DRAW_COLORS = {
    "joint": (255, 0, 0),
    "bone": (0, 192, 0),
    "rigid": (220, 40, 40),
    "transitional": (240, 200, 40),
    "flexible": (40, 90, 230),
    "unknown": (160, 0, 200),
    "grey": (128, 128, 128),
}


def base_meshes() -> dict[str, trimesh.Trimesh]:
    """Small meshes whose files seed the mutations: ordinary and awkward (but loadable) geometry."""
    sphere = trimesh.creation.icosphere(subdivisions=1)
    box = trimesh.creation.box()
    box.vertices += [2.5, 0.0, 0.0]
    two = trimesh.util.concatenate([sphere, box])
    inside_out = trimesh.Trimesh(sphere.vertices, sphere.faces[:, ::-1], process=False)
    fin_v = np.vstack([sphere.vertices, [[0.0, 3.0, 0.0]]])
    e = sphere.edges_unique[0]
    fin = trimesh.Trimesh(fin_v, np.vstack([sphere.faces, [[e[0], e[1], len(fin_v) - 1]]]), process=False)
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], [[0, 1, 2], [0, 1, 3]], process=False)
    return {"sphere": sphere, "multi_body": two, "inside_out": inside_out, "non_manifold": fin, "partly_flat": flat}


def nearest_joint_weights(vertices: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """One-hot weights on each vertex's nearest joint."""
    d = ((np.asarray(vertices)[:, None] - joints[None]) ** 2).sum(-1)
    w = np.zeros(d.shape, np.float32)
    w[np.arange(len(d)), d.argmin(1)] = 1.0
    return w


def small_rig(mesh: trimesh.Trimesh, joints: int = 3):
    """A chain rig on a (normalized) mesh with nearest-joint weights."""
    from .mesh import prepare_mesh
    from .rig import Rig
    from .skeleton import Skeleton

    m = prepare_mesh(mesh)
    j = np.stack([np.zeros(joints), np.linspace(-0.8, 0.8, joints), np.zeros(joints)], 1).astype(np.float32)
    sk = Skeleton(j, np.arange(joints) - 1)
    return Rig(mesh=m, skeleton=sk, weights=nearest_joint_weights(m.vertices, sk.joints))


def encode_mesh(mesh: trimesh.Trimesh, fmt: str, work: Path) -> bytes:
    """The bytes of ``mesh`` written in one of `MESH_FORMATS`."""
    if fmt == "gltf":
        return trimesh.exchange.gltf.export_gltf(trimesh.Scene(mesh), embed_buffers=True)["model.gltf"]
    if fmt == "skinned_glb":
        path = small_rig(mesh).export_glb(work / "seed.glb")
        data = Path(path).read_bytes()
        Path(path).unlink()
        return data
    kind = {"ply_ascii": "ply", "stl_ascii": "stl_ascii"}.get(fmt, fmt)
    kw = {"encoding": "ascii"} if fmt == "ply_ascii" else {}
    out = mesh.export(file_type=kind, **kw)
    return out.encode() if isinstance(out, str) else bytes(out)


def extension_of(fmt: str) -> str:
    return "." + {"ply_ascii": "ply", "stl_ascii": "stl", "skinned_glb": "glb"}.get(fmt, fmt)


def mutate(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """One random corruption of a file's bytes, and its name."""
    n = len(data)
    kind = rng.choice(["none", "truncate", "flip", "splice", "zero", "duplicate", "random", "empty", "text"])
    if kind == "truncate" and n:
        return data[: int(rng.integers(0, n))], kind
    if kind == "flip" and n:
        b = bytearray(data)
        for i in rng.integers(0, n, int(rng.integers(1, 9))):
            b[i] = int(rng.integers(0, 256))
        return bytes(b), kind
    if kind == "splice":
        at = int(rng.integers(0, n + 1))
        return data[:at] + rng.bytes(int(rng.integers(1, 64))) + data[at:], kind
    if kind == "zero" and n:
        a = int(rng.integers(0, n))
        return data[:a] + b"\0" * min(int(rng.integers(1, 256)), n - a) + data[a + 256 :], kind
    if kind == "duplicate" and n:
        a = int(rng.integers(0, n))
        return data[:a] + data[a : a + 200] * int(rng.integers(2, 5)) + data[a:], kind
    if kind == "random":
        return rng.bytes(int(rng.integers(1, 4096))), kind
    if kind == "empty":
        return b"", kind
    if kind == "text":  # swap one number-like token of a text format for a nasty one (NaN, huge, negative)
        tokens = data.split(b" ")
        if len(tokens) > 2:
            i = int(rng.integers(0, len(tokens)))
            tokens[i] = str(rng.choice(NASTY_NUMBERS)).encode() + (b"\n" if tokens[i].endswith(b"\n") else b"")
            return b" ".join(tokens), kind
    return data, "none"


def random_skeleton_arrays(rng: np.random.Generator) -> tuple[object, object, list[str] | None, str]:
    """Joints, parents and names for `Skeleton`, usually broken in one named way, and that name."""
    J = int(rng.choice([0, 1, 2, 3, 5, 17, 64, 200, 256, 257, 300]))
    joints = rng.uniform(-1, 1, (J, 3))
    parents = np.array([-1] + [int(rng.integers(0, i)) for i in range(1, J)], np.int64)
    names = None
    bad = str(rng.choice(["none", "nan", "inf", "shape", "cycle", "roots", "no_root", "range", "float",
                          "names", "length", "strings", "ragged"]))  # fmt: skip
    if bad in ("nan", "inf") and J:
        joints[rng.integers(0, J), rng.integers(0, 3)] = np.nan if bad == "nan" else np.inf
    elif bad == "shape":
        joints = joints.reshape(-1)[: 2 * J].reshape(J, 2) if rng.random() < 0.5 else joints[..., None]
    elif bad == "cycle" and J > 2:
        a = int(rng.integers(1, J))
        parents[int(rng.integers(0, a))] = a if parents[a] != -1 else parents[a]
        parents[0] = a  # root joins the cycle; another root may remain
    elif bad == "roots" and J > 1:
        parents[rng.integers(1, J, int(rng.integers(1, J)))] = -1
    elif bad == "no_root" and J:
        parents[0] = int(rng.integers(0, J))
    elif bad == "range" and J:
        parents[int(rng.integers(0, J))] = int(rng.choice([-5, J, J + 7]))
    elif bad == "float":
        parents = parents + (0.5 if rng.random() < 0.5 else 0.0)
    elif bad == "names":
        names = [f"n{i}" for i in range(max(J + int(rng.choice([-1, 1])), 0))]
    elif bad == "length":
        parents = parents[: max(J - 1, 0)]
    elif bad == "strings":  # e.g. values read from a text file without converting them
        if rng.random() < 0.5:
            joints = np.array([["x", "1", "2"]] * J)
        else:
            parents = parents.astype(str)
    elif bad == "ragged" and J:
        joints = [[0.0, 1.0, 2.0]] * (J - 1) + [[0.0, 1.0]]
    return joints, parents, names, f"{J} joints, {bad}"


def random_weights(rng: np.random.Generator, vertices: np.ndarray, joints: np.ndarray) -> tuple[np.ndarray, str]:
    """A (V, J) weight matrix for a mesh and skeleton, usually broken in one named way, and that name."""
    V, J = len(vertices), len(joints)
    w = rng.dirichlet(np.full(J, 0.3), V).astype(np.float64)
    bad = str(rng.choice(["none", "nan", "inf", "negative", "sum", "zero_row", "shape", "transposed",
                          "int", "bool", "one_hot", "empty"]))  # fmt: skip
    if bad in ("nan", "inf"):
        w[rng.integers(0, V), rng.integers(0, J)] = np.nan if bad == "nan" else np.inf
    elif bad == "negative":
        w[rng.integers(0, V)] -= 0.5
    elif bad == "sum":
        w *= rng.uniform(0.5, 1.5)
    elif bad == "zero_row":
        w[rng.integers(0, V)] = 0.0
    elif bad == "shape":
        w = w[: int(rng.integers(0, V)), :]
    elif bad == "transposed":
        w = w.T
    elif bad == "int":
        w = np.rint(w).astype(np.int64)
    elif bad == "bool":
        w = w > 0.5
    elif bad == "one_hot":
        w = nearest_joint_weights(vertices, joints)
    elif bad == "empty":
        w = np.zeros((0, 0))
    return w, f"weights {np.shape(w)}, {bad}"


def random_drawing(rng: np.random.Generator):
    """A random image-like: PIL image of some mode or numpy array of some dtype, with strokes or noise."""
    side = int(rng.choice([0, 1, 7, 8, 33, 64, 224, 512]))
    h = side if rng.random() < 0.8 else int(rng.choice([8, 64, 300]))
    content = str(rng.choice(["blank", "noise", "strokes", "off_canvas", "tiny"]))
    colour = str(rng.choice(list(DRAW_COLORS)))
    rgba = np.zeros((h, side, 4), np.uint8)
    if content == "noise":
        rgba = rng.integers(0, 256, rgba.shape, dtype=np.uint8)
    elif content != "blank" and side and h:
        im = Image.fromarray(rgba, "RGBA")
        d = ImageDraw.Draw(im)
        for _ in range(int(rng.integers(1, 6))):
            lo, hi = (-side, 2 * side) if content == "off_canvas" else (0, side)
            xy = rng.uniform(lo, hi, 4).tolist()
            rgb = DRAW_COLORS[str(rng.choice(list(DRAW_COLORS)))] if rng.random() < 0.3 else DRAW_COLORS[colour]
            col = (*rgb, 255)
            if content == "tiny":
                d.point(xy[:2], fill=col)
            else:
                d.line(xy, fill=col, width=int(rng.integers(1, 8)))
                d.ellipse([xy[0] - 3, xy[1] - 3, xy[0] + 3, xy[1] + 3], fill=col)
        rgba = np.asarray(im)
    form = str(rng.choice(["RGBA", "RGB", "L", "LA", "P", "1", "I", "F", "CMYK", "u8", "f32", "f32nan", "i64",
                           "bool", "2d", "5ch", "1d"]))  # fmt: skip
    desc = f"{side}x{h} {form} {content} {colour}"
    if not (side and h) and form in ("RGBA", "RGB", "L", "LA", "P", "1", "I", "F", "CMYK"):
        return Image.new(form, (side, h)), desc
    if form in ("RGBA", "RGB", "L", "LA", "P", "1", "I", "F", "CMYK"):
        im = Image.fromarray(rgba, "RGBA")
        return (im if form == "RGBA" else im.convert(form)), desc
    arr = {
        "u8": rgba[..., :3],
        "f32": rgba.astype(np.float32) / 255.0,
        "f32nan": np.where(rng.random(rgba.shape) < 0.01, np.nan, rgba / 255.0),
        "i64": rgba.astype(np.int64) * 3 - 200,
        "bool": rgba[..., 0] > 0,
        "2d": rgba[..., 0],
        "5ch": np.concatenate([rgba, rgba[..., :1]], -1),
        "1d": rgba.reshape(-1)[:100],
    }[form]
    return arr, desc


def random_tokens(rng: np.random.Generator, valid: list[int]) -> tuple[object, str]:
    """A token sequence for `SkeletonTokenizer.decode`: a valid one cut, spliced or replaced, and how."""
    from .tokenizer import BOS, EOS, VOCAB_SIZE

    kind = str(rng.choice(["valid", "cut", "flip", "random", "no_bos", "float", "2d", "empty", "huge"]))
    t = list(valid)
    if kind == "cut":
        t = t[: int(rng.integers(0, len(t)))]
    elif kind == "flip":
        t[int(rng.integers(0, len(t)))] = int(rng.integers(-3, VOCAB_SIZE + 3))
    elif kind == "random":
        t = [BOS, *rng.integers(0, VOCAB_SIZE, int(rng.integers(0, 80))).tolist()]
    elif kind == "no_bos":
        t = t[1:]
    elif kind == "float":
        return np.asarray(t, np.float64) + 0.25, kind
    elif kind == "2d":
        return np.asarray([t, t]), kind
    elif kind == "empty":
        t = []
    elif kind == "huge":  # far more joints than MAX_JOINTS: the grammar must stop it
        t = [BOS, *rng.integers(0, 256, 3 * 300).tolist(), EOS]
    return t, kind
