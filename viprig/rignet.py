"""RigNet ``rig.txt`` + ``.obj`` files (the format of RigNet, Puppeteer, MagicArticulate and Anymate).

A rig file has one record per line: ``joints NAME X Y Z``, ``root NAME``, ``hier PARENT CHILD`` and
``skin VID NAME W NAME W …`` with 0-based OBJ vertex ids. Joint names may not contain spaces.
"""

from __future__ import annotations

import os
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import RigError
from .mesh import normalization_of

if TYPE_CHECKING:
    from .rig import Rig


def find_rignet_pair(path: Path, mesh: str | os.PathLike | None) -> tuple[Path, Path]:
    """Return ``(rig_txt, obj)`` for a rig file or an ``.obj`` given to `viprig.load_rig`.

    Args:
        path: the rig ``.txt`` (or the ``.obj``, whose rig file is then looked up beside it).
        mesh: an explicit ``.obj`` path, or None to look beside the rig file.

    Raises:
        RigError: when the partner file cannot be found unambiguously.
    """
    folder = path.parent
    if path.suffix.lower() == ".obj":
        obj = path
        stem = path.stem
        candidates = [folder / f"{stem}_rig.txt", folder / f"{stem}.txt", folder / "rig.txt"]
        rig = next((c for c in candidates if c.is_file()), None)
        if rig is None:
            raise RigError(
                f"No rig file found beside '{path.name}' (looked for {', '.join(c.name for c in candidates)}). "
                "Pass the rig.txt path to load_rig, or load the bare mesh with viprig.load_mesh()."
            )
        return rig, Path(mesh) if mesh is not None else obj
    if mesh is not None:
        obj = Path(mesh)
        if not obj.is_file():
            raise RigError(f"No mesh file at '{obj}'. Check the mesh= path.")
        return path, obj
    stem = path.stem[:-4] if path.stem.endswith("_rig") else path.stem
    for cand in (folder / f"{stem}.obj", folder / "mesh.obj", folder / "model.obj"):
        if cand.is_file():
            return path, cand
    objs = sorted(folder.glob("*.obj"))
    if len(objs) == 1:
        return path, objs[0]
    raise RigError(
        f"Cannot tell which .obj belongs to '{path.name}' ({len(objs)} .obj files beside it). "
        "Pass it explicitly: viprig.load_rig(rig_txt, mesh='model.obj')."
    )


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of an OBJ, in file order (polygons fan-triangulated; no welding)."""
    verts, faces = [], []
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise RigError(f"Could not read '{path}': {exc}.") from None
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] == "v":
                verts.append([float(x) for x in parts[1:4]])
                if len(verts[-1]) != 3:
                    raise ValueError("a vertex needs 3 coordinates")
            elif parts[0] == "f":
                ids = [int(p.split("/")[0]) for p in parts[1:]]
                ids = [i - 1 if i > 0 else len(verts) + i for i in ids]  # OBJ is 1-based; negatives count back
                faces.extend([ids[0], ids[k], ids[k + 1]] for k in range(1, len(ids) - 1))
        except ValueError as exc:
            raise RigError(f"'{path.name}' line {lineno} is malformed ({exc}); is the OBJ corrupt?") from None
    if not verts or not faces:
        raise RigError(f"'{path.name}' has no vertices or no faces; a rig needs a triangle mesh.")
    return np.asarray(verts, np.float64), np.asarray(faces, np.int64)


def read_rignet(
    rig_txt: Path, obj: Path
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str], np.ndarray, list[str]]:
    """Parse a RigNet rig file and its OBJ.

    Returns:
        ``(vertices, faces, joints, parents, names, weights, notes)`` in file units; weights are raw.

    Raises:
        RigError: malformed lines, unknown joint names, or a hierarchy that is not one tree.
    """
    vertices, faces = read_obj(obj)
    names: list[str] = []
    pos: list[list[float]] = []
    root, hier, skin = None, [], []
    text = rig_txt.read_text(errors="replace")
    if not text.strip():
        raise RigError(f"The rig file '{rig_txt.name}' is empty; re-export the rig.")
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] in ("joints", "joint"):
                if len(parts) != 5:
                    raise ValueError("expected 'joints NAME X Y Z'")
                names.append(parts[1])
                pos.append([float(x) for x in parts[2:5]])
            elif parts[0] == "root":
                root = parts[1]
            elif parts[0] == "hier":
                hier.append((parts[1], parts[2]))
            elif parts[0] == "skin":
                if len(parts) % 2:
                    raise ValueError("expected 'skin VID NAME W NAME W …'")
                skin.append((int(parts[1]), parts[2::2], [float(x) for x in parts[3::2]]))
            else:
                raise ValueError(f"unknown record '{parts[0]}'")
        except (ValueError, IndexError) as exc:
            raise RigError(f"'{rig_txt.name}' line {lineno} is malformed ({exc}); is the rig file corrupt?") from None
    if not names:
        raise RigError(f"'{rig_txt.name}' defines no joints ('joints NAME X Y Z' lines); it is not a RigNet rig.")
    index = {n: i for i, n in enumerate(names)}
    if len(index) != len(names):
        raise RigError(f"'{rig_txt.name}' defines a joint name twice; joint names must be unique.")
    parents = np.full(len(names), -1, np.int64)
    for p, c in hier:
        if p not in index or c not in index:
            raise RigError(f"'{rig_txt.name}': 'hier {p} {c}' names an undefined joint.")
        parents[index[c]] = index[p]
    orphans = [names[i] for i in np.flatnonzero(parents < 0) if names[i] != root]
    if root is not None and root not in index:
        raise RigError(f"'{rig_txt.name}': the root joint '{root}' is not defined.")
    if root is not None and orphans:
        raise RigError(f"'{rig_txt.name}': joints {orphans[:5]} have no parent; add 'hier' lines for them.")
    weights = np.zeros((len(vertices), len(names)))
    for vid, js, ws in skin:
        if not 0 <= vid < len(vertices):
            raise RigError(
                f"'{rig_txt.name}': skin line for vertex {vid}, but '{obj.name}' has {len(vertices)}; "
                "is this the rig of another mesh?"
            )
        for jn, w in zip(js, ws):
            if jn not in index:
                raise RigError(
                    f"'{rig_txt.name}': skin line for vertex {vid} names undefined joint '{jn}'; add its 'joints' line."
                )
            weights[vid, index[jn]] += w
    notes = [] if skin else ["the rig file has no skin lines"]
    return vertices, faces, np.asarray(pos, np.float64), parents, names, weights, notes


def _token_names(names: list[str]) -> list[str]:
    """Joint names made safe for the whitespace-separated format, and unique."""
    out: list[str] = []
    seen: set[str] = set()
    for n in names:
        base = "_".join(str(n).split()) or "joint"
        cand, k = base, 1
        while cand in seen:
            cand, k = f"{base}_{k}", k + 1
        seen.add(cand)
        out.append(cand)
    return out


def write_rignet(rig: Rig, directory: str | os.PathLike, *, name: str = "model") -> tuple[str, str]:
    """Write ``{name}_rig.txt`` and ``{name}.obj`` in the user's original coordinates.

    Records follow RigNet's order (joints, root, skin, hier breadth-first); weights keep 6 decimals
    (RigNet writes 4) so that a round trip preserves them to 1e-5.

    Returns:
        ``(rig_txt_path, obj_path)`` as strings.
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    norm = normalization_of(rig.mesh)
    verts = norm.to_user(rig.mesh.vertices).astype(np.float64)
    joints = norm.to_user(rig.skeleton.joints).astype(np.float64)
    names = _token_names(rig.skeleton.names)
    obj_path, txt_path = out / f"{name}.obj", out / f"{name}_rig.txt"
    # Python floats and ints (.tolist()) format several times faster than numpy scalars, to the same text.
    lines = [f"v {x:.8g} {y:.8g} {z:.8g}" for x, y, z in verts.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(rig.mesh.faces, np.int64).tolist()]
    obj_path.write_text("\n".join(lines) + "\n")
    rec = [f"joints {n} {x:.8g} {y:.8g} {z:.8g}" for n, (x, y, z) in zip(names, joints.tolist())]
    rec.append(f"root {names[rig.skeleton.root]}")
    w = np.asarray(rig.weights)
    rows, cols = np.nonzero(w > 0)  # row-major: each vertex's joints in increasing order
    # float() of each weight's own dtype, as formatting the numpy scalar does
    text = [f"{names[j]} {x:.6f}" for j, x in zip(cols.tolist(), w[rows, cols].tolist())]
    ends = np.searchsorted(rows, np.arange(len(w)), side="right").tolist()
    start = 0
    for v, end in enumerate(ends):
        rec.append(f"skin {v} " + " ".join(text[start:end]))
        start = end
    kids = rig.skeleton.children()
    queue = deque([rig.skeleton.root])
    while queue:
        j = queue.popleft()
        for c in kids[j]:
            rec.append(f"hier {names[j]} {names[c]}")
            queue.append(c)
    txt_path.write_text("\n".join(rec) + "\n")
    return str(txt_path), str(obj_path)
