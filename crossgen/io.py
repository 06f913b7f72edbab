"""io.py: load meshes and point clouds from files or bytes; write PLY, OBJ, NPZ and GLB.

Readers (one module each in :mod:`crossgen.formats`): OBJ, PLY (ascii and binary,
mesh or point cloud), OFF, STL (ascii and binary), GLB, XYZ, NPY, NPZ. The format is
sniffed from the first bytes and falls back to the file extension. Every input is
validated by :mod:`crossgen.validate`; bad input raises ``ValueError`` with one
readable line that names the format and the problem. All writers are atomic: the
file is written under a temporary name in the same folder, then renamed.
"""

from __future__ import annotations

import os
import struct
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crossgen import validate
from crossgen.formats import Raw, glb, obj, off, ply, points, stl
from crossgen.formats._text import is_float

FORMATS = ("obj", "ply", "off", "stl", "glb", "xyz", "npy", "npz")
_EXTENSIONS = {f".{f}": f for f in FORMATS}
_READERS: dict[str, Callable[[bytes, int], Raw]] = {
    "obj": obj.read,
    "ply": ply.read,
    "off": off.read,
    "stl": stl.read,
    "glb": glb.read,
    "xyz": points.read_xyz,
    "npy": points.read_npy,
    "npz": points.read_npz,
}
#: Bytes accepted per element before a file is refused unread (text formats are ~30-60).
BYTES_PER_ELEMENT = 256


class InputNotFoundError(FileNotFoundError, ValueError):
    """The input path does not exist (both a ``FileNotFoundError`` and a ``ValueError``)."""


@dataclass
class Shape:
    """A loaded mesh or point cloud.

    Attributes
    ----------
    vertices : (n, 3) float64
        Finite positions.
    faces : (f, 3) int64 or None
        Triangles indexing ``vertices`` (degenerate ones dropped); None for a point cloud.
    normals : (n, 3) float64 or None
        Unit per-vertex normals when the file has them.
    format : str
        The format read, one of :data:`FORMATS`.
    """

    vertices: np.ndarray
    faces: np.ndarray | None = None
    normals: np.ndarray | None = None
    format: str = ""

    @property
    def is_mesh(self) -> bool:
        """True when the shape has at least one triangle."""
        return self.faces is not None and len(self.faces) > 0


def sniff_format(data: bytes, name: str = "") -> str:
    """The format of ``data`` from its first bytes, else from the extension of ``name``.

    Returns one of :data:`FORMATS`; raises ``ValueError`` when neither tells.
    """
    head = data[:4096]
    if head[:4] == glb.MAGIC:
        return "glb"
    if head[:3] == b"ply" and head[3:4] in (b"\n", b"\r"):
        return "ply"
    if head[:6] == points.NPY_MAGIC:
        return "npy"
    if head[:4] in (b"PK\x03\x04", b"PK\x05\x06"):
        return "npz"
    if stl.is_binary(data):
        return "stl"
    text_kind = None if b"\x00" in head else _sniff_text(head)
    if text_kind:
        return text_kind
    ext = Path(name).suffix.lower()
    if ext in _EXTENSIONS:
        return _EXTENSIONS[ext]
    label = f"{name}: " if name else ""
    raise ValueError(
        f"{label}unknown format; expected OBJ, PLY, OFF, STL, GLB (meshes) or "
        f"PLY, XYZ, NPY, NPZ (point clouds)"
    )


def _sniff_text(head: bytes) -> str | None:
    lines = [line.strip() for line in head.split(b"\n")[:-1] or [head]]
    lines = [line for line in lines if line and not line.startswith(b"#")]
    if not lines:
        return None
    first = lines[0].split()[0]
    if first in off.KEYWORDS:
        return "off"
    if first.lower() == b"solid" and b"facet" in head:
        return "stl"
    if any(line.split()[0] in (b"v", b"vn", b"vt", b"f", b"o", b"g", b"mtllib") for line in lines):
        return "obj"
    words = lines[0].replace(b",", b" ").split()
    if len(words) in (3, 6) and all(is_float(w) for w in words):
        return "xyz"
    return None


def load(path: str | os.PathLike, *, max_elements: int = validate.MAX_ELEMENTS) -> Shape:
    """Read a mesh or point cloud file.

    Parameters
    ----------
    path : str or PathLike
        Input file; its format is sniffed from the content, else taken from the extension.
    max_elements : int
        Most vertices + faces accepted; larger inputs are refused before they are read.

    Returns
    -------
    Shape
    """
    limit = validate.check_limit(max_elements)
    p = Path(path)
    if not p.exists():
        raise InputNotFoundError(f"input file not found: {p}")
    if p.is_dir():
        raise ValueError(f"{p} is a directory, not a mesh or point-cloud file")
    size = p.stat().st_size
    if size > BYTES_PER_ELEMENT * limit:
        raise ValueError(
            f"{p.name}: file of {size} bytes is too large for the limit of {limit} elements"
        )
    return load_bytes(p.read_bytes(), p.name, max_elements=limit)


