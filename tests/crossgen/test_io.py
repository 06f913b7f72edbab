"""Tests of crossgen.io: every reader on real data, round trips, and rejection of bad files."""

from __future__ import annotations

import csv
import io as pyio
import json
import struct
import tempfile
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crossgen import io
from crossgen.formats.glb import write_glb
from crossgen.formats.stl import merge_corners

BASE = "primitive/pmp-data__sphere_low.off"


# ----------------------------------------------------------------------------- encoders
# Small writers for the formats crossgen.io reads but does not write, so every reader
# can be fed the same geometry.


def encode_ply_ascii(V, F=None, N=None) -> bytes:
    props = ["x", "y", "z"] + (["nx", "ny", "nz"] if N is not None else [])
    head = ["ply", "format ascii 1.0", f"element vertex {len(V)}"]
    head += [f"property double {p}" for p in props]
    if F is not None:
        head += [f"element face {len(F)}", "property list uchar int vertex_indices"]
    head.append("end_header")
    table = V if N is None else np.hstack([V, N])
    rows = [" ".join(repr(float(x)) for x in r) for r in table]
    if F is not None:
        rows += [f"{len(f)} " + " ".join(map(str, f)) for f in F]
    return ("\n".join(head + rows) + "\n").encode()


def encode_ply_binary(V, F=None, N=None, order="<", polygons=None) -> bytes:
    name = {"<": "binary_little_endian", ">": "binary_big_endian"}[order]
    cols = [("x", order + "f8"), ("y", order + "f8"), ("z", order + "f8")]
    if N is not None:
        cols += [("nx", order + "f8"), ("ny", order + "f8"), ("nz", order + "f8")]
    rows = np.zeros(len(V), dtype=cols)
    for i, c in enumerate("xyz"):
        rows[c] = V[:, i]
        if N is not None:
            rows["n" + c] = N[:, i]
    head = [f"format {name} 1.0", f"element vertex {len(V)}"]
    head += [f"property double {c}" for c, _ in cols]
    polys = polygons if polygons is not None else (None if F is None else list(F))
    body = rows.tobytes()
    if polys is not None:
        head += [f"element face {len(polys)}", "property list uchar int vertex_indices"]
        for p in polys:
            body += struct.pack(order + "B", len(p)) + struct.pack(f"{order}{len(p)}i", *p)
    return ("\n".join(["ply", *head, "end_header"]) + "\n").encode() + body


def encode_off(V, F) -> bytes:
    lines = ["OFF", "# comment line", f"{len(V)} {len(F)} 0"]
    lines += [" ".join(repr(float(x)) for x in v) for v in V]
    lines += ["3 " + " ".join(map(str, f)) for f in F]
    return ("\n".join(lines) + "\n").encode()


def encode_stl_binary(V, F) -> bytes:
    tri = np.zeros(len(F), dtype=[("n", "<f4", 3), ("c", "<f4", (3, 3)), ("a", "<u2")])
    tri["c"] = V[F]
    return b"\x00" * 80 + struct.pack("<I", len(F)) + tri.tobytes()


def encode_stl_ascii(V, F) -> bytes:
    out = ["solid test"]
    for f in F:
        out += ["facet normal 0 0 0", " outer loop"]
        out += ["  vertex " + " ".join(repr(float(x)) for x in V[i]) for i in f]
        out += [" endloop", "endfacet"]
    return ("\n".join(out + ["endsolid test"]) + "\n").encode()


def encode_xyz(P, N=None) -> bytes:
    table = P if N is None else np.hstack([P, N])
    return ("\n".join(" ".join(repr(float(x)) for x in r) for r in table) + "\n").encode()


def encode_npy(table) -> bytes:
    buf = pyio.BytesIO()
    np.save(buf, table)
    return buf.getvalue()


def encode_npz(**arrays) -> bytes:
    buf = pyio.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


@pytest.fixture(scope="module")
def base(meshes_dir: Path) -> io.Shape:
    return io.load(meshes_dir / BASE)


