"""smooth.py: tangential smoothing of the quad mesh with reprojection onto the input surface.

Interior vertices move towards the centroid of their neighbours and are projected back to the
closest point of the input triangles; vertices on feature curves or boundary loops move along the
curve (centroid of their curve neighbours) and are projected onto the curve's segments; feature
corners stay fixed. :func:`relax_tangential` then takes the interior vertices to the harmonic
(uniform-weight) equilibrium in a few sparse solves, which local passes reach only slowly, and
:func:`chord_offset` moves them off the surface by part of the chord sag.
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from crossgen.quad.edges import bucket_order, quad_edges
from crossgen.quad.prepare import tangent_frames
from crossgen.quad.threads import run_chunks


@numba.njit(cache=True, inline="always")
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@numba.njit(cache=True, inline="always")
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@numba.njit(cache=True, inline="always")
def _axpy(a, s, d):
    """``a + s d`` for 3-tuples."""
    return (a[0] + s * d[0], a[1] + s * d[1], a[2] + s * d[2])


@numba.njit(cache=True, error_model="numpy")
def _closest_on_triangle(p, a, b, c):
    """Closest point to p on triangle abc (Voronoi-region case analysis), all 3-tuples."""
    ab = _sub(b, a)
    ac = _sub(c, a)
    ap = _sub(p, a)
    d1 = _dot(ab, ap)
    d2 = _dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = _sub(p, b)
    d3 = _dot(ab, bp)
    d4 = _dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return _axpy(a, d1 / (d1 - d3), ab)
    cp = _sub(p, c)
    d5 = _dot(ab, cp)
    d6 = _dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return _axpy(a, d2 / (d2 - d6), ac)
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        return _axpy(b, (d4 - d3) / ((d4 - d3) + (d5 - d6)), _sub(c, b))
    total = va + vb + vc
    if total <= 1e-300:  # degenerate triangle
        return a
    denom = 1.0 / total
    return _axpy(_axpy(a, vb * denom, ab), vc * denom, ac)


@numba.njit(cache=True, error_model="numpy", nogil=True)
def _project_triangles(points, cand, V, F, C, R):
    """Closest point of ``points (p, 3)`` on their candidate triangles ``cand (p, k)``.

    The first candidate at the smallest distance, skipping those that cannot be strictly closer:
    a point of triangle ``t`` is at least ``|p - C_t| - R_t`` from ``p`` (``C_t`` its centroid,
    ``R_t`` its largest centroid-to-corner distance); a candidate whose bound exceeds the best
    distance so far by more than round-off is skipped. The result is that of testing every
    candidate: a skipped one could not have replaced the best (which needs a smaller distance).
    """
    out = np.zeros_like(points)
    for i in range(len(points)):
        p = (points[i, 0], points[i, 1], points[i, 2])
        best = np.inf
        reach = np.inf  # sqrt(best) with a margin
        for r in range(3):
            out[i, r] = V[F[cand[i, 0], 0], r]
        for t in cand[i]:
            g = (C[t, 0] - p[0], C[t, 1] - p[1], C[t, 2] - p[2])
            lim = reach + R[t]
            if _dot(g, g) > lim * lim:
                continue
            a = (V[F[t, 0], 0], V[F[t, 0], 1], V[F[t, 0], 2])
            b = (V[F[t, 1], 0], V[F[t, 1], 1], V[F[t, 1], 2])
            c = (V[F[t, 2], 0], V[F[t, 2], 1], V[F[t, 2], 2])
            q = _closest_on_triangle(p, a, b, c)
            e = _sub(q, p)
            d = _dot(e, e)
            if d < best:
                best = d
                reach = np.sqrt(d) * (1.0 + 1e-9)
                out[i, 0] = q[0]
                out[i, 1] = q[1]
                out[i, 2] = q[2]
    return out


@numba.njit(cache=True, nogil=True)
def _project_segments(points, cand, V, S):
    out = np.zeros_like(points)
    for i in range(len(points)):
        best = np.inf
        for t in cand[i]:
            a = V[S[t, 0]]
            d = V[S[t, 1]] - a
            h = min(max((points[i] - a) @ d / max(d @ d, 1e-30), 0.0), 1.0)
            q = a + h * d
            e = np.sum((q - points[i]) ** 2)
            if e < best:
                best = e
                out[i] = q
    return out


@numba.njit(cache=True, nogil=True)
def _grid_cells(P, origin, h, dims):
    """Cell ``(n,)`` of each point in the grid of ``dims`` cells of side ``h`` from ``origin``
    (points outside it go to the nearest cell), row-major."""
    cell = np.zeros(len(P), dtype=np.int64)
    for i in range(len(P)):
        c = 0
        for a in range(3):
            x = int(np.floor((P[i, a] - origin[a]) / h))
            c = c * dims[a] + min(max(x, 0), dims[a] - 1)
        cell[i] = c
    return cell


@numba.njit(cache=True, nogil=True)
def _centroids_and_mean_area(V, F):
    """Triangle centroids ``(f, 3)`` (``V[F].mean(axis=1)``, same sums), each triangle's
    largest centroid-to-corner distance (``(f,)``, enlarged by a round-off margin) and the mean
    area."""
    C = np.zeros((len(F), 3))
    R = np.zeros(len(F))
    total = 0.0
    for t in range(len(F)):
        a, b, c = F[t, 0], F[t, 1], F[t, 2]
        for r in range(3):
            C[t, r] = ((V[a, r] + V[b, r]) + V[c, r]) / 3.0
        far = 0.0
        for v in (a, b, c):
            d0, d1, d2 = V[v, 0] - C[t, 0], V[v, 1] - C[t, 1], V[v, 2] - C[t, 2]
            far = max(far, np.sqrt(d0 * d0 + d1 * d1 + d2 * d2))
        R[t] = far * (1.0 + 1e-9) + 1e-9 * (abs(C[t, 0]) + abs(C[t, 1]) + abs(C[t, 2]) + far)
        u0, u1, u2 = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
        w0, w1, w2 = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], V[c, 2] - V[a, 2]
        n0, n1, n2 = u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0
        total += 0.5 * np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    return C, R, total / max(len(F), 1)


@numba.njit(cache=True, nogil=True)
def _grid_knn(X, k, Ps, ids, start, origin, h, dims, max_ring):
    """Indices ``(p, k)`` of the ``k`` grid points nearest each row of ``X``, nearest first.

    ``Ps`` holds the points sorted by cell, ``ids`` their indices, ``start`` each cell's first
    row. The cells are searched in cubes of ``2 r + 1`` cells around the query's cell, ``r = 1,
    2, ...``, until the ``k``-th squared distance is no larger than the squared distance to the
    cube's outside (or the cube holds the whole grid): exact. Equal distances are ordered by
    index. Queries that would need ``r > max_ring`` are left to the caller (``-1`` in column 0).
    """
    out = np.zeros((len(X), k), dtype=np.int64)
    bd = np.zeros(k)
    bi = np.zeros(k, dtype=np.int64)
    c = np.zeros(3, dtype=np.int64)
    lo = np.zeros(3, dtype=np.int64)
    hi = np.zeros(3, dtype=np.int64)
    for q in range(len(X)):
        x0, x1, x2 = X[q, 0], X[q, 1], X[q, 2]
        for a in range(3):
            c[a] = min(max(int(np.floor((X[q, a] - origin[a]) / h)), 0), dims[a] - 1)
        r = 1
        found = False
        while r <= max_ring:
            cnt = 0
            for a in range(3):
                lo[a] = max(c[a] - r, 0)
                hi[a] = min(c[a] + r, dims[a] - 1)
            for i0 in range(lo[0], hi[0] + 1):
                for i1 in range(lo[1], hi[1] + 1):
                    row = (i0 * dims[1] + i1) * dims[2]
                    for p in range(start[row + lo[2]], start[row + hi[2] + 1]):
                        d0 = Ps[p, 0] - x0
                        d1 = Ps[p, 1] - x1
                        d2 = Ps[p, 2] - x2
                        d = d0 * d0 + d1 * d1 + d2 * d2
                        ip = ids[p]
                        if cnt == k and (d > bd[k - 1] or (d == bd[k - 1] and ip > bi[k - 1])):
                            continue
                        m = cnt if cnt < k else k - 1
                        while m > 0 and (bd[m - 1] > d or (bd[m - 1] == d and bi[m - 1] > ip)):
                            bd[m] = bd[m - 1]
                            bi[m] = bi[m - 1]
                            m -= 1
                        bd[m] = d
                        bi[m] = ip
                        if cnt < k:
                            cnt += 1
            whole = True
            margin = np.inf
            for a in range(3):
                if lo[a] > 0:
                    whole = False
                    margin = min(margin, X[q, a] - (origin[a] + lo[a] * h))
                if hi[a] < dims[a] - 1:
                    whole = False
                    margin = min(margin, origin[a] + (hi[a] + 1) * h - X[q, a])
            if whole or (cnt == k and margin > 0.0 and bd[k - 1] <= margin * margin):
                found = True
                break
            r += 1
        if found:
            for m in range(k):
                out[q, m] = bi[m]
        else:
            out[q, 0] = -1
    return out


class PointGrid:
    """Exact k-nearest-neighbour queries on a point set through a uniform grid of cells.

    The same neighbours, in the same order, as ``cKDTree(points).query(x, k)`` (up to the order
    of exactly equal distances, here by index), about twice as fast for points near the set
    (the projections of the quad smoothing); queries farther than ``max_ring`` cells from their
    ``k``-th neighbour go to a ``cKDTree`` built on first need.

    Parameters
    ----------
    points : (n, 3) float64
    spacing : float
        Cell side; about the distance of a point's ``k``-th neighbour (the grid holds at most
        ``max_cells`` cells, coarser if the points' bounding box needs it).
    """

    def __init__(self, points: np.ndarray, spacing: float, max_cells: int = 1 << 22):
        P = np.ascontiguousarray(points, dtype=np.float64)
        lo = P.min(axis=0) if len(P) else np.zeros(3)
        ext = np.maximum(P.max(axis=0) - lo, 1e-12) if len(P) else np.ones(3)
        h = max(float(spacing), float(np.prod(ext) / max_cells) ** (1.0 / 3.0), 1e-12)
        dims = np.maximum(np.ceil(ext / h), 1).astype(np.int64)
        while np.prod(dims) > max_cells:
            h *= 1.25
            dims = np.maximum(np.ceil(ext / h), 1).astype(np.int64)
        order, self.start = bucket_order(_grid_cells(P, lo, h, dims), int(np.prod(dims)))
        self.points, self.ids = P, order
        self.Ps = P[order]
        self.origin, self.h, self.dims = lo, h, dims
        self._tree = None

    def query(self, X: np.ndarray, k: int, max_ring: int = 3, threads: int = 1) -> np.ndarray:
        """Indices ``(p, min(k, n))`` of the nearest points, nearest first; ``threads = 2``
        shares the queries with a helper thread (the same result)."""
        X = np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 3)
        k = min(k, len(self.points))
        out = np.zeros((len(X), k), dtype=np.int64)
        if len(X) == 0 or k == 0:
            return out
        # queries in cell order: neighbouring queries read the same cells
        order = np.argsort(_grid_cells(X, self.origin, self.h, self.dims))
        Xs = X[order]
        near = np.zeros((len(X), k), dtype=np.int64)

        def part(lo: int, hi: int) -> None:
            near[lo:hi] = _grid_knn(
                Xs[lo:hi], k, self.Ps, self.ids, self.start, self.origin, self.h, self.dims,
                max_ring,
            )  # fmt: skip

        run_chunks(part, len(X), threads)
        out[order] = near
        far = np.flatnonzero(out[:, 0] < 0)
        if len(far):
            if self._tree is None:
                self._tree = cKDTree(self.points)
            _, near = self._tree.query(X[far], k=k)
            out[far] = np.asarray(near, dtype=np.int64).reshape(len(far), k)
        return out


class SurfaceProjector:
    """Closest points on a triangle mesh and on a set of its edges (feature curves).

    Candidates are the ``k`` triangles with the nearest centroids (a :class:`PointGrid`) and the
    ``k`` edges with the nearest midpoints (a k-d tree), so the mesh should have short edges
    compared with the distances projected over (``prepare.refine_long_edges``). ``threads = 2``
    shares :meth:`to_surface`'s queries and projections with a helper thread (the same result).
    """

    def __init__(
        self, V: np.ndarray, F: np.ndarray, feature_edges: np.ndarray, k: int = 8,
        threads: int = 1,
    ):  # fmt: skip
        self.V, self.F, self.S = V, F, feature_edges
        self.k, self.threads = k, threads
        centroids, self.radius, area = _centroids_and_mean_area(
            np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)
        )
        # cell side about the distance of the 8th nearest centroid (1.6 sqrt of a triangle's
        # area on a surface)
        self.tri_grid = PointGrid(centroids, 2.0 * np.sqrt(max(area, 1e-300)))
        self.seg_tree = cKDTree(V[feature_edges].mean(axis=1)) if len(feature_edges) else None

    def to_surface(self, points: np.ndarray) -> np.ndarray:
        """Closest points on the triangles, ``(n, 3)``."""
        cand = self.tri_grid.query(points, self.k, threads=self.threads)
        out = np.zeros_like(points)  # as _project_triangles writes it

        def part(lo: int, hi: int) -> None:
            out[lo:hi] = _project_triangles(
                points[lo:hi], cand[lo:hi], self.V, self.F, self.tri_grid.points, self.radius
            )

        run_chunks(part, len(points), self.threads)
        return out

    def to_curves(self, points: np.ndarray) -> np.ndarray:
        """Closest points on the feature edges, ``(n, 3)``."""
        if self.seg_tree is None or len(points) == 0:
            return points.copy()
        k = min(self.k, len(self.S))
        _, cand = self.seg_tree.query(points, k=k, workers=-1)
        cand = np.asarray(cand, dtype=np.int64).reshape(len(points), k)
        return _project_segments(points, cand, self.V, self.S)


def scatter_add(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """``out[index[r]] += values[r]`` in row order, ``values (r, 3)`` -> ``(n, 3)``.

    The sums of ``np.add.at`` on zeros, in the same order, by one ``np.bincount`` per column.
    """
    return np.stack([np.bincount(index, weights=values[:, c], minlength=n) for c in range(3)], 1)


@numba.njit(cache=True)
def _corner_normal_sums(QV, Q):
    """Sum ``(m, 3)`` at each vertex of its corners' cross products ``(p_next - p) x (p_prev -
    p)``, corners in the order ``k = 0..3``, then quad: the products (``np.cross``) and the
    summation order (``np.bincount`` over ``Q.T.ravel()``) of the numpy expression."""
    N = np.zeros((len(QV), 3))
    for k in range(4):
        for f in range(len(Q)):
            c = Q[f, k]
            a = Q[f, (k + 1) % 4]
            b = Q[f, (k + 3) % 4]
            u0, u1, u2 = QV[a, 0] - QV[c, 0], QV[a, 1] - QV[c, 1], QV[a, 2] - QV[c, 2]
            w0, w1, w2 = QV[b, 0] - QV[c, 0], QV[b, 1] - QV[c, 1], QV[b, 2] - QV[c, 2]
            N[c, 0] += u1 * w2 - u2 * w1
            N[c, 1] += u2 * w0 - u0 * w2
            N[c, 2] += u0 * w1 - u1 * w0
    return N


def quad_vertex_normals(QV: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Unit vertex normals of a quad mesh from the corner cross products, ``(m, 3)``."""
    N = _corner_normal_sums(
        np.ascontiguousarray(QV, dtype=np.float64), np.ascontiguousarray(Q, dtype=np.int64)
    )
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-30)


