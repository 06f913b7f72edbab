"""validate.py: input checks shared by every reader and by the public entry points.

Every check raises ``ValueError`` with one readable line that starts with the
file kind (``"PLY: ..."``, ``"points: ..."``) and names the problem. Counts
read from headers are checked *before* anything is allocated for them, so a
file that claims a billion vertices costs nothing.
"""

from __future__ import annotations

import warnings

import numpy as np

#: Default limit on vertices + faces accepted from one input.
MAX_ELEMENTS = 5_000_000

#: Faces whose area is below this fraction of the squared bounding-box diagonal are degenerate.
DEGENERATE_AREA = 1e-14


def check_limit(max_elements: int) -> int:
    """Return ``max_elements`` as an int, or raise if it is not a positive integer."""
    if isinstance(max_elements, bool) or not isinstance(max_elements, int | np.integer):
        raise ValueError(f"max_elements must be an integer, not {max_elements!r}")
    if max_elements < 1:
        raise ValueError(f"max_elements must be positive, not {max_elements}")
    return int(max_elements)


def parse_count(kind: str, what: str, token: object) -> int:
    """Parse a header count (a non-negative integer) from ``token``.

    Parameters
    ----------
    kind : str
        File kind for the message, e.g. ``"PLY"``.
    what : str
        What is counted, e.g. ``"vertices"``.
    token : bytes, str or int
        The raw header value.
    """
    if isinstance(token, bytes):
        token = token.decode("ascii", "replace")
    text = str(token).strip()
    try:
        value = int(text)
    except ValueError:
        raise ValueError(
            f"{kind}: {what} count {text[:40]!r} is not a non-negative integer"
        ) from None
    if value < 0:
        raise ValueError(f"{kind}: {what} count {value} is negative")
    return value


def check_count(kind: str, what: str, count: int, max_elements: int) -> None:
    """Reject a declared ``count`` of ``what`` above ``max_elements``."""
    if count > max_elements:
        raise ValueError(
            f"{kind}: header declares {count} {what}, more than the limit of {max_elements}"
        )


def check_total(kind: str, n_vertices: int, n_faces: int, max_elements: int) -> None:
    """Reject ``n_vertices + n_faces`` above ``max_elements`` (each is checked too)."""
    check_count(kind, "vertices", n_vertices, max_elements)
    check_count(kind, "faces", n_faces, max_elements)
    if n_vertices + n_faces > max_elements:
        raise ValueError(
            f"{kind}: header declares {n_vertices} vertices and {n_faces} faces, "
            f"more than the limit of {max_elements} elements"
        )


def check_fits(kind: str, what: str, count: int, min_bytes: int, available: int) -> None:
    """Reject a header whose ``count`` items of at least ``min_bytes`` each exceed the file.

    Parameters
    ----------
    count : int
        Declared number of items.
    min_bytes : int
        The fewest bytes one item can take.
    available : int
        Bytes left in the file after the header.
    """
    if count * min_bytes > available:
        most = available // max(min_bytes, 1)
        raise ValueError(
            f"{kind}: header declares {count} {what} but the file can hold at most {most} "
            f"(truncated or corrupt file)"
        )


def validate_points(points: np.ndarray, kind: str = "points") -> np.ndarray:
    """Check vertex positions and return them as ``(n, 3) float64``.

    Parameters
    ----------
    points : (n, 3) array_like
        Positions; must be non-empty and finite.
    kind : str
        Prefix of the error message.
    """
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{kind}: points must be an (n, 3) array, got shape {p.shape}")
    if len(p) == 0:
        raise ValueError(f"{kind}: no vertices or points (empty input)")
    if not np.issubdtype(p.dtype, np.number) or np.issubdtype(p.dtype, np.complexfloating):
        raise ValueError(f"{kind}: points must be real numbers, got dtype {p.dtype}")
    p = p.astype(np.float64, copy=False)
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{kind}: {int(bad.sum())} vertices have NaN or infinite coordinates "
            f"(first at index {int(np.argmax(bad))})"
        )
    return p