def mesh_bytes(fmt: str, V, F, N=None) -> bytes:
    """``V, F`` (and ``N``) encoded as ``fmt`` (the mesh formats)."""
    if fmt == "ply-ascii":
        return encode_ply_ascii(V, F, N)
    if fmt == "ply-le":
        return encode_ply_binary(V, F, N, "<")
    if fmt == "ply-be":
        return encode_ply_binary(V, F, N, ">")
    if fmt == "off":
        return encode_off(V, F)
    if fmt == "stl-binary":
        return encode_stl_binary(V, F)
    if fmt == "stl-ascii":
        return encode_stl_ascii(V, F)
    if fmt == "glb":
        return write_glb(V, F, N)
    if fmt == "npz":
        return (
            encode_npz(vertices=V, faces=F)
            if N is None
            else encode_npz(vertices=V, faces=F, normals=N)
        )
    if fmt == "obj":
        v = "".join(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in V)
        return (v + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)).encode()
    raise AssertionError(fmt)


MESH_FORMATS = [
    "obj",
    "ply-ascii",
    "ply-le",
    "ply-be",
    "off",
    "stl-binary",
    "stl-ascii",
    "glb",
    "npz",
]
EXT = {
    "ply-ascii": "ply",
    "ply-le": "ply",
    "ply-be": "ply",
    "stl-binary": "stl",
    "stl-ascii": "stl",
}


# ----------------------------------------------------------------------------- real data


def test_shared_meshes_of_each_format_load_with_the_listed_face_counts(meshes_dir: Path):
    rows = list(csv.DictReader(open(meshes_dir / "SOURCES.csv")))
    seen = set()
    for row in rows:
        ext = row["file"].rsplit(".", 1)[1]
        if ext in seen or int(row["faces"]) > 20000:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # these files have no degenerate faces
            try:
                shape = io.load(meshes_dir / row["file"])
            except UserWarning:
                continue
        seen.add(ext)
        assert shape.format == ext and shape.is_mesh
        assert len(shape.faces) == int(row["faces"]), row["file"]
        assert shape.faces.max() < len(shape.vertices)
    assert seen == {"obj", "off", "stl", "ply"}


def test_binary_ply_with_normals_and_ascii_stl_from_the_shared_meshes(meshes_dir: Path):
    horse = io.load(meshes_dir / "organic/common-3d-test-models__horse.ply")
    assert horse.normals is not None and horse.normals.shape == horse.vertices.shape
    assert np.allclose(np.linalg.norm(horse.normals, axis=1), 1.0)
    stl = io.load(meshes_dir / "3dprint/MeshPrep__53519.stl")  # an ascii STL
    assert stl.format == "stl" and len(stl.faces) == 276
    # corners shared by several facets are merged: far fewer vertices than 3 per face
    assert len(stl.vertices) < len(stl.faces)


@pytest.mark.parametrize("fmt", MESH_FORMATS)
def test_every_mesh_format_reads_back_the_same_triangles(fmt, base, tmp_path):
    V, F = base.vertices, base.faces
    path = tmp_path / f"shape.{EXT.get(fmt, fmt).split('-')[0]}"
    path.write_bytes(mesh_bytes(fmt, V, F))
    shape = io.load(path)
    assert shape.is_mesh and len(shape.faces) == len(F)
    tol = 1e-6 * np.abs(V).max() if fmt in ("stl-binary", "glb") else 1e-12
    # corners of each triangle, in file order: independent of how vertices were merged
    np.testing.assert_allclose(shape.vertices[shape.faces], V[F], atol=tol)


@pytest.mark.parametrize("fmt", ["ply-ascii", "ply-le", "ply-be", "glb", "npz"])
def test_vertex_normals_are_read(fmt, base, tmp_path):
    V, F = base.vertices, base.faces
    N = V / np.linalg.norm(V, axis=1, keepdims=True)
    shape = io.load_bytes(mesh_bytes(fmt, V, F, N), f"x.{EXT.get(fmt, fmt)}")
    np.testing.assert_allclose(shape.normals, N, atol=1e-6)