@numba.njit(cache=True)
def _tangent_system(ptr, idx, val, fi, t1, t2, damping):
    """CSC arrays ``(data, rows int32, colptr)`` of the tangential system of
    :func:`relax_tangential`: block ``(k, j)`` holds ``L[r, v] T_k[r] . T_j[v]`` over the free
    vertices ``fi`` (``T = (t1, t2)``), plus ``damping`` on the diagonal.

    The canonical matrix (sorted rows, exact zeros dropped) and the products and summation order
    of the scipy expression it replaces, ``bmat`` of the four blocks ``L[fi][:, fi] *
    einsum("ij,ij->i", ...)`` plus ``damping * identity`` (this numpy build's ``einsum`` adds the
    terms 0 and 2 of a row first, then 1). ``L (ptr, idx, val)``: the symmetric CSR Laplacian,
    sorted columns.
    """
    m = len(ptr) - 1
    f = len(fi)
    loc = np.full(m, -1, dtype=np.int64)
    for r in range(f):
        loc[fi[r]] = r
    cap = 0
    for r in range(f):
        cap += ptr[fi[r] + 1] - ptr[fi[r]]
    data = np.zeros(4 * cap)
    rows = np.zeros(4 * cap, dtype=np.int32)
    colptr = np.zeros(2 * f + 1, dtype=np.int32)
    nnz = 0
    for j in range(2):
        tj = t1 if j == 0 else t2
        for v in range(f):
            b0, b1, b2 = tj[v, 0], tj[v, 1], tj[v, 2]
            g = fi[v]
            for k in range(2):
                tk = t1 if k == 0 else t2
                for e in range(ptr[g], ptr[g + 1]):  # column v of L is its row v
                    r = loc[idx[e]]
                    if r < 0:
                        continue
                    x = val[e] * ((tk[r, 0] * b0 + tk[r, 2] * b2) + tk[r, 1] * b1)
                    if k == j and r == v:
                        x = x + damping
                    if x != 0.0:
                        data[nnz] = x
                        rows[nnz] = k * f + r
                        nnz += 1
            colptr[j * f + v + 1] = nnz
    return data[:nnz], rows[:nnz], colptr