def validate_normals(normals: np.ndarray | None, n: int, kind: str = "points") -> np.ndarray | None:
    """Check optional per-point normals and return them as unit ``(n, 3) float64``.

    Zero-length normals stay zero; NaN or infinite ones are an error.
    """
    if normals is None:
        return None
    q = np.asarray(normals)
    if q.shape != (n, 3):
        raise ValueError(f"{kind}: normals must have shape ({n}, 3), got {q.shape}")
    if not np.issubdtype(q.dtype, np.number):
        raise ValueError(f"{kind}: normals must be real numbers, got dtype {q.dtype}")
    q = q.astype(np.float64, copy=False)
    if not np.isfinite(q).all():
        raise ValueError(f"{kind}: normals contain NaN or infinite values")
    length = np.linalg.norm(q, axis=1, keepdims=True)
    return np.divide(q, length, out=np.zeros_like(q), where=length > 0)


def validate_faces(faces: np.ndarray, n_vertices: int, kind: str = "mesh") -> np.ndarray:
    """Check triangle indices and return them as ``(f, 3) int64``.

    Parameters
    ----------
    faces : (f, 3) array_like of int
        Zero-based vertex indices.
    n_vertices : int
        Number of vertices the indices refer to.
    """
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"{kind}: faces must be an (f, 3) array, got shape {f.shape}")
    if f.dtype.kind == "f":
        if not np.isfinite(f).all() or (f != np.round(f)).any():
            raise ValueError(f"{kind}: face indices must be integers")
    elif f.dtype.kind not in "iub" and len(f):
        raise ValueError(f"{kind}: face indices must be integers, got dtype {f.dtype}")
    f = f.astype(np.int64, copy=False)
    if len(f) == 0:
        return f.reshape(0, 3)
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= n_vertices:
        bad = lo if lo < 0 else hi
        raise ValueError(f"{kind}: face index {bad} out of range for {n_vertices} vertices")
    return f


def drop_degenerate_faces(V: np.ndarray, F: np.ndarray, kind: str = "mesh") -> np.ndarray:
    """Remove faces with a repeated index or (near) zero area, warning with the count.

    Parameters
    ----------
    V : (n, 3) float64
    F : (f, 3) int64

    Returns
    -------
    (g, 3) int64
        The faces kept, in their original order; unreferenced vertices are kept in ``V``.
    """
    if len(F) == 0:
        return F
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    diag2 = float(np.sum((V.max(axis=0) - V.min(axis=0)) ** 2))
    flat = np.linalg.norm(cross, axis=1) <= 2.0 * DEGENERATE_AREA * diag2
    bad = repeated | flat
    n_bad = int(bad.sum())
    if n_bad:
        warnings.warn(
            f"{kind}: dropped {n_bad} degenerate faces of {len(F)} "
            f"({int(repeated.sum())} with a repeated vertex, {int((flat & ~repeated).sum())} "
            f"with zero area)",
            stacklevel=3,
        )
        F = F[~bad]
    return F


def validate_mesh(
    V: np.ndarray, F: np.ndarray | None, kind: str = "mesh"
) -> tuple[np.ndarray, np.ndarray | None]:
    """Check a mesh (or a point cloud when ``F`` is None); drop degenerate faces.

    Returns ``(V (n, 3) float64, F (g, 3) int64 | None)``. A mesh whose faces are all
    degenerate is an error; a file with vertices and no faces is a point cloud.
    """
    V = validate_points(V, kind)
    if F is None:
        return V, None
    F = validate_faces(F, len(V), kind)
    if len(F) == 0:
        return V, None
    F = drop_degenerate_faces(V, F, kind)
    if len(F) == 0:
        raise ValueError(f"{kind}: every face is degenerate (zero area or repeated vertex)")
    return V, F
