"""glTF 2.0 container, buffer and accessor decoding, and the node hierarchy (on top of pygltflib).

pygltflib gives the JSON object model; this module adds what reading a rig needs and pygltflib
does not: GLB chunk checks with clear errors for truncated files, buffers from GLB, data URIs or
files, strided and sparse accessors, normalized integers, and world matrices of the nodes.
"""

from __future__ import annotations

import base64
import json
import struct
import urllib.parse
from pathlib import Path

import numpy as np
import pygltflib

from .errors import RigError

_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM_SCALE = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_COMPRESSION = {"KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_meshopt_compression"}
_GLB_JSON, _GLB_BIN = 0x4E4F534A, 0x004E4942


class _LazyList:
    """A read-only list of pygltflib objects built from their JSON dicts on first access."""

    def __init__(self, items: list, kind: type) -> None:
        self._items, self._kind, self._cache = list(items or []), kind, {}

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, index: int):
        if not isinstance(index, int) or not 0 <= index < len(self._items):
            raise IndexError(f"index {index} out of range")
        if index not in self._cache:
            self._cache[index] = self._kind.from_dict(self._items[index])
        return self._cache[index]


def parse_container(path: Path) -> tuple[pygltflib.GLTF2, bytes | None]:
    """Parse the JSON (and the GLB binary chunk) with clear errors for truncated or corrupt files."""
    data = path.read_bytes()
    if not data:
        raise RigError(f"The file '{path.name}' is empty (0 bytes); re-export or re-download it.")
    blob = None
    if data[:4] == b"glTF":
        if len(data) < 20:
            raise RigError(f"'{path.name}' is truncated (no GLB header); re-export or re-download it.")
        _, version, length = struct.unpack_from("<4sII", data, 0)
        if version != 2:
            raise RigError(f"'{path.name}' is glTF version {version}; only glTF 2.0 is supported. Re-export it.")
        if length > len(data):
            raise RigError(f"'{path.name}' is truncated ({len(data)} of {length} bytes); re-export or re-download it.")
        text, pos = None, 12
        while pos + 8 <= length:
            clen, ctype = struct.unpack_from("<II", data, pos)
            chunk = data[pos + 8 : pos + 8 + clen]
            if len(chunk) != clen:
                raise RigError(f"'{path.name}' is truncated inside a GLB chunk; re-export or re-download it.")
            if ctype == _GLB_JSON and text is None:
                text = chunk
            elif ctype == _GLB_BIN and blob is None:
                blob = chunk
            pos += 8 + clen + (-clen % 4)
        if text is None:
            raise RigError(f"'{path.name}' has no JSON chunk; the GLB file is corrupt.")
    else:
        text = data
    try:
        doc = json.loads(text.decode("utf-8"))
        if not isinstance(doc, dict) or "asset" not in doc:
            raise ValueError("no 'asset' object")
        # Animations are not needed for the bind pose, and decoding them into pygltflib's dataclasses
        # dominates the load time of files with many clips.
        doc.pop("animations", None)
        # Likewise accessors and buffer views (thousands in files with many clips) are decoded on use.
        accessors, views = doc.pop("accessors", []), doc.pop("bufferViews", [])
        gltf = pygltflib.GLTF2.from_json(json.dumps(doc))
        gltf.accessors = _LazyList(accessors, pygltflib.Accessor)
        gltf.bufferViews = _LazyList(views, pygltflib.BufferView)
    except Exception as exc:  # json, unicode and dataclass errors all mean a corrupt file
        raise RigError(f"'{path.name}' is not a valid glTF 2.0 file ({exc}); is it corrupt or truncated?") from None
    compressed = sorted(set(doc.get("extensionsRequired") or []) & _COMPRESSION)
    if compressed:
        raise RigError(
            f"'{path.name}' uses {', '.join(compressed)}, which ViP-Rig cannot decode. "
            "Re-export it without mesh compression (e.g. Blender's glTF exporter with compression off)."
        )
    return gltf, blob


def load_buffers(gltf: pygltflib.GLTF2, blob: bytes | None, path: Path) -> list[bytes]:
    """The bytes of every buffer: the GLB binary chunk, an embedded data URI, or a file beside ``path``."""
    out = []
    for i, buf in enumerate(gltf.buffers or []):
        uri = buf.uri
        if uri is None:
            if i != 0 or blob is None:
                raise RigError(f"'{path.name}' buffer {i} has no data (missing GLB binary chunk); the file is corrupt.")
            out.append(blob)
        elif uri.startswith("data:"):
            try:
                out.append(base64.b64decode(uri.split(",", 1)[1]))
            except Exception:
                raise RigError(f"'{path.name}' buffer {i} has a corrupt embedded data URI.") from None
        else:
            file = path.parent / urllib.parse.unquote(uri)
            if not file.is_file():
                raise RigError(f"'{path.name}' needs its buffer file '{uri}' beside it; copy that file too.")
            out.append(file.read_bytes())
        if len(out[-1]) < (buf.byteLength or 0):
            raise RigError(f"'{path.name}' buffer {i} is truncated ({len(out[-1])} of {buf.byteLength} bytes).")
    return out


def _read_view(
    gltf: pygltflib.GLTF2,
    buffers: list[bytes],
    view_idx: int,
    offset: int | None,
    dtype: type,
    ncomp: int,
    count: int,
    name: str,
) -> np.ndarray:
    """``count`` elements of ``ncomp`` components from a buffer view, honouring its byte stride."""
    view = gltf.bufferViews[view_idx]
    data = buffers[view.buffer]
    itemsize = np.dtype(dtype).itemsize * ncomp
    stride = view.byteStride or itemsize
    start = (view.byteOffset or 0) + (offset or 0)
    end = start + stride * (count - 1) + itemsize if count else start
    if end > (view.byteOffset or 0) + view.byteLength or end > len(data):
        raise RigError(f"'{name}': accessor data runs past the end of its buffer; the file is corrupt.")
    arr = np.ndarray((count, ncomp), dtype=dtype, buffer=data, offset=start, strides=(stride, np.dtype(dtype).itemsize))
    return arr.copy()


