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
from crossgen.formats._text import fan_triangulate, require_text, to_floats, to_ints

KIND = "OBJ"
_NOT_VERTEX_REF = re.compile(rb"/\S*")
_NOT_NORMAL_REF = re.compile(rb"[^\s/]*/[^\s/]*/")


def read(data: bytes, max_elements: int) -> Raw:
    """Parse OBJ bytes into vertices, triangles and optional per-vertex normals."""
    require_text(KIND, data)
    if b"\t" in data or b"\r" in data:
        data = data.replace(b"\t", b" ").replace(b"\r", b" ")
    lines = data.split(b"\n")
    heads = np.array([line[:3] for line in lines], dtype="S3")
    is_v = np.char.startswith(heads, b"v ")
    is_vn = heads == b"vn "
    is_f = np.char.startswith(heads, b"f ")
    n_v, n_f = int(is_v.sum()), int(is_f.sum())
    validate.check_total(KIND, n_v, n_f, max_elements)
    if n_v == 0:
        raise ValueError(f"{KIND}: no vertex ('v x y z') lines found")
    lines_v = [lines[i] for i in np.flatnonzero(is_v)]
    V = _rows(lines_v, "vertex")
    N = None
    vn = None
    if is_vn.any():
        vn = _rows([lines[i] for i in np.flatnonzero(is_vn)], "normal")
    if n_f == 0:
        if vn is not None and len(vn) == len(V):
            N = vn
        return Raw(V, None, N)
    f_at = np.flatnonzero(is_f)
    bodies = [lines[i][2:] for i in f_at]
    text = b"\n".join(bodies)
    vtext = _NOT_VERTEX_REF.sub(b"", text) if b"/" in text else text
    tokens = vtext.split()
    if len(tokens) == 3 * n_f:
        counts = np.full(n_f, 3, dtype=np.int64)
    else:
        counts = np.array([len(b.split()) for b in bodies], dtype=np.int64)
    idx = to_ints(KIND, "face index", tokens)
    v_before = np.cumsum(is_v)[f_at]
    idx = _resolve(idx, counts, v_before, n_v, "vertex")
    F = fan_triangulate(KIND, idx, counts)
    if vn is not None and text.count(b"/") == 2 * len(tokens):
        nref = _NOT_NORMAL_REF.sub(b"", text).split()
        if len(nref) == len(tokens):
            nidx = to_ints(KIND, "normal index", nref)
            nidx = _resolve(nidx, counts, np.cumsum(is_vn)[f_at], len(vn), "normal")
            N = _scatter_normals(len(V), idx, vn[nidx])
    return Raw(V, F, N)


def _rows(lines: list[bytes], what: str) -> np.ndarray:
    """First three numbers after the keyword of each line, ``(len(lines), 3) float64``."""
    text = b" ".join(line.split(b" ", 1)[1] if b" " in line else b"" for line in lines)
    tokens = text.split()
    if len(tokens) == 3 * len(lines):
        return to_floats(KIND, what, tokens).reshape(-1, 3)
    rows = [line.split()[1:4] for line in lines]
    short = next((i for i, r in enumerate(rows) if len(r) < 3), None)
    if short is not None:
        raise ValueError(f"{KIND}: {what} {short + 1} has fewer than 3 coordinates")
    return to_floats(KIND, what, [t for r in rows for t in r]).reshape(-1, 3)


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
