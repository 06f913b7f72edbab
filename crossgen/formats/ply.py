"""ply.py: Stanford PLY reader (ascii, binary_little_endian, binary_big_endian).

Reads the ``vertex`` element (``x y z``, optional ``nx ny nz``) and the ``face``
element's index list (``vertex_indices`` or ``vertex_index``, else its first list
property; polygons fan-triangulated). Other elements and properties are skipped.
A file without faces is a point cloud. Scalar-only elements are read with one
``np.frombuffer``; elements with lists are walked row by row by small numba kernels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np

from crossgen import validate
from crossgen.formats import Raw
from crossgen.formats._text import fan_triangulate, parse_table, require_text, to_floats

KIND = "PLY"
_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class _Property:
    name: str
    dtype: str  # item type ("f4", ...)
    count_dtype: str | None = None  # list length type, None for a scalar


@dataclass
class _Element:
    name: str
    count: int
    props: list[_Property] = field(default_factory=list)

    @property
    def has_lists(self) -> bool:
        return any(p.count_dtype for p in self.props)


def read(data: bytes, max_elements: int) -> Raw:
    """Parse PLY bytes (any of the three encodings) into vertices, faces and normals."""
    fmt, elements, body = _parse_header(data, max_elements)
    by_name = {e.name: e for e in elements}
    if "vertex" not in by_name:
        raise ValueError(f"{KIND}: header has no vertex element")
    n_faces = by_name["face"].count if "face" in by_name else 0
    validate.check_total(KIND, by_name["vertex"].count, n_faces, max_elements)
    if fmt == "ascii":
        require_text(KIND, data[body:])
        tables = _read_ascii(data[body:], elements)
    else:
        tables = _read_binary(data, body, elements, _FORMATS[fmt])
    verts = tables["vertex"]
    V = np.stack([verts[c] for c in ("x", "y", "z")], axis=1)
    N = None
    if all(c in verts for c in ("nx", "ny", "nz")):
        N = np.stack([verts[c] for c in ("nx", "ny", "nz")], axis=1)
    F = None
    if "face" in tables and by_name["face"].count > 0:
        flat, counts = tables["face"]
        F = fan_triangulate(KIND, flat, counts)
    return Raw(V, F, N)


def _parse_header(data: bytes, max_elements: int) -> tuple[str, list[_Element], int]:
    """Return ``(format, elements, offset of the body)``; counts checked against the limit."""
    if not data.startswith(b"ply"):
        raise ValueError(f"{KIND}: file does not start with 'ply'")
    end = data.find(b"end_header", 0, 1 << 20)
    if end < 0:
        raise ValueError(f"{KIND}: header has no end_header line (truncated or not a PLY file)")
    body = data.find(b"\n", end)
    body = len(data) if body < 0 else body + 1
    try:
        lines = data[:end].decode("ascii").splitlines()[1:]
    except UnicodeDecodeError:
        raise ValueError(f"{KIND}: header is not ASCII text") from None
    fmt = None
    elements: list[_Element] = []
    for line in lines:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            if words[1] not in _FORMATS:
                raise ValueError(f"{KIND}: unknown format {words[1]!r}")
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            count = validate.parse_count(KIND, f"element {words[1]}", words[2])
            validate.check_count(KIND, _plural(words[1]), count, max_elements)
            elements.append(_Element(words[1], count))
        elif words[0] == "property" and elements:
            elements[-1].props.append(_parse_property(words))
        else:
            raise ValueError(f"{KIND}: cannot parse header line {line[:60]!r}")
    if fmt is None:
        raise ValueError(f"{KIND}: header has no format line")
    return fmt, elements, body


def _plural(name: str) -> str:
    return {"vertex": "vertices", "face": "faces"}.get(name, f"{name} elements")


def _parse_property(words: list[str]) -> _Property:
    try:
        if words[1] == "list" and len(words) == 5:
            return _Property(words[4], _TYPES[words[3]], _TYPES[words[2]])
        if len(words) == 3:
            return _Property(words[2], _TYPES[words[1]])
    except KeyError as exc:
        raise ValueError(f"{KIND}: unknown property type {exc.args[0]!r}") from None
    raise ValueError(f"{KIND}: cannot parse property line {' '.join(words)[:60]!r}")


def _face_prop(element: _Element) -> int:
    """Index of the face element's vertex-index list property."""
    lists = [i for i, p in enumerate(element.props) if p.count_dtype]
    for i in lists:
        if element.props[i].name in ("vertex_indices", "vertex_index"):
            return i
    if not lists:
        raise ValueError(f"{KIND}: face element has no list property")
    return lists[0]