def read_accessor(gltf: pygltflib.GLTF2, buffers: list[bytes], index: int, name: str) -> np.ndarray:
    """Decode accessor ``index`` into a (count, components) array (floats for normalized integers)."""
    try:
        acc = gltf.accessors[index]
        dtype, ncomp = _DTYPES[acc.componentType], _NCOMP[acc.type]
        if acc.bufferView is None:
            arr = np.zeros((acc.count, ncomp), dtype)
        else:
            arr = _read_view(gltf, buffers, acc.bufferView, acc.byteOffset, dtype, ncomp, acc.count, name)
        if acc.sparse is not None and acc.sparse.count:
            sp = acc.sparse
            idx = _read_view(
                gltf,
                buffers,
                sp.indices.bufferView,
                sp.indices.byteOffset,
                _DTYPES[sp.indices.componentType],
                1,
                sp.count,
                name,
            )[:, 0].astype(np.int64)
            vals = _read_view(gltf, buffers, sp.values.bufferView, sp.values.byteOffset, dtype, ncomp, sp.count, name)
            arr[idx] = vals
    except RigError:
        raise
    except (IndexError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise RigError(f"'{name}': accessor {index} is malformed ({exc}); the file is corrupt.") from None
    if acc.normalized and acc.componentType in _NORM_SCALE:
        return np.maximum(arr.astype(np.float64) / _NORM_SCALE[acc.componentType], -1.0)
    return arr


def local_matrix(node: pygltflib.Node) -> np.ndarray:
    """A node's local 4x4 transform: its ``matrix``, or T·R·S from translation, rotation, scale."""
    if node.matrix is not None:
        return np.asarray(node.matrix, np.float64).reshape(4, 4).T  # glTF matrices are column-major
    m = np.eye(4)
    if node.scale is not None:
        m = np.diag([*node.scale, 1.0])
    if node.rotation is not None:
        x, y, z, w = np.asarray(node.rotation, np.float64) / max(np.linalg.norm(node.rotation), 1e-12)
        r = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        m[:3, :3] = r @ m[:3, :3]
    if node.translation is not None:
        m[:3, 3] = node.translation
    return m


def node_hierarchy(gltf: pygltflib.GLTF2, name: str) -> tuple[list[int], list[np.ndarray]]:
    """Parent node of every node (-1 for roots) and every node's world (rest-pose) matrix."""
    n = len(gltf.nodes)
    parent = [-1] * n
    for i, node in enumerate(gltf.nodes):
        for c in node.children or []:
            if not 0 <= c < n or parent[c] != -1 or c == i:
                raise RigError(f"'{name}': node {i} lists an invalid or shared child {c}; the file is corrupt.")
            parent[c] = i
    world: list[np.ndarray | None] = [None] * n
    for i in range(n):
        chain, j = [], i
        while j >= 0 and world[j] is None:
            chain.append(j)
            j = parent[j]
            if len(chain) > n:
                raise RigError(f"'{name}': the node hierarchy has a cycle; the file is corrupt.")
        base = world[j] if j >= 0 else np.eye(4)
        for k in reversed(chain):
            base = base @ local_matrix(gltf.nodes[k])
            world[k] = base
    return parent, world  # type: ignore[return-value]


def scene_nodes(gltf: pygltflib.GLTF2, parent: list[int]) -> list[int]:
    """Nodes of the default scene (all nodes when the file has no scenes), in index order."""
    if not gltf.scenes:
        return list(range(len(gltf.nodes)))
    scene = gltf.scenes[gltf.scene if gltf.scene is not None and gltf.scene < len(gltf.scenes) else 0]
    roots = set(scene.nodes or [])
    keep = []
    for i in range(len(gltf.nodes)):
        j = i
        while parent[j] >= 0:
            j = parent[j]
        if j in roots:
            keep.append(i)
    return keep


def primitive_geometry(
    gltf: pygltflib.GLTF2, buffers: list[bytes], prim: pygltflib.Primitive, name: str
) -> tuple[np.ndarray, np.ndarray] | None:
    """(positions, triangles) of a primitive, or None for points and lines."""
    mode = 4 if prim.mode is None else prim.mode
    if mode not in (4, 5, 6) or prim.attributes.POSITION is None:
        return None
    pos = read_accessor(gltf, buffers, prim.attributes.POSITION, name).astype(np.float64)
    if prim.indices is not None:
        idx = read_accessor(gltf, buffers, prim.indices, name)[:, 0].astype(np.int64)
    else:
        idx = np.arange(len(pos), dtype=np.int64)
    n = max(len(idx) - 2, 0)
    if mode == 4:
        tris = idx[: len(idx) // 3 * 3].reshape(-1, 3)
    elif mode == 5:  # strip: odd triangles swap their first two corners to keep the winding
        k = np.arange(n)
        odd = k % 2 == 1
        tris = np.stack([np.where(odd, idx[k + 1], idx[k]), np.where(odd, idx[k], idx[k + 1]), idx[k + 2]], 1)
    else:  # fan around the first index
        tris = np.stack([np.full(n, idx[0] if len(idx) else 0), idx[1 : 1 + n], idx[2 : 2 + n]], 1)
    tris = tris.reshape(-1, 3).astype(np.int64)
    if len(tris) and (tris.min() < 0 or tris.max() >= len(pos)):
        raise RigError(f"'{name}': triangle indices point past the vertex list; the file is corrupt.")
    return pos, tris
