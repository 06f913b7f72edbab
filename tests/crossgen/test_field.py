"""Tests of the classical cross field and its singularities (crossgen.field)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from crossgen import analytic, field, io, mesh, metrics
from crossgen._pcg import pcg_hermitian

# AE over anisotropic faces at 8k faces (measured: ellipsoid 0.007, torus 0.008,
# superquadric 0.011, blobs 0.027; the 60k figures are in docs/BENCHMARKS.md)
AE_LIMIT_8K = {"ellipsoid": 0.02, "torus": 0.02, "superquadric": 0.02, "blobs": 0.04}


@pytest.fixture(scope="module")
def solved():
    out = {}
    for name in analytic.SHAPES:
        s = analytic.make_shape(name, faces=8000, seed=0)
        out[name] = (s, field.classical_cross_field(s.V, s.F))
    return out


def grid(n: int = 21) -> tuple[np.ndarray, np.ndarray]:
    """Flat ``n x n`` grid on [-1, 1]^2 (normal +z), centre vertex at the origin for odd n."""
    ax = np.linspace(-1.0, 1.0, n)
    X, Y = np.meshgrid(ax, ax, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(n * n)], axis=1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    b, c, d = a + n, a + n + 1, a + 1
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, F


@pytest.mark.parametrize("name", analytic.SHAPES)
def test_analytic_angular_error_and_euler(solved, name):
    s, u = solved[name]
    k1, k2, d1, d2 = s.principal(s.V[s.F].mean(axis=1))
    assert metrics.ae_summary(u, d1, d2, k1, k2)["ae_aniso"] <= AE_LIMIT_8K[name]
    _, index = field.singularities(s.V, s.F, u)
    assert index.sum() == 4 * s.euler  # Poincare-Hopf


def test_ellipsoid_has_eight_quarter_singularities(solved):
    s, u = solved["ellipsoid"]
    ids, index = field.singularities(s.V, s.F, u)
    assert len(ids) == 8 and (index == 1).all()


def test_torus_has_at_most_a_cancelling_pair(solved):
    s, u = solved["torus"]
    _, index = field.singularities(s.V, s.F, u)
    assert len(index) <= 2 and index.sum() == 0


def test_field_is_unit_and_tangent(solved):
    s, u = solved["blobs"]
    n = mesh.face_normals(s.V, s.F)
    assert np.allclose(np.linalg.norm(u, axis=1), 1.0)
    assert np.abs((u * n).sum(1)).max() < 1e-12


@pytest.mark.parametrize("name", ["ellipsoid", "torus"])
def test_any_field_has_integer_indices_summing_to_euler(solved, name):
    s, _ = solved[name]
    rng = np.random.default_rng(1)
    n = mesh.face_normals(s.V, s.F)
    u = np.cross(n, rng.standard_normal(n.shape))  # random tangent field
    raw = field.vertex_indices(s.V, s.F, u)
    assert np.abs(raw - np.rint(raw)).max() < 1e-8
    _, index = field.singularities(s.V, s.F, u)
    assert index.sum() == 4 * s.euler


@pytest.mark.parametrize("k", [1, -1, 2, -2])
def test_index_sign_on_a_plane(k):
    V, F = grid()
    c = V[F].mean(axis=1)
    phi = np.arctan2(c[:, 1], c[:, 0])
    # the cross turns by k quarter turns once around the origin
    alpha = k * phi / 4.0
    u = np.stack([np.cos(alpha), np.sin(alpha), np.zeros(len(F))], axis=1)
    ids, index = field.singularities(V, F, u)
    centre = int(np.argmin(np.linalg.norm(V, axis=1)))
    assert ids.tolist() == [centre] and index.tolist() == [k]


def test_rotation_equivariance(solved):
    s, u = solved["superquadric"]
    R = analytic.random_rotation(7)
    u_rot = field.classical_cross_field(s.V @ R.T, s.F)
    n = mesh.face_normals(s.V, s.F) @ R.T
    ref = u @ R.T
    assert metrics.angular_error(u_rot, ref, np.cross(n, ref)).max() < 1e-4


def test_fandisk_follows_sharp_edges(meshes_dir):
    shape = io.load(meshes_dir / "cad" / "libigl-tutorial-data__fandisk.off")
    V, F = shape.vertices, shape.faces
    u = field.classical_cross_field(V, F)
    assert len(field.feature_edges(V, F, 30.0)) > 100
    s = field.feature_edge_alignment(V, F, u, 30.0)
    assert s.mean() < 0.1  # measured 0.002


def saddle_disk(rings: int = 20, sectors: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """Polar-grid disk of radius 1 bent into the saddle ``z = 0.3 (x^2 - y^2)``."""
    r = np.repeat(np.arange(1, rings + 1) / rings, sectors)
    t = np.tile(np.arange(sectors) * 2 * np.pi / sectors, rings)
    x, y = r * np.cos(t), r * np.sin(t)
    V = np.vstack([[0.0, 0.0, 0.0], np.stack([x, y, 0.3 * (x * x - y * y)], 1)])
    ring = lambda i, j: 1 + i * sectors + (j % sectors)  # noqa: E731
    F = [[0, ring(0, j), ring(0, j + 1)] for j in range(sectors)]
    for i in range(rings - 1):
        for j in range(sectors):
            F.append([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)])
            F.append([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)])
    return V, np.array(F)


def test_open_boundary_alignment():
    V, F = saddle_disk()
    u = field.classical_cross_field(V, F)
    edges, ef, count = mesh.edge_faces(F)
    b = np.flatnonzero(count == 1)
    assert len(b) == 96
    t = V[edges[b, 1]] - V[edges[b, 0]]
    f = ef[b, 0]
    assert metrics.feature_alignment(u[f], t, mesh.face_normals(V, F)[f]).mean() < 0.1
    ids, _ = field.singularities(V, F, u)
    assert not mesh.boundary_vertices(F, len(V))[ids].any()  # boundary vertices excluded


def test_smoothest_field_without_targets_is_constant_on_a_plane():
    V, F = grid(11)
    u = field.classical_cross_field(V, F, boundary_weight=0.0)
    n = mesh.face_normals(V, F)
    ref = np.repeat(u[:1], len(F), 0)
    assert metrics.angular_error(u, ref, np.cross(n, ref)).max() < 1e-6


def test_pcg_matches_direct_solve():
    rng = np.random.default_rng(0)
    n = 300
    A = sp.random(n, n, density=0.02, random_state=1) * (1 + 1j)
    M = (A @ A.conj().T + sp.identity(n)).tocsr()  # Hermitian positive definite
    b = rng.standard_normal(n) + 1j * rng.standard_normal(n)
    x, iters = pcg_hermitian(M, b, rtol=1e-10)
    assert iters < 20_000
    assert np.allclose(x, np.linalg.solve(M.toarray(), b), atol=1e-8)


def test_bad_input():
    V, F = grid(5)
    with pytest.raises(ValueError, match="out of range"):
        field.classical_cross_field(V, F + 100)
    with pytest.raises(ValueError, match="faces must be"):
        field.classical_cross_field(V, F[:, :2])
    with pytest.raises(ValueError, match="curvature_weight"):
        field.classical_cross_field(V, F, curvature_weight=-1.0)
    with pytest.raises(ValueError, match="u must be"):
        field.singularities(V, F, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="feature angle"):
        field.feature_edges(V, F, 0.0)


def test_bench_timing_rows():
    from crossgen.bench import field as bench_field

    s = analytic.make_shape("torus", faces=2000, seed=0)
    rows = bench_field.timing_rows("torus", s.V, s.F, repeats=1)
    stages = [r["stage"] for r in rows]
    assert stages == ["topology", "curvature", "classical_cross_field", "singularities"]
    assert all(r["faces"] == len(s.F) and r["wall_s"] >= 0 for r in rows)
    assert rows[2]["target_s"] == pytest.approx(2.0 * len(s.F) / 100_000, abs=0.01)


def test_bench_median_times_are_the_medians_of_the_calls():
    import time

    from crossgen.bench import median_times

    naps = iter([0.0, 0.05, 0.01])  # a sleep costs wall time, almost no CPU
    wall, cpu = median_times(lambda: time.sleep(next(naps)), 3)
    assert 0.01 <= wall < 0.05 and cpu < 0.01


def test_inconsistent_orientation_gives_the_same_field(solved):
    s, u = solved["torus"]
    rng = np.random.default_rng(3)
    flip = rng.random(len(s.F)) < 0.2
    F = s.F.copy()
    F[flip] = F[flip][:, [0, 2, 1]]
    u2 = field.classical_cross_field(s.V, F)
    n = mesh.face_normals(s.V, s.F)
    assert metrics.angular_error(u2, u, np.cross(n, u)).max() < 1e-4
    _, index = field.singularities(s.V, F, u2)
    assert index.sum() == 0 and len(index) <= 2


def test_degenerate_faces_get_unit_vectors(solved):
    s, _ = solved["torus"]
    n = len(s.V)
    V = np.vstack([s.V, s.V[:1], s.V[:1]])  # two copies of vertex 0: a zero-area face
    F = np.vstack([s.F, [[0, n, n + 1]], [[1, 2, 1]]])
    u = field.classical_cross_field(V, F)
    assert np.isfinite(u).all() and np.allclose(np.linalg.norm(u, axis=1), 1.0)


def test_superlu_runs_with_one_blas_thread_and_the_caller_keeps_its_own(monkeypatch):
    # a closed shape without any target goes through the SuperLU inverse iteration
    from threadpoolctl import threadpool_info, threadpool_limits

    seen = []
    real_splu = field.spla.splu

    def spy(*args, **kwargs):  # records the BLAS pools' sizes at factorisation time
        seen.append(
            [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]
        )
        return real_splu(*args, **kwargs)

    monkeypatch.setattr(field.spla, "splu", spy)
    s = analytic.make_shape("ellipsoid", faces=2000, seed=0)
    with threadpool_limits(limits=2, user_api="blas"):  # a caller with several threads
        u = field.classical_cross_field(s.V, s.F, curvature_weight=0.0)
        after = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    assert len(seen) == 1 and seen[0] and all(n == 1 for n in seen[0]), seen
    assert after and all(n == 2 for n in after)  # restored for the caller
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-9)


def dish(n: int = 41, flat_radius: float = 0.55, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A flat plate with a curved rim: the grid of :func:`grid`, jittered in its plane (an
    irregular tessellation), lifted by ``z = (r - flat_radius)^2`` outside ``flat_radius``,
    with a ``1e-6`` jitter along z (single-precision storage, marching cubes): inside that
    radius the curvature is then noise of about ``1e-6 / h^2``, as on the flat parts of the
    training shapes (median ``|k1| + |k2|`` 6e-4 to 4e-3, docs/MODEL.md)."""
    V, F = grid(n)
    rng = np.random.default_rng(seed)
    inner = np.abs(V[:, :2]).max(axis=1) < 1.0 - 1e-9
    V[inner, :2] += rng.uniform(-0.3, 0.3, (inner.sum(), 2)) * (2.0 / (n - 1))
    r = np.linalg.norm(V[:, :2], axis=1)
    V[:, 2] = np.maximum(r - flat_radius, 0.0) ** 2 + rng.normal(scale=1e-6, size=len(V))
    return V, F