def relax_tangential(
    P: np.ndarray,
    Q: np.ndarray,
    projector: SurfaceProjector,
    free: np.ndarray,
    rounds: int = 3,
    damping: float = 0.01,
    reach: float = 2.0,
    cg_rtol: float = 1e-10,
    edges: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Free vertices moved to the harmonic equilibrium in their tangent planes, then reprojected.

    Each round minimises ``sum_edges |x_j - x_i|^2 + damping sum_free |d_i|^2`` over tangential
    displacements ``d_i`` of the free vertices (the others fixed; one sparse solve of ``2 f``
    unknowns) and projects the moved vertices back onto the surface. It is the limit of the
    uniform Laplacian passes of :func:`smooth_and_project`, reached in a few solves.

    Parameters
    ----------
    P : (m, 3) float64
    Q : (q, 4) int64
    projector : SurfaceProjector
    free : (m,) bool
        Vertices that may move (vertices in no quad or with a vanishing normal never do).
    rounds : int
        Solves, each in the tangent planes of the previous result.
    damping : float
        Weight of the displacement penalty (against a vertex's valence).
    reach : float
        Largest move per round, in units of the vertex's longest edge (the equilibrium can be
        more than an edge away: the grid slides).
    cg_rtol : float
        Relative residual at which the rounds after the first stop: they run conjugate gradients
        preconditioned by the first round's sparse factorisation (the matrix changes only with
        the tangent planes), falling back to a fresh factorisation if they do not converge.
    edges : ((e, 2), (e,)) int64, optional
        :func:`crossgen.quad.edges.quad_edges` of ``Q``, if known.

    Returns
    -------
    (m, 3) float64
    """
    E, _ = quad_edges(Q) if edges is None else edges
    m = len(P)
    ones = np.ones(len(E))
    A = sp.csr_matrix((ones, (E[:, 0], E[:, 1])), shape=(m, m))
    A = A + A.T
    L = (sp.diags(np.asarray(A.sum(axis=1)).ravel()) - A).tocsr()
    L.sort_indices()
    P = P.copy()
    longest = np.zeros(m)  # longest edge at each vertex
    np.maximum.at(longest, E.ravel(), np.repeat(np.linalg.norm(P[E[:, 1]] - P[E[:, 0]], axis=1), 2))
    lu, lu_free, t1_prev = None, None, np.zeros((0, 3))
    for _ in range(rounds):
        N = quad_vertex_normals(P, Q)
        fi = np.flatnonzero(free & (np.linalg.norm(N, axis=1) > 0.5))
        if len(fi) == 0:
            break
        warm = lu is not None and np.array_equal(fi, lu_free)
        t1, t2 = tangent_frames(N[fi])
        if warm:
            # carry the previous frames into the new tangent planes (fresh frames can flip by a
            # quarter turn where the helper axis switches), so the matrix changes only slightly
            n1 = N[fi]
            c1 = t1_prev - n1 * np.einsum("ij,ij->i", t1_prev, n1)[:, None]
            size = np.linalg.norm(c1, axis=1, keepdims=True)
            ok = size[:, 0] > 0.5
            t1 = np.where(ok[:, None], c1 / np.maximum(size, 1e-300), t1)
            t2 = np.cross(n1, t1)
        t1_prev = t1
        T = (t1, t2)
        data, rows, colptr = _tangent_system(L.indptr, L.indices, L.data, fi, t1, t2, damping)
        M = sp.csc_matrix((data, rows, colptr), shape=(2 * len(fi), 2 * len(fi)))
        g = (L @ P)[fi]  # energy gradient per free vertex
        b = -np.concatenate([np.einsum("ij,ij->i", g, t) for t in T])
        x = None
        if warm:
            # the tangent planes moved little: conjugate gradients preconditioned by the first
            # round's factorisation converge in a few steps
            pre = spla.LinearOperator(M.shape, matvec=lu.solve, dtype=np.float64)
            x, info = spla.cg(M, b, rtol=cg_rtol, atol=0.0, maxiter=50, M=pre)
            if info != 0:
                x = None
        if x is None:
            # symmetric positive definite: a symmetric ordering fills in far less
            lu = spla.splu(
                M,
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )
            lu_free = fi
            x = lu.solve(b)
        d = x[: len(fi), None] * t1 + x[len(fi) :, None] * t2
        length = np.linalg.norm(d, axis=1)
        d *= np.minimum(1.0, reach * longest[fi] / np.maximum(length, 1e-300))[:, None]
        P[fi] += d
        P[fi] = projector.to_surface(P[fi])
    return P


def chord_offset(
    P: np.ndarray,
    Q: np.ndarray,
    projector: SurfaceProjector,
    movable: np.ndarray,
    fraction: float = 0.7,
    cap: float = 0.1,
    edges: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Vertices moved off the surface so that the quads straddle it instead of cutting chords.

    With every vertex on a curved surface, each quad lies on one side of it (inside on convex
    parts) and its distance to the surface peaks at the centre (the chord sag). Each movable
    vertex moves along its normal by ``fraction`` times the mean normal sag of its quads (the
    distance from the quad's centroid to its closest surface point), at most ``cap`` times its
    mean edge length, which halves the sag on both sides (a least-squares rather than an
    interpolating fit).

    Parameters
    ----------
    P : (m, 3) float64
        Vertices on the surface.
    Q : (q, 4) int64
    projector : SurfaceProjector
    movable : (m,) bool
        Vertices that may leave the surface (not on curves or corners); vertices on open edges
        of ``Q`` never move.
    fraction, cap : float
    edges : ((e, 2), (e,)) int64, optional
        :func:`crossgen.quad.edges.quad_edges` of ``Q``, if known.

    Returns
    -------
    (m, 3) float64
    """
    centre = P[Q].mean(axis=1)
    sag = projector.to_surface(centre) - centre  # (q, 3)
    N = quad_vertex_normals(P, Q)
    acc = scatter_add(Q.ravel(), np.repeat(sag, 4, axis=0), len(P))
    cnt = np.bincount(Q.ravel(), minlength=len(P)).astype(np.float64)
    along = np.einsum("ij,ij->i", acc, N) / np.maximum(cnt, 1.0)  # (m,)
    L = np.linalg.norm(P[Q] - P[np.roll(Q, -1, axis=1)], axis=2)  # (q, 4) edge k: corner k->k+1
    elen = np.bincount(
        Q.ravel(), weights=(0.5 * (L + np.roll(L, 1, axis=1))).ravel(), minlength=len(P)
    )
    elen /= np.maximum(cnt, 1.0)
    along = np.clip(fraction * along, -cap * elen, cap * elen)
    E, count = quad_edges(Q) if edges is None else edges
    movable = movable.copy()
    movable[E[count == 1].ravel()] = False
    return np.where(movable[:, None], P + along[:, None] * N, P)


