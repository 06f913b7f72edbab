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
from scipy.sparse import coo_matrix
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
    nb = points[neighbors]  # (n, k, 3)
    centered = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centered, centered)  # (n, 3, 3)
    _, vecs = np.linalg.eigh(cov)
    return np.ascontiguousarray(vecs[:, :, 0])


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
    signs = _orient(p, normals, idx)
    normals *= signs[:, None]
    area = np.maximum(dist[:, -1], 1e-12) ** 2  # local area ~ squared kNN radius
    return _vote(p, normals, area, _components(len(p), idx)[1])


def _graph(p: np.ndarray, normals: np.ndarray, idx: np.ndarray):
    n, k = idx.shape
    rows = np.repeat(np.arange(n), k - 1)
    cols = idx[:, 1:].reshape(-1)
    e = p[cols] - p[rows]
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
    ni, nj = normals[rows], normals[cols]
    cost = (
        1.0
        - np.abs(np.einsum("ij,ij->i", ni, nj))
        + 0.5 * (np.abs(np.einsum("ij,ij->i", ni, e)) + np.abs(np.einsum("ij,ij->i", nj, e)))
        + 1e-6  # zero would mean "no edge" to scipy
    )
    keep = rows != cols
    return coo_matrix((cost[keep], (rows[keep], cols[keep])), shape=(n, n)).tocsr()


def _components(n: int, idx: np.ndarray) -> tuple[int, np.ndarray]:
    rows = np.repeat(np.arange(n), idx.shape[1])
    adj = coo_matrix((np.ones(rows.size), (rows, idx.reshape(-1))), shape=(n, n))
    return connected_components(adj, directed=False)


def _orient(p: np.ndarray, normals: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Signs ``(n,)`` of +-1 making the normals consistent along the spanning tree."""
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
    return signs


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
