"""smooth.py: tangential smoothing of the quad mesh with reprojection onto the input surface.

Interior vertices move towards the centroid of their neighbours and are projected back to the
closest point of the input triangles; vertices on feature curves or boundary loops move along the
curve (centroid of their curve neighbours) and are projected onto the curve's segments; feature
corners stay fixed.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import cKDTree


@numba.njit(cache=True, error_model="numpy")
def _closest_on_triangle(p, a, b, c):
    """Closest point to p on triangle abc (Voronoi-region case analysis)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = ab @ ap
    d2 = ac @ ap
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = p - b
    d3 = ab @ bp
    d4 = ac @ bp
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return a + ab * (d1 / (d1 - d3))
    cp = p - c
    d5 = ab @ cp
    d6 = ac @ cp
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return a + ac * (d2 / (d2 - d6))
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))
    total = va + vb + vc
    if total <= 1e-300:  # degenerate triangle
        return a
    denom = 1.0 / total
    return a + ab * (vb * denom) + ac * (vc * denom)


@numba.njit(cache=True)
def _project_triangles(points, cand, V, F):
    out = np.zeros_like(points)
    for i in range(len(points)):
        best = np.inf
        out[i] = V[F[cand[i, 0], 0]]
        for t in cand[i]:
            q = _closest_on_triangle(points[i], V[F[t, 0]], V[F[t, 1]], V[F[t, 2]])
            d = np.sum((q - points[i]) ** 2)
            if d < best:
                best = d
                out[i] = q
    return out


@numba.njit(cache=True)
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


class SurfaceProjector:
    """Closest points on a triangle mesh and on a set of its edges (feature curves).

    Candidates come from a k-d tree over triangle centroids (edge midpoints), so the mesh should
    have short edges compared with the distances projected over (``prepare.refine_long_edges``).
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, feature_edges: np.ndarray, k: int = 8):
        self.V, self.F, self.S = V, F, feature_edges
        self.k = k
        self.tri_tree = cKDTree(V[F].mean(axis=1))
        self.seg_tree = cKDTree(V[feature_edges].mean(axis=1)) if len(feature_edges) else None

    def to_surface(self, points: np.ndarray) -> np.ndarray:
        """Closest points on the triangles, ``(n, 3)``."""
        k = min(self.k, len(self.F))
        _, cand = self.tri_tree.query(points, k=k, workers=-1)
        cand = np.asarray(cand, dtype=np.int64).reshape(len(points), k)
        return _project_triangles(points, cand, self.V, self.F)

    def to_curves(self, points: np.ndarray) -> np.ndarray:
        """Closest points on the feature edges, ``(n, 3)``."""
        if self.seg_tree is None or len(points) == 0:
            return points.copy()
        k = min(self.k, len(self.S))
        _, cand = self.seg_tree.query(points, k=k, workers=-1)
        cand = np.asarray(cand, dtype=np.int64).reshape(len(points), k)
        return _project_segments(points, cand, self.V, self.S)


def quad_vertex_normals(QV: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Unit vertex normals of a quad mesh from the corner cross products, ``(m, 3)``."""
    N = np.zeros_like(QV)
    for k in range(4):
        a = QV[Q[:, (k + 1) % 4]] - QV[Q[:, k]]
        b = QV[Q[:, (k + 3) % 4]] - QV[Q[:, k]]
        np.add.at(N, Q[:, k], np.cross(a, b))
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-30)


def smooth_and_project(
    QV: np.ndarray,
    Q: np.ndarray,
    projector: SurfaceProjector,
    on_curve: np.ndarray,
    fixed: np.ndarray,
    iterations: int = 3,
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

    Returns
    -------
    (m, 3) float64
    """
    E = np.unique(np.sort(np.stack([Q, np.roll(Q, -1, axis=1)], 2).reshape(-1, 2), axis=1), axis=0)
    m = len(QV)
    P = QV.copy()
    curve_edge = on_curve[E[:, 0]] & on_curve[E[:, 1]]
    Ec = E[curve_edge]
    free = ~on_curve & ~fixed
    slide = on_curve & ~fixed
    for _ in range(iterations):
        acc = np.zeros_like(P)
        cnt = np.zeros(m)
        np.add.at(acc, E[:, 0], P[E[:, 1]])
        np.add.at(acc, E[:, 1], P[E[:, 0]])
        np.add.at(cnt, E.ravel(), 1.0)
        accc = np.zeros_like(P)
        cntc = np.zeros(m)
        np.add.at(accc, Ec[:, 0], P[Ec[:, 1]])
        np.add.at(accc, Ec[:, 1], P[Ec[:, 0]])
        np.add.at(cntc, Ec.ravel(), 1.0)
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
