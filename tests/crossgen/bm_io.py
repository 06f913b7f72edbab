"""bm_io.py: load times of large meshes per format and normal estimation time.

Not collected by pytest (a benchmark, not a test). Run from the repository root:

    python tests/crossgen/bm_io.py [--grid 1000] [--repeats 3]
    python tests/crossgen/bm_io.py --sweep
    python tests/crossgen/bm_io.py --noise

Prints one Markdown table row per measurement (median seconds of ``--repeats``).
``--sweep`` instead prints, for every watertight single-component shared mesh, the
share of estimated normals (20k samples) that agree in sign with the outward normals,
and the "thin share": samples with an opposite-facing sample among their 16 neighbours.
``--noise`` prints, on Gaussian-noisy samples of a few shared meshes (unit cube), the sign
agreement, the share within 25 degrees and the time of ``estimate_normals`` with and without
the noise-adaptive PCA neighbourhood, interleaved.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from crossgen import io, normals, sample
from crossgen.bench import median_times
from crossgen.formats.glb import write_glb
from crossgen.formats.stl import merge_corners

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "meshes"


def torus(n: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed ``n x n`` grid torus: ``n^2`` vertices, ``2 n^2`` triangles."""
    a, b = np.meshgrid(
        np.linspace(0, 2 * np.pi, n, endpoint=False),
        np.linspace(0, 2 * np.pi, n, endpoint=False),
        indexing="ij",
    )
    V = np.stack(
        [(1 + 0.3 * np.cos(b)) * np.cos(a), (1 + 0.3 * np.cos(b)) * np.sin(a), 0.3 * np.sin(b)], -1
    ).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    q = np.stack(
        [i * n + j, ((i + 1) % n) * n + j, ((i + 1) % n) * n + (j + 1) % n, i * n + (j + 1) % n], -1
    ).reshape(-1, 4)
    return V, np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


def ply_ascii(V: np.ndarray, F: np.ndarray) -> bytes:
    head = "\n".join(
        ["ply", "format ascii 1.0", f"element vertex {len(V)}"]
        + [f"property float {c}" for c in "xyz"]
        + [f"element face {len(F)}", "property list uchar int vertex_indices", "end_header\n"]
    )
    verts = ("{:.7g} {:.7g} {:.7g}\n" * len(V)).format(*V.ravel().tolist())
    faces = ("3 {} {} {}\n" * len(F)).format(*F.ravel().tolist())
    return (head + verts + faces).encode()


def off_ascii(V: np.ndarray, F: np.ndarray) -> bytes:
    verts = ("{:.7g} {:.7g} {:.7g}\n" * len(V)).format(*V.ravel().tolist())
    faces = ("3 {} {} {}\n" * len(F)).format(*F.ravel().tolist())
    return (f"OFF\n{len(V)} {len(F)} 0\n" + verts + faces).encode()


def stl_ascii(V: np.ndarray, F: np.ndarray) -> bytes:
    facet = "facet normal 0 0 0\nouter loop\n" + "vertex {:.7g} {:.7g} {:.7g}\n" * 3
    body = ((facet + "endloop\nendfacet\n") * len(F)).format(*V[F].ravel().tolist())
    return ("solid t\n" + body + "endsolid t\n").encode()