def _neighbour_ae(V, F, u, faces):
    """Mean AE between the field of each face in ``faces`` and its edge neighbours'."""
    _, ef, count = mesh.edge_faces(F)
    pairs = ef[count == 2]
    keep = np.isin(pairs[:, 0], faces) & np.isin(pairs[:, 1], faces)
    f, g = pairs[keep, 0], pairs[keep, 1]
    n = mesh.face_normals(V, F)[g]
    return float(metrics.angular_error(u[f], u[g], np.cross(n, u[g])).mean())


def test_curvature_floor_zero_is_the_default_bit_for_bit(solved):
    s, u = solved["superquadric"]
    assert np.array_equal(field.classical_cross_field(s.V, s.F, curvature_floor=0.0), u)
    # a floor below every face's curvature fades nothing: the same bits again
    assert np.array_equal(field.classical_cross_field(s.V, s.F, curvature_floor=1e-9), u)


def test_curvature_floor_flat_plate_follows_the_rim_not_the_noise():
    V, F = dish()
    c = V[F].mean(axis=1)
    r = np.linalg.norm(c[:, :2], axis=1)
    flat = np.flatnonzero(r < 0.35)
    rim = np.flatnonzero((r > 0.75) & (np.abs(c[:, :2]).max(axis=1) < 0.85))
    plain = field.classical_cross_field(V, F)
    floored = field.classical_cross_field(V, F, curvature_floor=0.15)
    # without the floor the flat faces follow the noise curvature from face to face
    # (measured 0.138-0.151 over seeds 0-2); with it they are smooth, continued from the
    # rim (0.050-0.053)
    assert _neighbour_ae(V, F, plain, flat) > 0.1
    assert _neighbour_ae(V, F, floored, flat) < 0.5 * _neighbour_ae(V, F, plain, flat)
    # and the curved rim keeps its principal directions (radial / circumferential)
    n = mesh.face_normals(V, F)[rim]
    radial = np.c_[c[rim, :2], np.zeros(len(rim))]
    radial -= (radial * n).sum(1, keepdims=True) * n
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    ae_rim = metrics.angular_error(floored[rim], radial, np.cross(n, radial))
    assert ae_rim.mean() < 0.02
    assert metrics.angular_error(floored[rim], plain[rim], np.cross(n, plain[rim])).mean() < 0.01