def smooth_and_project(
    QV: np.ndarray,
    Q: np.ndarray,
    projector: SurfaceProjector,
    on_curve: np.ndarray,
    fixed: np.ndarray,
    iterations: int = 3,
    edges: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Smooth ``QV (m, 3)`` tangentially and reproject, keeping curve and corner vertices on them.

    Parameters
    ----------
    QV : (m, 3) float64
    Q : (q, 4) int64
    projector : SurfaceProjector
    on_curve : (m,) bool
        Vertices that belong on feature curves or boundary loops.
    fixed : (m,) bool
        Vertices that do not move (feature corners).
    iterations : int
    edges : ((e, 2), (e,)) int64, optional
        :func:`crossgen.quad.edges.quad_edges` of ``Q``, if known.

    Returns
    -------
    (m, 3) float64
    """
    E, _ = quad_edges(Q) if edges is None else edges
    m = len(QV)
    P = QV.copy()
    curve_edge = on_curve[E[:, 0]] & on_curve[E[:, 1]]
    Ec = E[curve_edge]
    free = ~on_curve & ~fixed
    slide = on_curve & ~fixed
    ends, others = np.concatenate([E[:, 0], E[:, 1]]), np.concatenate([E[:, 1], E[:, 0]])
    ends_c, others_c = np.concatenate([Ec[:, 0], Ec[:, 1]]), np.concatenate([Ec[:, 1], Ec[:, 0]])
    cnt = np.bincount(E.ravel(), minlength=m).astype(np.float64)
    cntc = np.bincount(Ec.ravel(), minlength=m).astype(np.float64)
    for _ in range(iterations):
        acc = scatter_add(ends, P[others], m)
        accc = scatter_add(ends_c, P[others_c], m)
        N = quad_vertex_normals(P, Q)
        target = acc / np.maximum(cnt, 1.0)[:, None]
        d = target - P
        d -= N * np.einsum("ij,ij->i", d, N)[:, None]
        new = P.copy()
        new[free] = P[free] + d[free]
        two = slide & (cntc == 2)  # a curve vertex between two curve neighbours
        new[two] = 0.5 * (P[two] + accc[two] / 2.0)
        new[free] = projector.to_surface(new[free])
        new[slide] = projector.to_curves(new[slide])
        P = new
    return P