@pytest.mark.parametrize(
    "kind", ["ply-le", "ply-ascii", "xyz", "xyz6", "npy3", "npy6", "npz", "glb"]
)
def test_point_clouds_round_trip(kind, tmp_path):
    rng = np.random.default_rng(3)
    P = rng.normal(size=(500, 3))
    N = P / np.linalg.norm(P, axis=1, keepdims=True)
    with_n = kind in ("xyz6", "npy6", "npz", "ply-le", "glb")
    data = {
        "ply-le": lambda: encode_ply_binary(P, None, N),
        "ply-ascii": lambda: encode_ply_ascii(P),
        "xyz": lambda: encode_xyz(P),
        "xyz6": lambda: encode_xyz(P, N),
        "npy3": lambda: encode_npy(P),
        "npy6": lambda: encode_npy(np.hstack([P, N]).astype(np.float32)),
        "npz": lambda: encode_npz(points=P, normals=N),
        "glb": lambda: write_glb(P, None, N),
    }[kind]()
    shape = io.load_bytes(data, "cloud.bin")  # the extension does not tell: content does
    assert not shape.is_mesh and shape.faces is None
    tol = 1e-6 if kind in ("npy6", "glb") else 1e-12
    np.testing.assert_allclose(shape.vertices, P, atol=tol * 10)
    assert (shape.normals is not None) == with_n
    if with_n:
        np.testing.assert_allclose(shape.normals, N, atol=1e-6)


def test_writers_round_trip_and_leave_no_temporary_files(base, tmp_path):
    V, F = base.vertices, base.faces
    N = V / np.linalg.norm(V, axis=1, keepdims=True)
    io.save_ply(tmp_path / "a.ply", V, F, N)
    io.save_obj(tmp_path / "a.obj", V, F)
    io.save_npz(tmp_path / "a.npz", vertices=V, faces=F)
    io.save_glb(tmp_path / "a.glb", V, F)
    for name in ("a.ply", "a.obj", "a.npz", "a.glb"):
        shape = io.load(tmp_path / name)
        np.testing.assert_array_equal(shape.faces, F)
        np.testing.assert_allclose(shape.vertices, V, atol=1e-6 * np.abs(V).max())
    np.testing.assert_allclose(io.load(tmp_path / "a.ply").normals, N, atol=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.glb", "a.npz", "a.obj", "a.ply"]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 60), f=st.integers(1, 100))
def test_random_meshes_round_trip_through_every_writer(seed, n, f):
    rng = np.random.default_rng(seed)
    V = rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-3, 4)
    F = np.array([rng.choice(n, 3, replace=False) for _ in range(f)])
    with tempfile.TemporaryDirectory() as tmp:
        for name, save in [
            ("m.ply", lambda p: io.save_ply(p, V, F)),
            ("m.obj", lambda p: io.save_obj(p, V, F)),
            ("m.glb", lambda p: io.save_glb(p, V, F)),
            ("m.npz", lambda p: io.save_npz(p, vertices=V, faces=F)),
        ]:
            path = Path(tmp) / name
            save(path)
            shape = io.load(path)
            np.testing.assert_array_equal(shape.faces, F)
            rtol = 1e-6 if name in ("m.ply", "m.glb") else 1e-8
            np.testing.assert_allclose(shape.vertices, V, rtol=rtol, atol=1e-6 * np.abs(V).max())


def test_save_obj_writes_mixed_polygons_one_based(tmp_path):
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], dtype=float)
    io.save_obj(tmp_path / "q.obj", V, [[0, 1, 2, 3], [1, 4, 2]])
    lines = (tmp_path / "q.obj").read_text().splitlines()
    assert lines[-2:] == ["f 1 2 3 4", "f 2 5 3"]
    assert len(io.load(tmp_path / "q.obj").faces) == 3  # quad fanned into 2 triangles


