"""glb.py: binary glTF 2.0 (GLB) reader and a minimal writer.

The reader parses the JSON and BIN chunks itself and gathers every triangle
(mode 4) or point (mode 0) primitive of the default scene's node tree, **applying
the node transforms** (matrix or translation/rotation/scale; normals by the inverse
transpose, winding flipped under mirroring). Without scenes every mesh is read
untransformed. Only the embedded BIN chunk is read: external or data URIs,
sparse accessors and quantised positions are rejected, as are accessor counts
above the element limit and views that point outside the BIN chunk (checked
before anything is allocated).
"""

from __future__ import annotations

import json
import struct

import numpy as np

from crossgen import validate
from crossgen.formats import Raw

KIND = "GLB"
MAGIC = b"glTF"
_JSON, _BIN = 0x4E4F534A, 0x004E4942
_COMPONENT = {5120: "i1", 5121: "u1", 5122: "i2", 5123: "u2", 5125: "u4", 5126: "f4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_MAX_DEPTH = 64
_MAX_NODE_VISITS = 100_000  # node instances in a scene; shared children multiply them


def read(data: bytes, max_elements: int) -> Raw:
    """Parse GLB bytes into vertices, triangles and normals of all primitives."""
    doc, binary = _chunks(data)
    reader = _Reader(doc, binary, max_elements)
    try:
        for mesh_index, matrix in _mesh_instances(doc):
            reader.add_mesh(mesh_index, matrix)
    except (AttributeError, TypeError, KeyError) as exc:  # a JSON value of the wrong type
        raise ValueError(f"{KIND}: malformed glTF JSON ({type(exc).__name__}: {exc})") from None
    return reader.result()


def _chunks(data: bytes) -> tuple[dict, bytes]:
    if len(data) < 20 or data[:4] != MAGIC:
        raise ValueError(f"{KIND}: file does not start with a glTF binary header")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise ValueError(f"{KIND}: glTF version {version} is not supported (only 2)")
    if length > len(data):
        raise ValueError(
            f"{KIND}: header declares {length} bytes, file has {len(data)} (truncated)"
        )
    pos, doc, binary = 12, None, b""
    while pos + 8 <= length:
        size, kind = struct.unpack_from("<II", data, pos)
        if pos + 8 + size > length:
            raise ValueError(f"{KIND}: chunk of {size} bytes runs past the end of the file")
        chunk = data[pos + 8 : pos + 8 + size]
        if doc is None:
            if kind != _JSON:
                raise ValueError(f"{KIND}: first chunk is not the JSON chunk")
            try:
                doc = json.loads(chunk)
            except (UnicodeDecodeError, json.JSONDecodeError):
                raise ValueError(f"{KIND}: JSON chunk is not valid JSON") from None
        elif kind == _BIN and not binary:
            binary = chunk
        pos += 8 + size
    if not isinstance(doc, dict):
        raise ValueError(f"{KIND}: file has no JSON chunk object")
    return doc, binary


def _mesh_instances(doc: dict) -> list[tuple[int, np.ndarray]]:
    """``(mesh index, 4x4 world matrix)`` for each mesh placed in the default scene."""
    scenes, nodes = _list(doc, "scenes"), _list(doc, "nodes")
    if not scenes:
        return [(i, np.eye(4)) for i in range(len(_list(doc, "meshes")))]
    scene = scenes[_index(doc.get("scene", 0), len(scenes), "scene")]
    out: list[tuple[int, np.ndarray]] = []
    stack = [(_index(n, len(nodes), "node"), np.eye(4), 0) for n in scene.get("nodes", [])]
    visits = 0
    while stack:
        i, parent, depth = stack.pop()
        visits += 1
        if visits > _MAX_NODE_VISITS:
            raise ValueError(
                f"{KIND}: scene instantiates more than {_MAX_NODE_VISITS} nodes "
                "(shared children multiply instances)"
            )
        if depth > _MAX_DEPTH:
            raise ValueError(f"{KIND}: node hierarchy deeper than {_MAX_DEPTH} (a cycle?)")
        node = nodes[i]
        world = parent @ _local_matrix(node)
        if "mesh" in node:
            out.append((node["mesh"], world))
        for child in node.get("children", []):
            stack.append((_index(child, len(nodes), "node"), world, depth + 1))
    return out


def _local_matrix(node: dict) -> np.ndarray:
    try:
        if "matrix" in node:
            return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T  # column-major
        t = np.array(node.get("translation", [0, 0, 0]), dtype=np.float64).reshape(3)
        x, y, z, w = np.array(node.get("rotation", [0, 0, 0, 1]), dtype=np.float64).reshape(4)
        s = np.array(node.get("scale", [1, 1, 1]), dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f"{KIND}: node transform is malformed") from None
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = r * s
    m[:3, 3] = t
    return m


def _list(doc: dict, key: str) -> list:
    value = doc.get(key, [])
    if not isinstance(value, list):
        raise ValueError(f"{KIND}: '{key}' must be a list")
    return value


def _index(value: object, n: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < n:
        raise ValueError(f"{KIND}: {what} index {value!r} out of range ({n} defined)")
    return value


class _Reader:
    """Accumulates the primitives' arrays while keeping the running element count."""

    def __init__(self, doc: dict, binary: bytes, max_elements: int) -> None:
        self.doc, self.binary, self.limit = doc, binary, max_elements
        self.accessors, self.views = _list(doc, "accessors"), _list(doc, "bufferViews")
        self.meshes, self.buffers = _list(doc, "meshes"), _list(doc, "buffers")
        self.V: list[np.ndarray] = []
        self.F: list[np.ndarray] = []
        self.N: list[np.ndarray | None] = []
        self.elements = 0

    def add_mesh(self, mesh_index: int, matrix: np.ndarray) -> None:
        mesh = self.meshes[_index(mesh_index, len(self.meshes), "mesh")]
        for prim in mesh.get("primitives", []):
            if "KHR_draco_mesh_compression" in prim.get("extensions", {}):
                raise ValueError(f"{KIND}: Draco-compressed primitives are not supported")
            mode = prim.get("mode", 4)
            if mode not in (0, 4):
                raise ValueError(f"{KIND}: primitive mode {mode} is not supported (only 0 and 4)")
            attrs = prim.get("attributes", {})
            if "POSITION" not in attrs:
                raise ValueError(f"{KIND}: primitive has no POSITION attribute")
            p = self.accessor(attrs["POSITION"], "VEC3", ("f4",))
            n = self.accessor(attrs["NORMAL"], "VEC3", ("f4",)) if "NORMAL" in attrs else None
            if n is not None and len(n) != len(p):
                raise ValueError(f"{KIND}: NORMAL and POSITION counts differ")
            lin = matrix[:3, :3]
            offset = sum(len(v) for v in self.V)
            with np.errstate(invalid="ignore", over="ignore"):  # NaN input is rejected later
                self.V.append(p @ lin.T + matrix[:3, 3])
                self.N.append(None if n is None else n @ np.linalg.inv(lin))
            if mode == 4:
                if "indices" in prim:
                    idx = self.accessor(prim["indices"], "SCALAR", ("u1", "u2", "u4"), 3)
                else:
                    idx = np.arange(len(p))
                if len(idx) % 3:
                    raise ValueError(
                        f"{KIND}: triangle index count {len(idx)} is not a multiple of 3"
                    )
                tri = idx.astype(np.int64).reshape(-1, 3)
                if len(tri) and tri.max() >= len(p):
                    raise ValueError(
                        f"{KIND}: index {int(tri.max())} out of range for {len(p)} positions"
                    )
                if np.linalg.det(lin) < 0:
                    tri = tri[:, [0, 2, 1]]
                self.F.append(tri + offset)

    def accessor(
        self, index: object, kind: str, dtypes: tuple[str, ...], per_element: int = 1
    ) -> np.ndarray:
        """Read accessor ``index`` as a ``(count, width)`` array, every bound checked first.

        ``per_element`` items make one element of the limit (3 indices make a face).
        """
        acc = self.accessors[_index(index, len(self.accessors), "accessor")]
        count = validate.parse_count(KIND, "accessor", acc.get("count", -1))
        self.elements += -(-count // per_element)
        if self.elements > self.limit:
            raise ValueError(
                f"{KIND}: accessors declare {self.elements} elements, more than the limit of "
                f"{self.limit}"
            )
        ctype = acc.get("componentType")
        if (
            acc.get("type") != kind
            or not isinstance(ctype, int)
            or _COMPONENT.get(ctype) not in dtypes
        ):
            raise ValueError(
                f"{KIND}: accessor {index} must be {kind} of {'/'.join(dtypes)}, got "
                f"{acc.get('type')} componentType {acc.get('componentType')}"
            )
        if "sparse" in acc or "bufferView" not in acc:
            raise ValueError(
                f"{KIND}: sparse accessors and accessors without a view are not supported"
            )
        view = self.views[_index(acc["bufferView"], len(self.views), "bufferView")]
        buffer = self.buffers[_index(view.get("buffer", -1), len(self.buffers), "buffer")]
        if view.get("buffer") != 0 or "uri" in buffer:
            raise ValueError(f"{KIND}: only the embedded BIN chunk is supported as a buffer")
        dtype = np.dtype("<" + _COMPONENT[acc["componentType"]])
        width = _WIDTH[kind]
        item = dtype.itemsize * width
        start = _int(view.get("byteOffset", 0)) + _int(acc.get("byteOffset", 0))
        length = _int(view.get("byteLength", -1))
        stride = _int(view.get("byteStride", item))
        if stride < item:
            raise ValueError(f"{KIND}: byteStride {stride} is smaller than one element ({item})")
        need = 0 if count == 0 else stride * (count - 1) + item
        view_end = _int(view.get("byteOffset", 0)) + length
        if start + need > view_end or view_end > len(self.binary):
            raise ValueError(
                f"{KIND}: accessor {index} needs bytes up to {start + need}, outside its "
                f"bufferView or the {len(self.binary)}-byte BIN chunk"
            )
        out = np.ndarray((count, width), dtype, self.binary, start, (stride, dtype.itemsize))
        return out.astype(np.float64) if dtype.kind == "f" else out.astype(np.int64)

    def result(self) -> Raw:
        if not self.V:
            raise ValueError(f"{KIND}: file holds no mesh primitives")
        V = np.concatenate(self.V)
        N = None if any(n is None for n in self.N) else np.concatenate(self.N)
        F = np.concatenate(self.F) if self.F else None
        return Raw(V, F, N)


def _int(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{KIND}: byte offsets and lengths must be non-negative integers")
    return value


def write_glb(
    vertices: np.ndarray, faces: np.ndarray | None = None, normals: np.ndarray | None = None
) -> bytes:
    """Encode one mesh (or point cloud) as GLB bytes.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (f, 3) int or None
        Triangles (mode 4); None writes a point primitive (mode 0).
    normals : (n, 3) float or None
    """
    arrays = [np.ascontiguousarray(vertices, dtype="<f4")]
    attributes = {"POSITION": 0}
    if normals is not None:
        arrays.append(np.ascontiguousarray(normals, dtype="<f4"))
        attributes["NORMAL"] = 1
    accessors = [
        {"bufferView": i, "componentType": 5126, "count": len(a), "type": "VEC3"}
        for i, a in enumerate(arrays)
    ]
    accessors[0]["min"] = arrays[0].min(axis=0).tolist()
    accessors[0]["max"] = arrays[0].max(axis=0).tolist()
    primitive: dict = {"attributes": attributes, "mode": 0 if faces is None else 4}
    if faces is not None:
        arrays.append(np.ascontiguousarray(faces, dtype="<u4").reshape(-1))
        primitive["indices"] = len(accessors)
        accessors.append(
            {"bufferView": len(arrays) - 1, "componentType": 5125, "count": len(arrays[-1]),
             "type": "SCALAR"}
        )  # fmt: skip
    views, blob = [], b""
    for a in arrays:
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": a.nbytes})
        blob += a.tobytes() + b"\x00" * (-a.nbytes % 4)
    doc = {
        "asset": {"version": "2.0", "generator": "crossgen"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [primitive]}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(blob)}],
    }
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(blob)
    return (
        MAGIC
        + struct.pack("<II", 2, total)
        + struct.pack("<II", len(text), _JSON)
        + text
        + struct.pack("<II", len(blob), _BIN)
        + blob
    )