def test_curvature_floor_must_be_finite_and_non_negative():
    V, F = grid(5)
    for bad in (-0.1, np.nan, np.inf):
        with pytest.raises(ValueError, match="curvature_floor"):
            field.classical_cross_field(V, F, curvature_floor=bad)


def _spy_fill_unconstrained(monkeypatch) -> list[tuple]:
    """Record ``(M, z)`` of every :func:`field._fill_unconstrained` call: input matrix, output."""
    calls = []
    real_fill = field._fill_unconstrained

    def spy(M, z, diag, f, g, nf):
        out = real_fill(M, z, diag, f, g, nf)
        calls.append((M, out))
        return out

    monkeypatch.setattr(field, "_fill_unconstrained", spy)
    return calls


@pytest.mark.parametrize("name", ["ellipsoid", "superquadric"])
def test_smoothest_field_is_the_lowest_eigenvector(monkeypatch, name):
    # a closed shape without any target: the whole mesh is one free component
    import scipy.sparse.linalg as spla

    calls = _spy_fill_unconstrained(monkeypatch)
    s = analytic.make_shape(name, faces=2000, seed=0)
    field.classical_cross_field(s.V, s.F, curvature_weight=0.0)
    ((M, z),) = calls
    x = z / np.linalg.norm(z)
    Mx = M @ x
    rayleigh = np.vdot(x, Mx).real
    lowest = spla.eigsh(M, k=1, sigma=0.0, which="LM", return_eigenvectors=False)[0]
    assert lowest <= rayleigh <= 1.01 * lowest
    assert np.linalg.norm(Mx - rayleigh * x) < 0.02 * rayleigh
    # the same iterates as the former pivoting LU of the real 2n x 2n form
    real = sp.bmat([[M.real, -M.imag], [M.imag, M.real]]).tocsc()
    lu = spla.splu(real, permc_spec="MMD_AT_PLUS_A")
    y = np.random.default_rng(0).standard_normal(2 * len(z))
    for _ in range(30):
        y = lu.solve(y)
        y /= np.linalg.norm(y)
    np.testing.assert_allclose(x, y[: len(z)] + 1j * y[len(z) :], atol=1e-8)