def test_failed_write_keeps_the_old_file(tmp_path, base):
    path = tmp_path / "keep.ply"
    io.save_ply(path, base.vertices, base.faces)
    before = path.read_bytes()
    bad = base.vertices.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        io.save_ply(path, bad, base.faces)
    assert path.read_bytes() == before and len(list(tmp_path.iterdir())) == 1


# ----------------------------------------------------------------------------- format details


def test_obj_index_forms_negative_indices_polygons_and_normals():
    text = b"""# cube corner
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vn 0 0 1
vn 0 0 -1
f 1/1/1 2/1/1 3/1/1 4/1/1
v 0 0 1
f -5//2 -4//2 -1//2
l 1 2
"""
    shape = io.load_bytes(text, "x.obj")
    np.testing.assert_array_equal(shape.faces, [[0, 1, 2], [0, 2, 3], [0, 1, 4]])
    assert shape.normals[2] @ [0, 0, 1] == pytest.approx(1.0)
    assert shape.normals[4] @ [0, 0, -1] == pytest.approx(1.0)
    # vertex 0 is shared by faces with normals +z and -z: averaged to zero
    assert np.linalg.norm(shape.normals[0]) == 0.0


def test_obj_trailing_comments_and_crlf_line_ends():
    text = b"v 0 0 0 # origin\r\nv 1 0 0\r\nv 0 1 0\r\nf 1 2 3 # the face\r\n"
    shape = io.load_bytes(text, "x.obj")
    np.testing.assert_array_equal(shape.faces, [[0, 1, 2]])
    np.testing.assert_array_equal(shape.vertices[1], [1, 0, 0])


def test_ascii_ply_with_crlf_line_ends(base):
    data = encode_ply_ascii(base.vertices, base.faces).replace(b"\n", b"\r\n")
    shape = io.load_bytes(data)
    np.testing.assert_array_equal(shape.faces, base.faces)
    np.testing.assert_allclose(shape.vertices, base.vertices, atol=1e-12)