def _check_element(element: _Element) -> None:
    if element.name == "vertex":
        names = {p.name for p in element.props}
        missing = [c for c in "xyz" if c not in names]
        if missing:
            raise ValueError(f"{KIND}: vertex element has no {missing[0]!r} property")
        if element.has_lists:
            raise ValueError(f"{KIND}: list properties in the vertex element are not supported")
    if element.name == "face" and element.count and element.props:
        prop = element.props[_face_prop(element)]
        if prop.dtype[0] == "f":
            raise ValueError(f"{KIND}: face indices have floating-point type {prop.dtype}")


# ----------------------------------------------------------------------------- binary


def _read_binary(data: bytes, pos: int, elements: list[_Element], order: str) -> dict:
    buf = np.frombuffer(data, dtype=np.uint8)
    tables: dict = {}
    for element in elements:
        _check_element(element)
        if element.name in tables:
            break
        if not element.has_lists:
            dtype = np.dtype(
                [(f"p{i}_{p.name}", order + p.dtype) for i, p in enumerate(element.props)]
            )
            validate.check_fits(
                KIND, _plural(element.name), element.count, dtype.itemsize, len(data) - pos
            )
            rows = np.frombuffer(data, dtype=dtype, count=element.count, offset=pos)
            pos += dtype.itemsize * element.count
            if element.name == "vertex":
                tables["vertex"] = {
                    p.name: rows[f"p{i}_{p.name}"] for i, p in enumerate(element.props)
                }
        else:
            min_row = sum(np.dtype(p.count_dtype or p.dtype).itemsize for p in element.props)
            validate.check_fits(
                KIND, _plural(element.name), element.count, min_row, len(data) - pos
            )
            target = _face_prop(element) if element.name == "face" else -1
            flat, counts, pos = _walk_binary_element(buf, pos, element, order, target)
            if element.name == "face":
                tables["face"] = (flat, counts)
        if "vertex" in tables and "face" in tables:
            break
    return tables


def _walk_binary_element(
    buf: np.ndarray, pos: int, element: _Element, order: str, target: int
) -> tuple[np.ndarray, np.ndarray, int]:
    props = element.props
    is_list = np.array([p.count_dtype is not None for p in props], dtype=np.bool_)
    size = np.array([np.dtype(p.dtype).itemsize for p in props], dtype=np.int64)
    csize = np.array([np.dtype(p.count_dtype or "u1").itemsize for p in props], dtype=np.int64)
    big = order == ">"
    counts = np.zeros(element.count, dtype=np.int64)
    starts = np.zeros(element.count, dtype=np.int64)
    end = _walk_binary(buf, pos, element.count, is_list, size, csize, big, target, counts, starts)
    if end < 0:
        raise ValueError(f"{KIND}: {element.name} data is truncated")
    if target < 0:
        return counts, counts, end
    item = np.dtype(props[target].dtype)
    flat = np.zeros(int(counts.sum()), dtype=np.int64)
    _gather_binary(buf, starts, counts, item.itemsize, item.kind == "i", big, flat)
    return flat, counts, end


@numba.njit(cache=True)
def _read_uint(buf, pos, size, big):
    value = 0
    for b in range(size):
        byte = np.int64(buf[pos + (size - 1 - b if big else b)])
        value |= byte << (8 * b)
    return value


@numba.njit(cache=True)
def _walk_binary(buf, pos, n, is_list, size, csize, big, target, counts, starts):
    """Step over ``n`` rows; record the target list's length and data offset per row.

    Returns the offset after the last row, or -1 when the rows run past the buffer.
    """
    end = buf.shape[0]
    for r in range(n):
        for p in range(is_list.shape[0]):
            if is_list[p]:
                if pos + csize[p] > end:
                    return -1
                c = _read_uint(buf, pos, csize[p], big)
                pos += csize[p]
                if p == target:
                    counts[r] = c
                    starts[r] = pos
                pos += c * size[p]
            else:
                pos += size[p]
            if pos > end:
                return -1
    return pos


@numba.njit(cache=True)
def _gather_binary(buf, starts, counts, itemsize, signed, big, out):
    """Decode the integer list items at ``starts`` into ``out`` (sign-extended if signed)."""
    k = 0
    limit = np.int64(1) << (8 * itemsize - 1)
    for r in range(starts.shape[0]):
        pos = starts[r]
        for _ in range(counts[r]):
            value = _read_uint(buf, pos, itemsize, big)
            if signed and value >= limit:
                value -= 2 * limit
            out[k] = value
            k += 1
            pos += itemsize


