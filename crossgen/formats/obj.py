"""obj.py: Wavefront OBJ reader (``v``, ``vn``, ``f`` with ``a``, ``a/b``, ``a//c``, ``a/b/c``).

Negative (relative) indices are resolved against the vertices defined so far;
polygons are fan-triangulated. Other statements (``vt``, ``o``, ``g``, ``usemtl``,
``l``, ...) are ignored. Per-vertex normals come from the ``vn`` entries that the
face corners reference (averaged per vertex), or from ``vn`` in vertex order for a
point cloud with as many normals as vertices.
"""

from __future__ import annotations

import re

import numpy as np

from crossgen import validate
from crossgen.formats import Raw
from crossgen.formats._text import (
    fan_triangulate,
    parse_table,
    require_text,
    select_lines,
    to_floats,
    to_ints,
)

KIND = "OBJ"
_NOT_VERTEX_REF = re.compile(rb"/\S*")
_NOT_NORMAL_REF = re.compile(rb"[^\s/]*/[^\s/]*/")
_COMMENT = re.compile(rb"#[^\n]*")


def read(data: bytes, max_elements: int) -> Raw:
    """Parse OBJ bytes into vertices, triangles and optional per-vertex normals."""
    require_text(KIND, data)
    if b"\t" in data or b"\r" in data:
        data = data.replace(b"\t", b" ").replace(b"\r", b" ")
    if not data.endswith(b"\n"):
        data += b"\n"
    buf = np.frombuffer(data, dtype=np.uint8)
    ends = np.flatnonzero(buf == 10)  # the newline closing each line
    starts = np.concatenate([[0], ends[:-1] + 1])
    padded = np.concatenate([buf, np.zeros(3, dtype=np.uint8)])
    c0, c1, c2 = padded[starts], padded[starts + 1], padded[starts + 2]
    is_v = (c0 == ord("v")) & (c1 == ord(" "))
    is_vn = (c0 == ord("v")) & (c1 == ord("n")) & (c2 == ord(" "))
    is_f = (c0 == ord("f")) & (c1 == ord(" "))
    n_v, n_f = int(is_v.sum()), int(is_f.sum())
    validate.check_total(KIND, n_v, n_f, max_elements)
    if n_v == 0:
        raise ValueError(f"{KIND}: no vertex ('v x y z') lines found")
    V = _rows(select_lines(data, starts, ends, is_v), n_v, "vertex")
    vn = None
    if is_vn.any():
        vn = _rows(select_lines(data, starts, ends, is_vn), int(is_vn.sum()), "normal")
    if n_f == 0:
        return Raw(V, None, vn if vn is not None and len(vn) == n_v else None)
    text = select_lines(data, starts, ends, is_f)
    if b"#" in text:  # trailing comments on face lines
        text = _COMMENT.sub(b"", text)
    vtext = _NOT_VERTEX_REF.sub(b"", text) if b"/" in text else text
    idx, counts = _polygons(vtext, n_f)
    f_at = np.flatnonzero(is_f)
    idx = _resolve(idx, counts, np.cumsum(is_v)[f_at], n_v, "vertex")
    F = fan_triangulate(KIND, idx, counts)
    N = None
    if vn is not None and text.count(b"/") == 2 * len(idx):
        nidx, ncounts = _polygons(_NOT_NORMAL_REF.sub(b"", text), n_f)
        if np.array_equal(ncounts, counts):
            nidx = _resolve(nidx, counts, np.cumsum(is_vn)[f_at], len(vn), "normal")
            N = _scatter_normals(len(V), idx, vn[nidx])
    return Raw(V, F, N)


def _rows(blob: bytes, n: int, what: str) -> np.ndarray:
    """The three numbers after the keyword of each of the ``n`` lines, ``(n, 3) float64``."""
    if b"#" in blob:  # trailing comments
        blob = _COMMENT.sub(b"", blob)
    table = parse_table(blob, usecols=(1, 2, 3))
    if table is not None and table.shape[0] == n:
        return table
    rows = [line.split()[1:4] for line in blob.split(b"\n")[:n]]
    short = next((i for i, r in enumerate(rows) if len(r) < 3), None)
    if short is not None:
        raise ValueError(f"{KIND}: {what} {short + 1} has fewer than 3 coordinates")
    return to_floats(KIND, what, [t for r in rows for t in r]).reshape(-1, 3)


def _polygons(blob: bytes, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices and corner counts of the ``n`` ``f`` lines in ``blob``."""
    width = len(blob[: blob.find(b"\n")].split())
    table = parse_table(blob, np.int64, usecols=range(1, width)) if width > 1 else None
    if table is not None and table.shape[0] == n:
        return table.reshape(-1), np.full(n, width - 1, dtype=np.int64)
    lines = [line.split()[1:] for line in blob.split(b"\n")[:n]]
    counts = np.array([len(line) for line in lines], dtype=np.int64)
    return to_ints(KIND, "face index", [t for line in lines for t in line]), counts


def _resolve(
    idx: np.ndarray, counts: np.ndarray, before: np.ndarray, total: int, what: str
) -> np.ndarray:
    """OBJ indices (1-based or negative) -> 0-based; ``before``: entries defined before a face."""
    if (idx == 0).any():
        raise ValueError(f"{KIND}: face {what} index 0 is invalid (OBJ indices start at 1)")
    out = idx - 1
    neg = idx < 0
    if neg.any():
        out = np.where(neg, np.repeat(before, counts) + idx, out)
    bad = (out < 0) | (out >= total)
    if bad.any():
        raise ValueError(
            f"{KIND}: face {what} index {int(idx[np.argmax(bad)])} out of range for {total} "
            f"{what} entries"
        )
    return out


def _scatter_normals(n: int, vidx: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Average the normals referenced at each vertex's corners, ``(n, 3) float64``."""
    return np.stack([np.bincount(vidx, weights=normals[:, k], minlength=n) for k in range(3)], 1)
