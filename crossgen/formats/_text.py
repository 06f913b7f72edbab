"""_text.py: helpers shared by the text readers (OBJ, OFF, PLY ascii, STL ascii, XYZ)."""

from __future__ import annotations

import io as pyio
from collections.abc import Sequence

import numpy as np


def require_text(kind: str, data: bytes) -> None:
    """Reject data holding NUL bytes: a text format cannot contain them."""
    if b"\x00" in data:
        raise ValueError(f"{kind}: file contains binary data, not {kind} text")


def to_floats(kind: str, what: str, tokens: list) -> np.ndarray:
    """Parse byte-string tokens as ``float64``; a bad token is a one-line ``ValueError``."""
    try:
        return np.array(tokens, dtype=np.float64)
    except ValueError:
        bad = next(t for t in tokens if not is_float(t))
        raise ValueError(f"{kind}: {what}: {_show(bad)} is not a number") from None


def to_ints(kind: str, what: str, tokens: list) -> np.ndarray:
    """Parse byte-string tokens as ``int64``; a bad token is a one-line ``ValueError``."""
    try:
        return np.array(tokens, dtype=np.int64)
    except (ValueError, OverflowError):
        bad = next(t for t in tokens if not _is_int(t))
        raise ValueError(f"{kind}: {what}: {_show(bad)} is not an integer") from None


def is_float(token: bytes) -> bool:
    """True when ``token`` parses as a float."""
    try:
        float(token)
    except ValueError:
        return False
    return True


def _is_int(token: bytes) -> bool:
    try:
        value = int(token)
    except ValueError:
        return False
    return -(2**63) <= value < 2**63


def _show(token: bytes) -> str:
    text = token.decode("utf-8", "replace") if isinstance(token, bytes) else str(token)
    return repr(text[:30])


def fan_triangulate(kind: str, flat: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Split polygons into triangle fans.

    Parameters
    ----------
    flat : (sum(counts),) int64
        Vertex indices of all polygons, one after the other.
    counts : (p,) int64
        Corners per polygon; each must be at least 3.

    Returns
    -------
    (sum(counts - 2), 3) int64
        Triangles ``(c0, cj, cj+1)`` of each polygon, in polygon order.
    """
    counts = np.asarray(counts, dtype=np.int64)
    if len(counts) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if counts.min() < 3:
        i = int(np.argmax(counts < 3))
        raise ValueError(f"{kind}: face {i} has {int(counts[i])} corners, fewer than 3")
    if len(flat) != int(counts.sum()):
        raise ValueError(f"{kind}: face index lists are truncated")
    if (counts == 3).all():
        return flat.reshape(-1, 3)
    starts = np.cumsum(counts) - counts
    n_tri = counts - 2
    first = np.repeat(starts, n_tri)
    # j-th triangle of a polygon uses corners j+1 and j+2
    j = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    tri = np.stack([flat[first], flat[first + j + 1], flat[first + j + 2]], axis=1)
    return tri


def split_lines(data: bytes) -> list[bytes]:
    """Lines of ``data`` with comments (``#`` to end of line) removed and blank lines dropped."""
    lines = data.split(b"\n")
    if b"#" in data:
        lines = [line.split(b"#", 1)[0] for line in lines]
    return [line for line in lines if line.strip()]


def parse_table(
    blob: bytes, dtype: type = np.float64, usecols: Sequence[int] | None = None
) -> np.ndarray | None:
    """Rows of whitespace-separated numbers, all of one length, as a 2-D array (C speed).

    ``usecols`` picks columns (the others are not converted, so a keyword column such
    as OBJ's ``v`` can be skipped). Returns None when the rows differ in length or a
    value does not parse, so the caller can fall back to a slower path that names the
    offending value.
    """
    if not blob.strip():
        return None
    try:
        return np.loadtxt(pyio.BytesIO(blob), dtype=dtype, ndmin=2, comments=None, usecols=usecols)
    except ValueError:
        return None


def select_lines(data: bytes, starts: np.ndarray, ends: np.ndarray, mask: np.ndarray) -> bytes:
    """The selected lines of ``data`` (each with its newline), joined in file order.

    Parameters
    ----------
    starts, ends : (l,) int64
        Offset of each line's first byte and of its terminating newline.
    mask : (l,) bool
        Lines to keep; contiguous runs are copied as one slice each.
    """
    sel = np.flatnonzero(mask)
    if len(sel) == 0:
        return b""
    breaks = np.flatnonzero(np.diff(sel) != 1)
    first = sel[np.concatenate([[0], breaks + 1])]
    last = sel[np.concatenate([breaks, [len(sel) - 1]])]
    return b"".join(data[a : b + 1] for a, b in zip(starts[first], ends[last], strict=True))