# ----------------------------------------------------------------------------- ascii


def _read_ascii(body: bytes, elements: list[_Element]) -> dict:
    for element in elements:
        _check_element(element)
    need = sum(e.count * len(e.props) for e in elements if e.name in ("vertex", "face"))
    validate.check_fits(KIND, "values", need, 2, len(body) + 1)
    tables = _read_ascii_lines(body, elements)
    return tables if tables is not None else _read_ascii_tokens(body, elements)


def _read_ascii_lines(body: bytes, elements: list[_Element]) -> dict | None:
    """Fast path: one vertex row per line, then one ``k i1 .. ik`` face per line.

    Returns None when the file does not have that layout (the token walker then runs).
    """
    vertex = elements[0]
    face = elements[1] if len(elements) > 1 else None
    if vertex.name != "vertex" or vertex.has_lists or vertex.count == 0:
        return None
    if face is not None and (face.name != "face" or len(face.props) != 1 or not face.has_lists):
        return None
    n_f = face.count if face is not None else 0
    ends = np.flatnonzero(np.frombuffer(body, dtype=np.uint8) == 10)
    if len(ends) < vertex.count + n_f:
        return None
    split = int(ends[vertex.count - 1]) + 1
    rows = parse_table(body[:split])
    if rows is None or rows.shape != (vertex.count, len(vertex.props)):
        return None
    tables: dict = {"vertex": {p.name: rows[:, i] for i, p in enumerate(vertex.props)}}
    if n_f:
        faces = parse_table(body[split : int(ends[vertex.count + n_f - 1]) + 1], np.int64)
        if faces is None or faces.shape[0] != n_f or (faces[:, 0] != faces.shape[1] - 1).any():
            return None
        tables["face"] = (faces[:, 1:].reshape(-1), faces[:, 0].copy())
    return tables


def _read_ascii_tokens(body: bytes, elements: list[_Element]) -> dict:
    """General path: all values as one token stream, walked element by element."""
    tokens = body.split()
    values = to_floats(KIND, "element data", tokens)
    tables: dict = {}
    pos = 0
    for element in elements:
        if "vertex" in tables and "face" in tables:
            break
        n, k = element.count, len(element.props)
        if not element.has_lists:
            if pos + n * k > len(values):
                raise ValueError(f"{KIND}: {element.name} data is truncated")
            rows = values[pos : pos + n * k].reshape(n, k)
            pos += n * k
            if element.name == "vertex":
                tables["vertex"] = {p.name: rows[:, i] for i, p in enumerate(element.props)}
            continue
        target = _face_prop(element) if element.name == "face" else -1
        is_list = np.array([p.count_dtype is not None for p in element.props], dtype=np.bool_)
        counts = np.zeros(n, dtype=np.int64)
        starts = np.zeros(n, dtype=np.int64)
        pos = _walk_tokens(values, pos, n, is_list, target, counts, starts)
        if pos == -1:
            raise ValueError(f"{KIND}: {element.name} data is truncated")
        if pos == -2:
            raise ValueError(f"{KIND}: {element.name} list length is not a non-negative integer")
        if element.name == "face":
            total = int(counts.sum())
            offsets = np.repeat(starts - (np.cumsum(counts) - counts), counts)
            flat = values[offsets + np.arange(total)]
            if not np.isfinite(flat).all() or (flat != np.round(flat)).any():
                raise ValueError(f"{KIND}: face indices must be integers")
            tables["face"] = (flat.astype(np.int64), counts)
    if "vertex" not in tables:
        raise ValueError(f"{KIND}: vertex data is truncated")
    return tables


@numba.njit(cache=True)
def _walk_tokens(values, pos, n, is_list, target, counts, starts):
    """Token version of :func:`_walk_binary`: -1 when truncated, -2 for a bad list length."""
    end = values.shape[0]
    for r in range(n):
        for p in range(is_list.shape[0]):
            if pos >= end:
                return -1
            if is_list[p]:
                c = values[pos]
                if not (c >= 0) or c != np.floor(c):
                    return -2
                pos += 1
                if p == target:
                    counts[r] = np.int64(c)
                    starts[r] = pos
                pos += np.int64(c)
            else:
                pos += 1
    if pos > end:
        return -1
    return pos