def stl_binary(V: np.ndarray, F: np.ndarray) -> bytes:
    tri = np.zeros(len(F), dtype=[("n", "<f4", 3), ("c", "<f4", (3, 3)), ("a", "<u2")])
    tri["c"] = V[F]
    return b"\0" * 80 + np.uint32(len(F)).tobytes() + tri.tobytes()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", type=int, default=1000, help="torus grid side (n^2 vertices)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sweep", action="store_true", help="normal sign agreement per mesh")
    ap.add_argument("--noise", action="store_true", help="normals of noisy clouds")
    args = ap.parse_args()
    if args.sweep:
        sweep()
        return
    if args.noise:
        noise_table()
        return
    rows = []
    V, F = torus(args.grid)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        io.save_obj(d / "t.obj", V, F)
        io.save_ply(d / "t.ply", V, F)
        (d / "ta.ply").write_bytes(ply_ascii(V, F))
        (d / "t.stl").write_bytes(stl_binary(V, F))
        (d / "ta.stl").write_bytes(stl_ascii(V, F))
        (d / "t.off").write_bytes(off_ascii(V, F))
        (d / "t.xyz").write_bytes(
            ("{:.7g} {:.7g} {:.7g}\n" * len(V)).format(*V.ravel().tolist()).encode()
        )
        (d / "t.glb").write_bytes(write_glb(V, F))
        io.save_npz(d / "t.npz", vertices=V, faces=F)
        for name, label in [
            ("t.obj", "OBJ ascii"),
            ("ta.ply", "PLY ascii"),
            ("t.ply", "PLY binary"),
            ("t.stl", "STL binary"),
            ("ta.stl", "STL ascii"),
            ("t.off", "OFF"),
            ("t.xyz", "XYZ (points only)"),
            ("t.glb", "GLB"),
            ("t.npz", "NPZ"),
        ]:
            size = (d / name).stat().st_size
            s = median_times(lambda n=name: io.load(d / n), args.repeats)
            rows.append(
                (f"load {label}, synthetic torus {len(V)} v / {len(F)} f, {size / 1e6:.0f} MB", s)
            )
    for name in [
        "organic/libigl-tutorial-data__armadillo.obj",
        "organic/meshes__skull.obj",
        "cad/ForgeScan__abc1.stl",
        "organic/common-3d-test-models__horse.ply",
    ]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            s = median_times(lambda n=name: io.load(SHARED / n), args.repeats)
            shape = io.load(SHARED / name)
        size = (SHARED / name).stat().st_size / 1e6
        rows.append(
            (
                f"load shared {name} ({len(shape.faces)} f, {size:.1f} MB)",
                s,
            )
        )
    corners = np.random.default_rng(0).random((300_000, 3))
    rows.append(
        (
            "STL vertex merge, 300k corners",
            median_times(lambda: merge_corners(corners), args.repeats),
        )
    )
    bunny = io.load(SHARED / "organic/pmp-data__bunny.off")
    pts, _, _ = sample.sample_surface(bunny.vertices, bunny.faces, 150_000, seed=0)
    normals.estimate_normals(pts[:1000])  # compile the numba kernel outside the timing
    rows.append(
        (
            "estimate_normals, 150k points (pmp bunny), k=16",
            median_times(lambda: normals.estimate_normals(pts), args.repeats),
        )
    )
    print("| measurement | median wall s | median CPU s |\n|---|---|---|")
    for label, (wall, cpu) in rows:
        print(f"| {label} | {wall:.3f} | {cpu:.3f} |")


def sweep() -> None:
    import csv

    rows = list(csv.DictReader(open(SHARED / "SOURCES.csv")))
    rows = [r for r in rows if r["watertight"] == "True" and r["components"] == "1"]
    shares = []
    print("| mesh | agreement | thin share |\n|---|---|---|")
    for r in rows:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            shape = io.load(SHARED / r["file"])
        V, F = shape.vertices, shape.faces
        pts, ref, _ = sample.sample_surface(V, F, 20_000, seed=0)
        volume = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum()
        ref *= np.sign(volume)  # outward reference
        share = float(np.mean(np.einsum("ij,ij->i", normals.estimate_normals(pts), ref) > 0))
        shares.append(share)
        # share of samples with an opposite-facing sample among their 16 nearest neighbours
        _, idx = cKDTree(pts).query(pts, k=16)
        thin = float(np.mean((np.einsum("ij,ikj->ik", ref, ref[idx]) < -0.5).any(axis=1)))
        print(f"| {r['file']} | {share:.4f} | {thin:.3f} |")
    ok = sum(s >= 0.95 for s in shares)
    print(f"\n{ok} of {len(shares)} meshes at >= 0.95; median {statistics.median(shares):.4f}")


NOISE_MESHES = (
    "organic/pmp-data__bunny.off",
    "organic/libigl-tutorial-data__armadillo.obj",
    "cad/ForgeScan__abc1.stl",
    "3dprint/final_thesis__partitioning__logo.stl",
)


def noise_table() -> None:
    warm = np.random.default_rng(0).normal(size=(2000, 3))
    normals.estimate_normals(warm / np.linalg.norm(warm, axis=1, keepdims=True))  # compile
    print("| mesh | points | noise | adaptive | agreement | within 25 deg | wall s | k |")
    print("|---|---|---|---|---|---|---|---|")
    for name in NOISE_MESHES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            shape = io.load(SHARED / name)
        V = shape.vertices - shape.vertices.min(0)
        V = V / V.max() - 0.5
        F = shape.faces
        volume = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum()
        for count in (30_000, 150_000):
            pts, ref, _ = sample.sample_surface(V, F, count, seed=0)
            ref *= np.sign(volume)
            for sigma in (0.0, 0.005, 0.01, 0.02):
                p = pts + np.random.default_rng(1).normal(scale=sigma, size=pts.shape)
                k = normals.pca_size(p, cKDTree(p), 16)
                for adaptive in (False, True):
                    t = time.perf_counter()
                    est = normals.estimate_normals(p, adaptive=adaptive)
                    wall = time.perf_counter() - t
                    d = np.einsum("ij,ij->i", est, ref)
                    print(f"| {name} | {count} | {sigma} | {adaptive} | {np.mean(d > 0):.4f} "
                          f"| {np.mean(d > np.cos(np.radians(25))):.3f} | {wall:.2f} "
                          f"| {k if adaptive else 16} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
