"""off.py: Object File Format reader (``OFF``, ``COFF``, ``NOFF``, ``CNOFF``; 3-D only).

Vertex lines give ``x y z`` (then ``nx ny nz`` for the N variants; colours are
ignored), face lines ``k i1 .. ik`` (0-based; trailing colour values ignored).
Polygons are fan-triangulated; a file without faces is a point cloud.
"""

from __future__ import annotations

import numpy as np

from crossgen import validate
from crossgen.formats import Raw
from crossgen.formats._text import (
    fan_triangulate,
    parse_table,
    require_text,
    split_lines,
    to_floats,
    to_ints,
)

KIND = "OFF"
KEYWORDS = (b"OFF", b"COFF", b"NOFF", b"CNOFF", b"NCOFF", b"STOFF", b"STCOFF", b"STNOFF")


def read(data: bytes, max_elements: int) -> Raw:
    """Parse OFF bytes into vertices, triangles and optional normals."""
    require_text(KIND, data)
    lines = split_lines(data.replace(b"\r", b" "))
    if not lines:
        raise ValueError(f"{KIND}: file is empty")
    head = lines[0].split()
    if head[0] not in KEYWORDS:
        raise ValueError(f"{KIND}: file does not start with an OFF keyword")
    with_normals = b"N" in head[0]
    counts_line, start = (head[1:], 1) if len(head) > 1 else (_line(lines, 1).split(), 2)
    if len(counts_line) < 2:
        raise ValueError(f"{KIND}: the counts line must give vertex and face counts")
    n_v = validate.parse_count(KIND, "vertex", counts_line[0])
    n_f = validate.parse_count(KIND, "face", counts_line[1])
    validate.check_total(KIND, n_v, n_f, max_elements)
    have = len(lines) - start
    if have < n_v + n_f:
        raise ValueError(
            f"{KIND}: header declares {n_v} vertices and {n_f} faces but the file has only "
            f"{have} data lines (truncated file)"
        )
    cols = 6 if with_normals else 3
    rows = _columns(lines[start : start + n_v], cols, "vertex")
    V, N = rows[:, :3], (rows[:, 3:6] if with_normals else None)
    if n_f == 0:
        return Raw(V, None, N)
    flat, counts = _faces(lines[start + n_v : start + n_v + n_f])
    return Raw(V, fan_triangulate(KIND, flat, counts), N)


def _line(lines: list[bytes], i: int) -> bytes:
    if i >= len(lines):
        raise ValueError(f"{KIND}: file ends after the header (truncated file)")
    return lines[i]


def _columns(lines: list[bytes], cols: int, what: str) -> np.ndarray:
    """The first ``cols`` numbers of each line, ``(len(lines), cols) float64``."""
    table = parse_table(b"\n".join(lines))
    if table is not None and table.shape[0] == len(lines) and table.shape[1] >= cols:
        return table[:, :cols]
    tokens = b" ".join(lines).split()
    if len(tokens) == cols * len(lines):
        return to_floats(KIND, what, tokens).reshape(-1, cols)
    rows = [line.split()[:cols] for line in lines]
    short = next((i for i, r in enumerate(rows) if len(r) < cols), None)
    if short is not None:
        raise ValueError(f"{KIND}: {what} {short} has fewer than {cols} numbers")
    return to_floats(KIND, what, [t for r in rows for t in r]).reshape(-1, cols)


def _faces(lines: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Flat 0-based indices and corner counts of the face lines."""
    table = parse_table(b"\n".join(lines), np.int64)
    if table is not None and table.shape[0] == len(lines) and table.shape[1] > 1:
        if (table[:, 0] == table.shape[1] - 1).all():
            return table[:, 1:].reshape(-1), table[:, 0].copy()
    tokens = b" ".join(lines).split()
    if len(tokens) == 4 * len(lines):
        table = to_ints(KIND, "face", tokens).reshape(-1, 4)
        if (table[:, 0] == 3).all():
            return table[:, 1:].reshape(-1), table[:, 0]
    rows = [line.split() for line in lines]
    counts = to_ints(KIND, "face corner count", [r[0] for r in rows])
    short = np.flatnonzero(counts > np.array([len(r) - 1 for r in rows]))
    if len(short):
        raise ValueError(f"{KIND}: face {int(short[0])} lists fewer indices than its count")
    flat = to_ints(
        KIND, "face index", [t for r, k in zip(rows, counts, strict=True) for t in r[1 : 1 + k]]
    )
    return flat, counts