def test_ply_mixed_polygons_and_extra_properties():
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], dtype=float)
    polys = [[0, 1, 2, 3], [1, 4, 2]]
    for order in "<>":
        data = encode_ply_binary(V, polygons=polys, order=order)
        np.testing.assert_array_equal(io.load_bytes(data).faces, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    # a face element with a flag before the list, and an edge element after it
    text = b"""ply
format ascii 1.0
element vertex 3
property float x
property float y
property float z
property uchar red
element face 1
property int flags
property list uchar int vertex_index
element edge 1
property int a
property int b
end_header
0 0 0 255
1 0 0 255
0 1 0 255
7 3 0 1 2
0 1
"""
    shape = io.load_bytes(text)
    np.testing.assert_array_equal(shape.faces, [[0, 1, 2]])


def test_stl_corner_merge_is_exact():
    rng = np.random.default_rng(6)
    V = np.vstack([rng.random((300, 3)), [[0.0, 0.0, 0.0]]])
    corners = V[rng.integers(0, len(V), 3000)]
    corners[:3] = [[-0.0, 0.0, 0.0], [0.0, -0.0, -0.0], [0.0, 0.0, 0.0]]  # one point
    W, G = merge_corners(corners)
    np.testing.assert_array_equal(W[G].reshape(-1, 3), corners + 0.0)
    assert len(W) == len(np.unique(corners + 0.0, axis=0))


def test_glb_node_transforms_are_applied(base):
    data = bytearray(write_glb(base.vertices, base.faces))
    (json_len,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(bytes(data[20 : 20 + json_len]))
    doc["nodes"] = [{"children": [1], "translation": [1, 2, 3]}, {"mesh": 0, "scale": [2, 2, -2]}]
    shape = io.load_bytes(_with_json(bytes(data), doc))
    expected = base.vertices * [2, 2, -2] + [1, 2, 3]
    np.testing.assert_allclose(shape.vertices, expected, atol=1e-5)
    # the mirroring scale flips the winding so faces keep facing outward
    np.testing.assert_array_equal(shape.faces, base.faces[:, [0, 2, 1]])


def test_glb_shared_children_bomb_is_refused(base):
    # each node lists the next one twice: 2**39 instances of the mesh at the leaf
    data = write_glb(base.vertices, base.faces)
    (json_len,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(data[20 : 20 + json_len])
    depth = 40
    doc["nodes"] = [{"children": [i + 1, i + 1]} for i in range(depth - 1)] + [{"mesh": 0}]
    doc["scenes"] = [{"nodes": [0]}]
    _one_line_error(_with_json(data, doc), "x.glb", "GLB", "instantiates more than")


def _with_json(data: bytes, doc: dict) -> bytes:
    """Replace the JSON chunk of GLB ``data`` by ``doc``."""
    (json_len,) = struct.unpack_from("<I", data, 12)
    rest = data[20 + json_len :]
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + len(rest)
    return (
        data[:4]
        + struct.pack("<II", 2, total)
        + struct.pack("<II", len(text), 0x4E4F534A)
        + text
        + rest
    )


def test_sniffing_prefers_content_and_falls_back_to_the_extension(base):
    ply = encode_ply_binary(base.vertices, base.faces)
    assert io.sniff_format(ply, "mesh.obj") == "ply"
    assert io.sniff_format(encode_off(base.vertices, base.faces), "") == "off"
    assert io.sniff_format(encode_stl_binary(base.vertices, base.faces), "") == "stl"
    assert io.sniff_format(encode_xyz(base.vertices), "") == "xyz"
    assert io.sniff_format(b"\x01\x02\x03\x04", "thing.npy") == "npy"
    with pytest.raises(ValueError, match="unknown format"):
        io.sniff_format(b"hello world\n", "notes.txt")


def test_degenerate_faces_are_dropped_with_a_counted_warning_and_vertices_kept():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [5, 5, 5]], dtype=float)
    text = encode_off(V, np.array([[0, 1, 2], [0, 1, 3], [1, 1, 2]]))
    with pytest.warns(UserWarning, match="dropped 2 degenerate faces"):
        shape = io.load_bytes(text, "x.off")
    np.testing.assert_array_equal(shape.faces, [[0, 1, 2]])
    assert len(shape.vertices) == 5  # the unreferenced vertex 4 stays


# ----------------------------------------------------------------------------- rejection


def _one_line_error(data: bytes, name: str, kind: str, match: str = "", **kw) -> str:
    with pytest.raises(ValueError) as info:
        io.load_bytes(data, name, **kw)
    message = str(info.value)
    assert "\n" not in message and message.startswith(kind), message
    assert match.lower() in message.lower(), message
    return message


def _truncated(fmt: str, data: bytes) -> bytes:
    if fmt == "obj":  # cut inside a face line
        return data[: data.rindex(b"\nf ") + 5]
    if fmt == "stl-ascii":  # cut inside a facet
        return data[: data.rindex(b"vertex") - 3]
    return data[: int(len(data) * 0.6)]


KIND = {
    "ply-ascii": "PLY",
    "ply-le": "PLY",
    "ply-be": "PLY",
    "stl-binary": "STL",
    "stl-ascii": "STL",
}


@pytest.mark.parametrize("fmt", MESH_FORMATS)
def test_truncated_mesh_files_are_rejected(fmt, base):
    data = _truncated(fmt, mesh_bytes(fmt, base.vertices, base.faces))
    _one_line_error(data, f"x.{EXT.get(fmt, fmt)}", KIND.get(fmt, fmt.upper()))


@pytest.mark.parametrize("fmt", ["xyz", "npy"])
def test_truncated_point_files_are_rejected(fmt, base):
    data = encode_xyz(base.vertices) if fmt == "xyz" else encode_npy(base.vertices)
    cut = data.rindex(b"\n", 0, len(data) - 1) + 3 if fmt == "xyz" else len(data) - 100
    _one_line_error(data[:cut], f"x.{fmt}", fmt.upper())


@pytest.mark.parametrize("ext", ["obj", "ply", "off", "stl", "glb", "xyz", "npy", "npz"])
@pytest.mark.parametrize("seed", [0, 1])
def test_random_bytes_are_rejected(ext, seed):
    data = np.random.default_rng(seed).integers(0, 256, 4000, dtype=np.uint8).tobytes()
    _one_line_error(data, f"junk.{ext}", ext.upper())


@pytest.mark.parametrize("fmt", MESH_FORMATS + ["xyz", "npy"])
def test_nan_coordinates_are_rejected(fmt, base):
    V = base.vertices.copy()
    V[7, 1] = np.nan
    V[9, 0] = np.inf
    if fmt == "xyz":
        data, kind = encode_xyz(V), "XYZ"
    elif fmt == "npy":
        data, kind = encode_npy(V), "NPY"
    else:
        data, kind = mesh_bytes(fmt, V, base.faces), KIND.get(fmt, fmt.upper())
    _one_line_error(data, f"x.{EXT.get(fmt, fmt)}", kind, "2 vertices have NaN or infinite")


@pytest.mark.parametrize("fmt", MESH_FORMATS)
def test_mutated_files_load_or_fail_with_one_line(fmt, base):
    # small random edits (cuts, overwritten, inserted and deleted bytes) of a valid file
    keep = (base.faces < 80).all(axis=1)
    data = mesh_bytes(fmt, base.vertices[:80], base.faces[keep])
    rng = np.random.default_rng(11)
    kinds = {"OBJ", "PLY", "OFF", "STL", "GLB", "XYZ", "NPY", "NPZ", f"x.{EXT.get(fmt, fmt)}"}
    rejected = 0
    for _ in range(40):
        d = bytearray(data)
        i = int(rng.integers(0, len(d)))
        edit = rng.integers(0, 4)
        if edit == 0:
            d = d[:i]
        elif edit == 1:
            d[i] = int(rng.integers(0, 256))
        elif edit == 2:
            d[i:i] = rng.bytes(int(rng.integers(1, 20)))
        else:
            del d[i : i + int(rng.integers(1, 40))]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                io.load_bytes(bytes(d), f"x.{EXT.get(fmt, fmt)}")
        except ValueError as exc:
            rejected += 1
            assert "\n" not in str(exc) and str(exc).split(":")[0] in kinds, str(exc)
    assert rejected > 0


def _huge_glb(base, **accessor) -> bytes:
    data = write_glb(base.vertices, base.faces)
    (json_len,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(data[20 : 20 + json_len])
    doc["accessors"][0].update(accessor)
    return _with_json(data, doc)


def _huge_npz() -> bytes:
    buf = pyio.BytesIO()
    import zipfile

    header = encode_npy(np.zeros((1, 3)))
    header = header.replace(b"(1, 3)", b"(900000000, 3)")
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("points.npy", header)
    return buf.getvalue()


HUGE = {
    "ply": (b"ply\nformat binary_little_endian 1.0\nelement vertex 100000000\n"
            b"property float x\nproperty float y\nproperty float z\nend_header\n" + b"\0" * 64,
            "header declares 100000000 vertices, more than the limit of 5000000"),
    "ply-fits": (b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000\n"
                 b"property float x\nproperty float y\nproperty float z\nend_header\n" + b"\0" * 64,
                 "can hold at most 5"),
    "ply-ascii": (b"ply\nformat ascii 1.0\nelement vertex 4000000\nproperty float x\n"
                  b"property float y\nproperty float z\nend_header\n0 0 0\n", "can hold at most"),
    "off": (b"OFF\n100000000 200000000 0\n0 0 0\n", "more than the limit"),
    "off-fits": (b"OFF\n3000000 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "truncated"),
    "stl": (b"\0" * 80 + struct.pack("<I", 4_000_000) + b"\0" * 500, "can hold at most 10"),
    "npy": (encode_npy(np.zeros((1, 3))).replace(b"(1, 3)", b"(900000000, 3)"),
            "more than the limit"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(HUGE))
def test_huge_headers_are_rejected_before_allocating(case):
    data, match = HUGE[case]
    ext = case.split("-")[0]
    tracemalloc.start()
    _one_line_error(data, f"x.{ext}", ext.upper(), match)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 2_000_000, f"{case}: {peak} bytes allocated to reject the file"


def test_zip_bomb_style_glb_and_npz_are_rejected_before_allocating(base):
    cases = [
        (_huge_glb(base, count=10**9), "GLB", "more than the limit"),
        (_huge_glb(base, count=len(base.vertices) * 50), "GLB", "outside its bufferView"),
        (_huge_glb(base, byteOffset=10**6), "GLB", "outside"),
        (_huge_npz(), "NPZ", "more than the limit"),
    ]
    for data, kind, match in cases:
        tracemalloc.start()
        _one_line_error(data, "x.bin", kind, match)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert peak < 2_000_000 + 2 * len(data), (match, peak)


def test_max_elements_is_configurable(base):
    data = mesh_bytes("obj", base.vertices, base.faces)
    assert io.load_bytes(data, "x.obj", max_elements=10_000).is_mesh
    _one_line_error(data, "x.obj", "OBJ", "more than the limit of 1000", max_elements=1000)
    _one_line_error(encode_xyz(base.vertices), "x.xyz", "XYZ", "limit of 100", max_elements=100)


@pytest.mark.parametrize(
    ("data", "kind", "match"),
    [
        (b"OFF\n3 -1 0\n", "OFF", "negative"),
        (b"OFF\n3 1.5 0\n", "OFF", "not a non-negative integer"),
        (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "OFF", "index 7 out of range"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "OBJ", "index 4 out of range"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n", "OBJ", "index 0 is invalid"),
        (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "OBJ", "fewer than 3"),
        (b"v 0 0 0\nv 1 zero 0\n", "OBJ", "'zero' is not a number"),
        (b"ply\nformat ascii 1.0\nelement vertex x\nend_header\n", "PLY", "not a non-negative"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n", "PLY",
         "no 'y' property"),
        (b"1 2 3\n4 5\n", "XYZ", "point 2 has 2 numbers"),
        (b"OFF\n0 0 0\n", "OFF", "no vertices"),
        (b"   \n", "x.obj", "empty"),
    ],
)  # fmt: skip
def test_malformed_content_gives_a_readable_line(data, kind, match):
    name = kind if "." in kind else f"x.{kind.lower()}"
    _one_line_error(data, name, kind, match)


def test_missing_files_directories_and_unknown_extensions(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        io.load(tmp_path / "nope.obj")
    with pytest.raises(ValueError, match="not found"):  # also a ValueError
        io.load(tmp_path / "nope.obj")
    with pytest.raises(ValueError, match="is a directory"):
        io.load(tmp_path)
    (tmp_path / "notes.txt").write_text("just some words\n")
    with pytest.raises(ValueError, match="unknown format"):
        io.load(tmp_path / "notes.txt")


def test_atomic_write_replaces_whole_files_and_cleans_up_on_failure(tmp_path):
    target = tmp_path / "a.bin"
    io.atomic_write(target, lambda f: f.write(b"first"))
    assert target.read_bytes() == b"first"

    def broken(f):
        f.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        io.atomic_write(target, broken)
    assert target.read_bytes() == b"first"  # the old file survives a failed write
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin"]


def test_atomic_write_to_path_keeps_the_suffix_for_path_writers(tmp_path):
    # np.savez appends ".npz" to a path without it: the temporary path must end with it
    target = tmp_path / "arrays.npz"
    seen = []

    def write(tmp):
        seen.append(str(tmp))
        np.savez(tmp, x=np.arange(3))

    io.atomic_write(target, write, to_path=True)
    assert seen[0].endswith(".npz") and Path(seen[0]).parent == tmp_path
    assert np.load(target)["x"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arrays.npz"]
    with pytest.raises(ValueError, match="bad"):
        io.atomic_write(target, lambda tmp: (open(tmp, "wb").write(b"x"), int("bad")), to_path=True)
    assert np.load(target)["x"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arrays.npz"]
