"""Hostile and broken uploads shared by the API and end-to-end tests (built, not stored)."""

from __future__ import annotations

import json
import struct

import numpy as np


def truncated_ply() -> bytes:
    """A binary PLY whose vertex data stops halfway."""
    head = b"ply\nformat binary_little_endian 1.0\nelement vertex 100\n"
    head += b"property float x\nproperty float y\nproperty float z\nend_header\n"
    return head + np.zeros(150, np.float32).tobytes()


def garbage() -> bytes:
    """Random binary bytes with no known header."""
    return b"\x00\x01" + np.random.default_rng(7).bytes(4094)


def nan_obj() -> bytes:
    """An OBJ triangle with a NaN coordinate."""
    return b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n"


def huge_header_ply() -> bytes:
    """A PLY header claiming 10^8 vertices followed by three."""
    head = b"ply\nformat ascii 1.0\nelement vertex 100000000\n"
    head += b"property float x\nproperty float y\nproperty float z\nend_header\n"
    return head + b"0 0 0\n1 0 0\n0 1 0\n"


def glb_bomb(levels: int = 40) -> bytes:
    """A 1 KB GLB whose node graph instances one triangle 2^(levels-1) times."""
    binary = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes()
    nodes = [{"children": [k + 1, k + 1]} for k in range(levels - 1)] + [{"mesh": 0}]
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "buffers": [{"byteLength": len(binary)}],
        "bufferViews": [{"buffer": 0, "byteLength": len(binary)}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
             "min": [0, 0, 0], "max": [1, 1, 0]}
        ],
    }  # fmt: skip
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text
    chunks += struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks


def png() -> bytes:
    """A tiny PNG: a valid file of the wrong kind."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.new("L", (4, 4)).save(buf, format="PNG")
    return buf.getvalue()


# name -> (file name, bytes)
BAD_UPLOADS = {
    "truncated_ply": ("broken.ply", truncated_ply),
    "garbage": ("noise.bin", garbage),
    "nan": ("nan.obj", nan_obj),
    "huge_header": ("huge.ply", huge_header_ply),
    "glb_bomb": ("bomb.glb", glb_bomb),
    "png_as_mesh": ("mesh.obj", png),
}