def load_bytes(data: bytes, name: str = "", *, max_elements: int = validate.MAX_ELEMENTS) -> Shape:
    """Read a mesh or point cloud from the bytes of a file.

    ``name`` (a file name) is used for its extension when the content does not tell
    the format, and in error messages.
    """
    limit = validate.check_limit(max_elements)
    if not data or (len(data) <= 65536 and not data.strip()):
        raise ValueError(f"{name or 'input'}: file is empty")
    fmt = sniff_format(data, name)
    kind = fmt.upper()
    try:
        raw = _READERS[fmt](bytes(data), limit)
    except ValueError as exc:  # a reader's own message starts with the kind
        message = " ".join(str(exc).split())
        if message.startswith(f"{kind}: "):
            raise
        raise ValueError(f"{kind}: corrupt file ({message[:100]})") from None
    except (IndexError, KeyError, struct.error, OverflowError, UnicodeDecodeError) as exc:
        detail = " ".join(str(exc).split())[:100]
        raise ValueError(f"{kind}: corrupt file ({type(exc).__name__}: {detail})") from None
    V, F = validate.validate_mesh(raw.vertices, raw.faces, kind)
    N = validate.validate_normals(raw.normals, len(V), kind)
    return Shape(V, F, N, fmt)


def atomic_write(path: str | os.PathLike, write: Callable, *, to_path: bool = False) -> None:
    """Write ``path`` atomically through a temporary file beside it, then rename it over.

    The one atomic writer of the project's files: readers never see a partial file,
    and a failed ``write`` leaves no temporary file behind.

    Parameters
    ----------
    path : str or os.PathLike
        The file to (re)place; its folder must exist.
    write : callable
        ``write(fileobj)`` gets the temporary file opened for binary writing; with
        ``to_path``, ``write(tmp_path)`` gets the temporary file's path instead (for
        writers that only take a path). That path ends with ``path``'s suffix, so
        writers that add a missing extension (``np.savez``) keep it.
    to_path : bool
        Pass a path rather than a file object to ``write``.
    """
    target = Path(path)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=f".tmp{target.suffix}", dir=target.parent
    )
    try:
        if to_path:
            os.close(fd)
            write(tmp)
        else:
            with os.fdopen(fd, "wb") as f:
                write(f)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_ply(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> None:
    """Write a binary little-endian PLY (float32 coordinates, ``list uchar int`` faces).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (f, k) int or None
        Polygons of ``k`` corners each (usually triangles); None writes a point cloud.
    normals : (n, 3) float or None
        Written as ``nx ny nz``.
    """
    V = validate.validate_points(vertices, "PLY")
    cols = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64).reshape(len(V), 3)
        cols += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    rows = np.zeros(len(V), dtype=cols)
    for i, c in enumerate("xyz"):
        rows[c] = V[:, i]
        if normals is not None:
            rows["n" + c] = normals[:, i]
    header = ["ply", "format binary_little_endian 1.0", "comment written by crossgen"]
    header.append(f"element vertex {len(V)}")
    header += [f"property float {name}" for name, _ in cols]
    face_rows = None
    if faces is not None:
        Fa = np.asarray(faces, dtype=np.int64)
        if Fa.ndim != 2 or Fa.shape[1] < 3 or Fa.shape[1] > 255:
            raise ValueError(
                f"PLY: faces must be an (f, k) array with 3 <= k <= 255, got {Fa.shape}"
            )
        validate.validate_faces(Fa[:, :3], len(V), "PLY")
        k = Fa.shape[1]
        face_rows = np.zeros(len(Fa), dtype=[("n", "u1"), ("i", "<i4", (k,))])
        face_rows["n"], face_rows["i"] = k, Fa
        header += [f"element face {len(Fa)}", "property list uchar int vertex_indices"]
    header.append("end_header")

    def write(f) -> None:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(rows.tobytes())
        if face_rows is not None:
            f.write(face_rows.tobytes())

    atomic_write(path, write)


def save_obj(
    path: str | os.PathLike, vertices: np.ndarray, polygons: np.ndarray | Sequence[Sequence[int]]
) -> None:
    """Write a Wavefront OBJ with ``v`` lines and 1-based ``f`` lines.

    Parameters
    ----------
    vertices : (n, 3) float
    polygons : (q, k) int or sequence of int sequences
        0-based corner indices; polygons may have any number (>= 3) of corners.
    """
    V = validate.validate_points(vertices, "OBJ")
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        counts = np.full(len(polygons), polygons.shape[1], dtype=np.int64)
        flat = polygons.astype(np.int64).reshape(-1)
    else:
        counts = np.array([len(p) for p in polygons], dtype=np.int64)
        flat = np.array([i for p in polygons for i in p], dtype=np.int64)
    if len(counts) and counts.min() < 3:
        raise ValueError("OBJ: every polygon needs at least 3 corners")
    if len(flat) and (flat.min() < 0 or flat.max() >= len(V)):
        raise ValueError(f"OBJ: polygon index out of range for {len(V)} vertices")
    text = ("v {:.9g} {:.9g} {:.9g}\n" * len(V)).format(*V.ravel().tolist())
    ends = np.cumsum(counts)
    one_based = (flat + 1).tolist()
    lines = [
        "f " + " ".join(map(str, one_based[e - c : e])) for c, e in zip(counts, ends, strict=True)
    ]
    body = (text + "\n".join(lines) + ("\n" if lines else "")).encode("ascii")
    atomic_write(path, lambda f: f.write(body))


def save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """Write ``arrays`` into a compressed NPZ archive under their keyword names."""
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def save_glb(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> None:
    """Write one mesh (or, with ``faces=None``, a point cloud) as a binary glTF file.

    ``vertices (n, 3)``, ``faces (f, 3)``, ``normals (n, 3)``; float32 on disk.
    """
    V = validate.validate_points(vertices, "GLB")
    F = None if faces is None else validate.validate_faces(faces, len(V), "GLB")
    data = glb.write_glb(V, F, normals)
    atomic_write(path, lambda f: f.write(data))
