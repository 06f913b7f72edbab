"""points.py: point-cloud readers: XYZ text, NPY arrays and NPZ archives.

XYZ: one point per line, ``x y z`` or ``x y z nx ny nz`` (spaces, tabs or commas;
``#`` comments). NPY: an ``(n, 3)`` or ``(n, 6)`` array (positions, then normals).
NPZ: ``points`` or ``vertices``, optional ``normals`` and ``faces`` (a mesh when
``faces`` is present). Array headers are read first, so a declared shape above the
element limit or beyond the file's size is rejected before any data is read.
"""

from __future__ import annotations

import io
import math
import tokenize
import zipfile

import numpy as np

from crossgen import validate
from crossgen.formats import Raw
from crossgen.formats._text import parse_table, require_text, split_lines, to_floats

NPY_MAGIC = b"\x93NUMPY"


def read_xyz(data: bytes, max_elements: int) -> Raw:
    """Parse XYZ text (3 or 6 numbers per line)."""
    kind = "XYZ"
    require_text(kind, data)
    lines = split_lines(data.replace(b",", b" ").replace(b"\r", b" "))
    if not lines:
        raise ValueError(f"{kind}: file holds no points (empty input)")
    validate.check_count(kind, "points", len(lines), max_elements)
    cols = len(lines[0].split())
    if cols not in (3, 6):
        raise ValueError(f"{kind}: line 1 has {cols} numbers; each line needs 3 (x y z) or 6")
    table = parse_table(b"\n".join(lines))
    if table is not None and table.shape == (len(lines), cols):
        return Raw(table[:, :3], None, table[:, 3:] if cols == 6 else None)
    tokens = b" ".join(lines).split()
    if len(tokens) != cols * len(lines):
        bad = next(i for i, line in enumerate(lines) if len(line.split()) != cols)
        raise ValueError(
            f"{kind}: point {bad + 1} has {len(lines[bad].split())} numbers, the first has {cols}"
        )
    table = to_floats(kind, "point", tokens).reshape(-1, cols)
    return Raw(table[:, :3], None, table[:, 3:] if cols == 6 else None)


def read_npy(data: bytes, max_elements: int) -> Raw:
    """Parse an NPY file holding an ``(n, 3)`` or ``(n, 6)`` numeric array."""
    kind = "NPY"
    table = _load_npy(kind, io.BytesIO(data), len(data), max_elements, what="array")
    if table.ndim != 2 or table.shape[1] not in (3, 6):
        raise ValueError(f"{kind}: array must have shape (n, 3) or (n, 6), got {table.shape}")
    return Raw(table[:, :3], None, table[:, 3:] if table.shape[1] == 6 else None)


def read_npz(data: bytes, max_elements: int) -> Raw:
    """Parse an NPZ archive with ``points``/``vertices`` and optional ``normals``, ``faces``."""
    kind = "NPZ"
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        names = {n.removesuffix(".npy"): n for n in archive.namelist()}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise ValueError(f"{kind}: not a readable zip archive ({exc})") from None
    key = "points" if "points" in names else "vertices" if "vertices" in names else None
    if key is None:
        raise ValueError(f"{kind}: archive has no 'points' or 'vertices' array")
    arrays = {}
    for name in (key, "normals", "faces"):
        if name in names:
            arrays[name] = _member(kind, archive, names[name], max_elements)
    points = arrays[key]
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{kind}: '{key}' must have shape (n, 3), got {points.shape}")
    return Raw(points, arrays.get("faces"), arrays.get("normals"))


def _member(kind: str, archive: zipfile.ZipFile, name: str, max_elements: int) -> np.ndarray:
    try:
        info = archive.getinfo(name)
        with archive.open(info) as stream:
            return _load_npy(kind, stream, info.file_size, max_elements, what=repr(name))
    except (zipfile.BadZipFile, OSError, EOFError, RuntimeError, NotImplementedError) as exc:
        raise ValueError(f"{kind}: member {name!r} cannot be read ({exc})") from None


def _load_npy(kind: str, stream, size: int, max_elements: int, what: str) -> np.ndarray:
    """Read one NPY array, checking its header's shape against the limit and ``size`` first."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(stream)
        read_header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
        shape, fortran, dtype = read_header(stream)
    except (ValueError, OSError, EOFError, SyntaxError, TypeError, tokenize.TokenError) as exc:
        raise ValueError(f"{kind}: {what} has no valid NPY header ({_first_line(exc)})") from None
    if dtype.hasobject or dtype.kind not in "iufb":
        raise ValueError(f"{kind}: {what} has dtype {dtype}, not a plain numeric type")
    rows = shape[0] if shape else 1
    validate.check_count(kind, "rows", rows, max_elements)
    n_items = math.prod(shape)
    if n_items > 6 * max_elements:  # at most 6 columns (points and normals) per element
        raise ValueError(
            f"{kind}: {what} declares {n_items} values, more than the limit of {6 * max_elements}"
        )
    validate.check_fits(kind, "values", n_items, dtype.itemsize, size - stream.tell())
    raw = stream.read(n_items * dtype.itemsize)
    if len(raw) < n_items * dtype.itemsize:
        raise ValueError(f"{kind}: {what} data is truncated")
    order = "F" if fortran else "C"
    return np.frombuffer(raw, dtype=dtype, count=n_items).reshape(shape, order=order)


def _first_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:120]
