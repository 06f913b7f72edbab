"""stl.py: STL reader (binary and ascii); coincident corners are merged into shared vertices."""

from __future__ import annotations

import re

import numpy as np

from crossgen import validate
from crossgen.formats import Raw
from crossgen.formats._text import parse_table, require_text, to_floats

KIND = "STL"
_VERTEX = re.compile(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)")
_VERTEX_LINE = re.compile(rb"vertex([^\n]*)")
_TRIANGLE = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attr", "<u2")])


def is_binary(data: bytes) -> bool:
    """True when the size matches the triangle count of a binary STL header."""
    if len(data) < 84:
        return False
    return len(data) == 84 + 50 * int.from_bytes(data[80:84], "little")


def read(data: bytes, max_elements: int) -> Raw:
    """Parse STL bytes (binary when the size matches its header, else ascii)."""
    if not is_binary(data) and data.lstrip()[:5].lower() == b"solid":
        corners = _read_ascii(data, max_elements)
    else:
        corners = _read_binary(data, max_elements)
    V, F = merge_corners(corners)
    return Raw(V, F, None)


def _read_binary(data: bytes, max_elements: int) -> np.ndarray:
    if len(data) < 84:
        raise ValueError(f"{KIND}: binary file shorter than its 84-byte header (truncated file)")
    n = int.from_bytes(data[80:84], "little")
    validate.check_count(KIND, "faces", n, max_elements)
    validate.check_fits(KIND, "faces", n, 50, len(data) - 84)
    if n == 0:
        raise ValueError(f"{KIND}: file holds no triangles")
    tri = np.frombuffer(data, dtype=_TRIANGLE, count=n, offset=84)
    return tri["corners"].reshape(-1, 3).astype(np.float64)


def _read_ascii(data: bytes, max_elements: int) -> np.ndarray:
    require_text(KIND, data)
    n_corners = data.count(b"vertex")
    validate.check_count(KIND, "faces", n_corners // 3, max_elements)
    lines = _VERTEX_LINE.findall(data)
    table = parse_table(b"\n".join(lines))
    if table is not None and table.shape == (n_corners, 3) and n_corners % 3 == 0:
        return table
    found = _VERTEX.findall(data)  # slow path, for the error message
    if not found:
        raise ValueError(f"{KIND}: no 'vertex x y z' lines found")
    if len(found) % 3 or len(found) != n_corners:
        raise ValueError(f"{KIND}: facets must have exactly 3 vertices (truncated or corrupt file)")
    return to_floats(KIND, "vertex", [t for row in found for t in row]).reshape(-1, 3)


def merge_corners(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical corner positions.

    Parameters
    ----------
    corners : (3 f, 3) float64
        Triangle corners, three per face.

    Returns
    -------
    V : (n, 3) float64
        Unique positions (-0.0 and 0.0 are the same).
    F : (f, 3) int64
    """
    corners = np.ascontiguousarray(corners + 0.0)  # turns -0.0 into 0.0
    bits = corners.view(np.uint64)  # (3 f, 3)
    # hash the bit patterns (multiplications wrap mod 2^64), merge equal hashes, then
    # verify: a hash collision between different corners falls back to exact rows
    key = _mix64(_mix64(_mix64(bits[:, 0]) ^ bits[:, 1]) ^ bits[:, 2])
    order = np.argsort(key)
    sorted_key = key[order]
    new = np.concatenate([[True], sorted_key[1:] != sorted_key[:-1]])
    inverse = np.zeros(len(key), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    first = order[new]  # one representative corner per distinct key
    if not np.array_equal(bits[first][inverse], bits):
        rows = bits.view(np.dtype((np.void, 24))).ravel()
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    return corners[first], inverse.reshape(-1, 3).astype(np.int64)


def _mix64(h: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser: every input bit affects every output bit."""
    h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return h ^ (h >> np.uint64(31))
