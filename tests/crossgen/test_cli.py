"""Tests of the `crossgen` command line on bad input: one readable stderr line, no traceback.

One case per kind of bad input runs `crossgen run BAD -o OUT` as a real subprocess
(all started together, so interpreter start-ups overlap); the other cases call the
same entry point, ``crossgen.cli.main``, in-process.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys

import numpy as np
import pytest

from crossgen import cli
from crossgen.formats.glb import write_glb

TRI_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
TRI_F = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])


def _ply_binary() -> bytes:
    head = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 4\n"
        b"property list uchar int vertex_indices\nend_header\n"
    )
    faces = b"".join(struct.pack("<B3i", 3, *f) for f in TRI_F)
    return head + TRI_V.astype("<f4").tobytes() + faces


def _bomb_glb() -> bytes:
    data = write_glb(TRI_V, TRI_F)
    (n,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(data[20 : 20 + n])
    doc["accessors"][0]["count"] = 10**9
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    rest = data[20 + n :]
    return (
        b"glTF"
        + struct.pack("<II", 2, 20 + len(text) + len(rest))
        + struct.pack("<II", len(text), 0x4E4F534A)
        + text
        + rest
    )


# case -> (file name or None for a folder, content, text expected in the message)
CASES = {
    "truncated-ply": ("t.ply", _ply_binary()[:-20], "truncated"),
    "garbage-stl": ("g.stl", np.random.default_rng(0).bytes(3000), "STL"),
    "garbage-obj": ("g.obj", np.random.default_rng(1).bytes(3000), "OBJ"),
    "nan-obj": ("n.obj", b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "NaN"),
    "nan-xyz": ("n.xyz", b"0 0 0\n1 inf 0\n0 1 0\n", "NaN or infinite"),
    "huge-ply": (
        "h.ply",
        b"ply\nformat ascii 1.0\nelement vertex 100000000\nproperty float x\n"
        b"property float y\nproperty float z\nend_header\n0 0 0\n",
        "header declares 100000000 vertices, more than the limit of 5000000",
    ),
    "huge-off": ("h.off", b"OFF\n4000000 1 0\n0 0 0\n", "truncated"),
    "bomb-glb": ("b.glb", _bomb_glb(), "more than the limit"),
    "empty": ("e.obj", b"", "empty"),
    "unknown-extension": ("notes.abc", b"these are just words\n", "unknown format"),
    "missing": ("missing.obj", None, "not found"),
    "empty-folder": (None, None, "no mesh or point cloud files"),
}


SUBPROCESS = ["truncated-ply", "garbage-stl", "nan-obj", "huge-ply", "missing", "empty-folder",
              "unknown-extension"]  # fmt: skip


def _input(root, case: str):
    name, content, _ = CASES[case]
    if name is None:
        target = root / case
        target.mkdir()
    else:
        target = root / name
        if content is not None:
            target.write_bytes(content)
    return target


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("cli")
    procs = {}
    for case in SUBPROCESS:
        target = _input(root, case)
        cmd = [sys.executable, "-m", "crossgen.cli", "run", str(target), "-o", str(root / case)]
        procs[case] = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    out = {}
    for case, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=300)
        out[case] = (proc.returncode, stdout.decode(), stderr.decode())
    return out


def _check(case: str, rc: int, stdout: str, stderr: str) -> None:
    assert rc == 2, (case, stdout, stderr)
    lines = stderr.splitlines()
    assert len(lines) == 1, f"{case}: stderr was {stderr!r}"
    assert "Traceback" not in stderr
    assert lines[0].startswith("crossgen run: error: ")
    assert CASES[case][2].lower() in lines[0].lower(), lines[0]


@pytest.mark.parametrize("case", SUBPROCESS)
def test_bad_input_exits_nonzero_with_one_readable_line(case, results):
    _check(case, *results[case])


@pytest.mark.parametrize("case", [c for c in CASES if c not in SUBPROCESS])
def test_more_bad_inputs_in_process(case, tmp_path, capsys):
    target = _input(tmp_path, case)
    rc = cli.main(["run", str(target), "-o", str(tmp_path / "out")])
    captured = capsys.readouterr()
    _check(case, rc, captured.out, captured.err)
