"""normals.py: normals of a point cloud, estimated by local PCA and consistently oriented.

1. Unoriented normals: the eigenvector of the smallest eigenvalue of the covariance
   of each point's ``k`` nearest neighbours (one batched ``eigh``).
2. Orientation (Hoppe et al. 1992): a minimum spanning tree of the symmetric kNN
   graph, edge cost ``1 - |n_i . n_j| + (|n_i . e| + |n_j . e|) / 2`` with ``e`` the
   unit edge direction, so the tree follows smooth sheets and avoids edges that jump
   between two close sheets. Signs are propagated from a seed per connected
   component: its point farthest from the component's centroid, whose normal is
   turned to point away from the centroid.
3. Global vote: for a closed surface the flux ``sum_i a_i n_i . (p_i - c)`` (``a_i``
   a local area estimate) is 3 x the enclosed volume, positive for outward normals;
   a component whose flux is clearly negative is flipped as a whole.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from crossgen.validate import validate_points

#: A component is flipped by the vote only when |flux| exceeds this share of sum |a_i n_i.(p_i-c)|.
VOTE_MARGIN = 0.1


def pca_normals(points: np.ndarray, neighbors: np.ndarray) -> np.ndarray:
    """Unoriented unit normals from the neighbourhoods ``neighbors``.

    Parameters
    ----------
    points : (n, 3) float64
    neighbors : (n, k) int64
        Indices of each point's neighbours (the point itself included).

    Returns
    -------
    (n, 3) float64
        Eigenvector of the smallest covariance eigenvalue per point, sign arbitrary.
    """
    cov = _covariances(points, neighbors)  # (n, 3, 3)
    _, vecs = np.linalg.eigh(cov)
    return np.ascontiguousarray(vecs[:, :, 0])


@numba.njit(cache=True)
def _covariances(points, neighbors):
    """Covariance matrix ``(n, 3, 3)`` of each point's neighbourhood."""
    n, k = neighbors.shape
    cov = np.zeros((n, 3, 3))
    for i in range(n):
        mean = np.zeros(3)
        for j in range(k):
            mean += points[neighbors[i, j]]
        mean /= k
        for j in range(k):
            d = points[neighbors[i, j]] - mean
            for a in range(3):
                for b in range(a, 3):
                    cov[i, a, b] += d[a] * d[b]
        for a in range(3):
            for b in range(a):
                cov[i, a, b] = cov[i, b, a]
    return cov


def estimate_normals(points: np.ndarray, k: int = 16) -> np.ndarray:
    """Consistently oriented, outward-pointing unit normals of a point cloud.

    Parameters
    ----------
    points : (n, 3) float
        At least 3 finite points.
    k : int
        Neighbours per point (the point itself included), 3 <= k.

    Returns
    -------
    (n, 3) float64
        Unit normals; outward for closed surfaces.
    """
    p = validate_points(points, "normals")
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 3:
        raise ValueError(f"normals: k must be an integer >= 3, not {k!r}")
    if len(p) < 3:
        raise ValueError(f"normals: need at least 3 points, got {len(p)}")
    k = int(min(k, len(p)))
    dist, idx = cKDTree(p).query(p, k=k, workers=-1)
    normals = pca_normals(p, idx)
    signs, labels = _orient(p, normals, idx)
    normals *= signs[:, None]
    area = np.maximum(dist[:, -1], 1e-12) ** 2  # local area ~ squared kNN radius
    return _vote(p, normals, area, labels)


def _graph(p: np.ndarray, normals: np.ndarray, idx: np.ndarray):
    """Symmetric-use kNN graph (CSR) with the orientation cost of the module docstring."""
    n, k = idx.shape
    rows = np.repeat(np.arange(n), k - 1)
    cols = idx[:, 1:].reshape(-1)
    keep = rows != cols
    rows, cols = rows[keep], cols[keep]
    cost = _edge_costs(p, normals, rows, cols)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n))])  # rows are sorted
    return csr_matrix((cost, cols, indptr), shape=(n, n))


@numba.njit(cache=True)
def _edge_costs(p, normals, rows, cols):
    """``1 - |n_i . n_j| + (|n_i . e| + |n_j . e|) / 2 + 1e-6`` per edge (zero means no edge)."""
    cost = np.zeros(rows.shape[0])
    for t in range(rows.shape[0]):
        i, j = rows[t], cols[t]
        ex, ey, ez = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1], p[j, 2] - p[i, 2]
        length = np.sqrt(ex * ex + ey * ey + ez * ez)
        if length > 0:
            ex, ey, ez = ex / length, ey / length, ez / length
        ax, ay, az = normals[i, 0], normals[i, 1], normals[i, 2]
        bx, by, bz = normals[j, 0], normals[j, 1], normals[j, 2]
        nn = abs(ax * bx + ay * by + az * bz)
        ne = abs(ax * ex + ay * ey + az * ez) + abs(bx * ex + by * ey + bz * ez)
        cost[t] = 1.0 - nn + 0.5 * ne + 1e-6
    return cost


def _orient(p: np.ndarray, normals: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signs ``(n,)`` of +-1 making the normals consistent along the spanning tree.

    Also returns the connected-component label ``(n,)`` of each point.
    """
    tree = minimum_spanning_tree(_graph(p, normals, idx))
    tree = tree + tree.T
    n_comp, labels = connected_components(tree, directed=False)
    signs = np.ones(len(p))
    for c in range(n_comp):
        members = np.flatnonzero(labels == c)
        centroid = p[members].mean(axis=0)
        seed = members[np.argmax(np.linalg.norm(p[members] - centroid, axis=1))]
        order, parent = breadth_first_order(tree, seed, directed=False)
        seed_sign = 1.0 if normals[seed] @ (p[seed] - centroid) >= 0 else -1.0
        _propagate(order, parent, normals, seed_sign, signs)
    return signs, labels


@numba.njit(cache=True)
def _propagate(order, parent, normals, seed_sign, signs):
    """Walk ``order`` (parents first) giving each node its parent's sign, flipped if opposed."""
    signs[order[0]] = seed_sign
    for t in range(1, order.shape[0]):
        i = order[t]
        j = parent[i]
        d = normals[i, 0] * normals[j, 0] + normals[i, 1] * normals[j, 1]
        d += normals[i, 2] * normals[j, 2]
        signs[i] = signs[j] if d >= 0 else -signs[j]


def _vote(p: np.ndarray, normals: np.ndarray, area: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Flip each component whose area-weighted outward flux is clearly negative."""
    for c in np.unique(labels):
        members = labels == c
        q = p[members]
        terms = area[members] * np.einsum("ij,ij->i", normals[members], q - q.mean(axis=0))
        if terms.sum() < -VOTE_MARGIN * np.abs(terms).sum():
            normals[members] *= -1.0
    return normals
