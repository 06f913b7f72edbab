"""normals.py: normals of a point cloud, estimated by local PCA and consistently oriented.

1. Unoriented normals: the eigenvector of the smallest eigenvalue of the covariance
   of each point's ``k`` nearest neighbours (one batched ``eigh``). On a noisy cloud the
   noise fills a small neighbourhood (1 % noise, 150k points, k = 16: 23 % of the normals
   within 25 degrees), so the PCA neighbourhood doubles until its median surface variation
   is that of a surface (:func:`pca_size`).
2. Orientation (Hoppe et al. 1992): a minimum spanning tree of the symmetric kNN
   graph, edge cost ``1 - |n_i . n_j| + (|n_i . e| + |n_j . e|) / 2`` with ``e`` the
   unit edge direction, so the tree follows smooth sheets and avoids edges that jump
   between two close sheets. Signs are propagated from a seed per connected
   component: its point farthest from the component's centroid, whose normal is
   turned to point away from the centroid.
3. Global vote: for a closed surface the flux ``sum_i a_i n_i . (p_i - c)`` (``a_i``
   a local area estimate) is 3 x the enclosed volume, positive for outward normals;
   a component whose flux is clearly negative is flipped as a whole.
4. Thin sheets (walls thinner than a few sample spacings, sharp rims): Hoppe's cost
   cannot tell the two sides of a sheet apart. The check is the chord-reflection
   relation: for two nearby points ``i, j`` of a surface with unit chord ``e``, the
   reflection ``H = I - 2 e e^T`` across the chord's bisector plane maps the oriented
   normal at ``j`` onto the one at ``i`` (exact on a sphere; on both sides of a thin
   wall or gap, where ``n_i = -n_j`` and ``e`` runs along them; and across a right-angle
   edge). ``g_ij = n_i . H n_j`` is near +1 for consistently oriented neighbours and
   near -1 where one of them is flipped. When more than :data:`INCONSISTENT_SHARE` of
   the points have a neighbour with ``g < -0.5``, the normals are estimated a second
   way: wider neighbourhoods (:data:`THIN_K`), PCA re-weighted by the offset from the
   point's plane (so the other side of a wall drops out), and a spanning tree on
   ``1 - |g|`` whose edges carry the sign of ``g``; the result with fewer inconsistent
   points is kept (measured in docs/BENCHMARKS.md, "IO and normals"). Noise also makes
   ``g`` inconsistent, so above :data:`PROBE_POINTS` points both estimates are first
   compared on a patch of that many points (same density) around an inconsistent point,
   and the full second estimate runs only if it wins there.
5. Noisy clouds (the PCA neighbourhood grew, step 1) are oriented at random centres
   (:func:`_noisy_normals`), where two things replace the sign propagation wherever
   they can tell: an inside/outside grid of the cloud (:func:`solid_grid`,
   :func:`solid_signs`: a normal points to the side where a ray leaves the wall into the
   outside, or across a gap between close parts), and, where a neighbourhood holds both
   sides of a wall thinner than it (:func:`two_sheet_centres`: the residuals about a
   fitted height quadric are bimodal), the side of the wall's middle a point lies on. The
   grid's signs also steer the spectral sign solve (:func:`spectral_signs` with a prior),
   so parts it cannot see (rims, thin rods, open sheets) follow their sure neighbours.
   Measured on the 24 validation draws at 1 % noise in docs/MODEL.md, "Normal orientation
   of noisy thin walls (session 6)".
6. Sharp edges of noisy clouds: a wide neighbourhood that straddles an edge fits a plane
   between the two faces. Where the nearest centre's height quadric (fitted for step 5)
   fits clearly worse than most, the point takes instead the normal at itself of the
   quadric of one of its nearby centres, the one that best fits the point's own nearest
   points: an offset neighbourhood on the point's side of the edge (:func:`_sharp_normals`).
   Measured in docs/MODEL.md, "Noisy normals at sharp edges (session 7)".
7. Last on noisy clouds, a bilateral filter in normal space (:func:`bilateral_normals`): a few
   rounds of averaging each normal with its nearest points' normals, weighted by how close
   they are in angle, so the two faces of an edge do not mix. It removes most of the noise the
   quadrics of step 6 add on smooth parts, which lets step 6 run at more points (session 8).
"""

from __future__ import annotations

import numba
import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix, diags, identity
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.sparse.linalg import eigsh, spsolve
from scipy.spatial import cKDTree

from crossgen.validate import validate_points

#: A component is flipped by the vote only when |flux| exceeds this share of sum |a_i n_i.(p_i-c)|.
VOTE_MARGIN = 0.1
#: Share of points with a clearly inconsistent neighbour (``g < -0.5``) above which the
#: thin-sheet estimate is tried as well (measured: at most 0.06 on the shared meshes the
#: first estimate orients well, 0.34-0.63 on the paper-thin ones).
INCONSISTENT_SHARE = 0.02
#: Neighbours per point of the thin-sheet estimate.
THIN_K = 24
#: Re-weighting passes of the thin-sheet PCA and the width of its weight (share of the
#: distance to the farthest neighbour).
THIN_PASSES, THIN_WIDTH = 5, 0.2
#: Noise adaptation of the PCA neighbourhood: while the median surface variation (smallest
#: covariance eigenvalue over the trace) of :data:`SCALE_PROBES` sample points exceeds
#: :data:`NOISE_VARIATION`, noise rather than the surface fills the neighbourhood, and its size
#: doubles, up to :data:`MAX_PCA_K` (measured by a one-off script on bunny samples: clean
#: surfaces 0.0006-0.002 at k = 16, 0.5-2 % noise 0.09-0.18; outcome in docs/BENCHMARKS.md,
#: "Noisy clouds").
NOISE_VARIATION, MAX_PCA_K, SCALE_PROBES = 0.08, 256, 2000
#: A cloud whose median variation among its ``LOCAL_K`` nearest points stays at most
#: ``LOCAL_VARIATION`` is clean (measured: paper-thin sheets 0-0.007, 0.25 % noise 0.028-0.066).
LOCAL_K, LOCAL_VARIATION = 6, 0.02
#: Centres whose covariances a point averages when the PCA neighbourhood has grown.
COARSE_BLEND = 4
#: Larger inputs first compare both estimates on a patch of this many points around an
#: inconsistent one (the whole thin-sheet estimate costs about 3x the first one).
PROBE_POINTS = 20_000
#: Inside/outside grid of noisy clouds (:func:`solid_signs`): cells along the longest side of
#: the box, and the fewest cells of a free component that counts as inside (smaller ones are
#: gaps among the noisy points of a wall).
GRID_RES, MIN_INTERIOR_CELLS = 128, 125
#: A centre whose neighbourhood's quadric residuals have a mean kurtosis (over its nearest
#: centres) below this holds two sheets (:func:`two_sheet_centres`).
TWO_SHEET_KURTOSIS = 2.5
#: A noisy cloud keeps the spanning tree's signs instead of the centres' only when that
#: makes this share fewer of the centres inconsistent with their nearest centres (chords
#: longer than the noise; among neighbouring points the share is 0.75-0.89 under 1 % noise
#: either way, so it measures the noise). Chosen on training draws at 1 % noise (session 10):
#: where the tree is right it wins by 0.24-0.26, elsewhere by at most 0.06.
TREE_MARGIN = 0.1
#: Sharp edges of noisy clouds (:func:`_sharp_normals`): a point whose nearest centre's quadric
#: fits worse than ``SHARP_GATE`` x the median takes the best-fitting quadric among its
#: ``SHARP_CANDIDATES`` nearest centres, judged on its ``SHARP_LOCAL_K`` nearest points (chosen
#: on training draws at 1 % noise, with the filter below: session 8 1.0, about half the points;
#: session 7 had 1.3 without the filter, where 1.2 already cost smooth shapes 0.1-0.2 degrees;
#: session 10 0.7, with the filter over 64 points, by occupancy IoU: docs/MODEL.md, "Noisy
#: normals at sharp edges" and "Estimated normals and IoU (session 10)").
SHARP_CANDIDATES, SHARP_GATE, SHARP_LOCAL_K = 16, 0.7, 64
#: The normals on which a noisy cloud's signs are decided take the sharp-edge step only where
#: the fit is worse than this x the median (session 7's setting, so the signs are its signs).
SIGN_GATE = 1.3
#: Bilateral filter of noisy clouds' normals (:func:`bilateral_normals`): rounds, nearest points
#: per point and the angle width in degrees (chosen on training draws at 1 % noise, session 8;
#: 32 -> 64 nearest in session 10, with ``SHARP_GATE`` 0.7).
FILTER_ROUNDS, FILTER_K, FILTER_ANGLE = 2, 64, 30.0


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
    return _smallest_eigenvectors(_covariances(points, neighbors))


def _smallest_eigenvectors(cov: np.ndarray) -> np.ndarray:
    """Unit eigenvector ``(n, 3)`` of the smallest eigenvalue of each ``cov (n, 3, 3)``."""
    return np.ascontiguousarray(np.linalg.eigh(cov)[1][:, :, 0])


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


def _tree_order(tree: cKDTree, rows: np.ndarray) -> np.ndarray:
    """Order of points of ``tree`` along its leaves, so that nearby queries follow each other.

    A k-d tree query of points in the tree's own order costs about half of one in random
    order and gives the same answers (a noisy 150k cloud, k = 32: 2.26 s -> 1.21 s CPU;
    ``/tmp/s9n/qexp.py``, 17:45 UTC, load 5.1).

    Parameters
    ----------
    tree : ``cKDTree``
    rows : (q,) int64
        Indices of the points into ``tree.data`` (for all of them, ``tree.indices`` is the order).

    Returns
    -------
    (q,) int64
        A permutation of ``range(q)``: ``rows[order]`` runs along the leaves.
    """
    rank = np.zeros(tree.n, dtype=np.int64)
    rank[tree.indices] = np.arange(tree.n)
    return np.argsort(rank[rows], kind="stable")


def _query(
    tree: cKDTree, x: np.ndarray, k: int, order: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``tree.query(x, k, workers=-1)``, the queries taken in ``order`` (:func:`_tree_order`).

    Parameters
    ----------
    tree : ``cKDTree``
    x : (q, 3) float64
    k : int
    order : (q,) int64
        A permutation of ``range(q)``, nearby points of ``x`` next to each other.

    Returns
    -------
    dist, idx : (q, k) float64, int64 (``(q,)`` for ``k = 1``), as ``cKDTree.query``
    """
    d, i = tree.query(x[order], k=k, workers=-1)
    dist, idx = np.zeros_like(d), np.zeros_like(i)
    dist[order], idx[order] = d, i
    return dist, idx


def estimate_normals(points: np.ndarray, k: int = 16, adaptive: bool = True) -> np.ndarray:
    """Consistently oriented, outward-pointing unit normals of a point cloud.

    Parameters
    ----------
    points : (n, 3) float
        At least 3 finite points.
    k : int
        Neighbours per point (the point itself included), 3 <= k.
    adaptive : bool
        Grow the PCA neighbourhood beyond ``k`` on noisy clouds (:func:`pca_size`); the
        orientation graph keeps ``k`` neighbours.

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
    tree = cKDTree(p)
    k_pca = pca_size(p, tree, k) if adaptive else k
    if k_pca == k:
        dist, idx = _query(tree, p, k, tree.indices)
        return _oriented(p, tree, dist, idx, pca_normals(p, idx))
    # noise fills k neighbours (step 1): spectral signs at the centres' scale held to the
    # inside/outside grid, or the spanning tree and thin-sheet check of the same normals
    # where that is clearly more consistent (walls as thin as the spacing look noisy too)
    # the signs are chosen on session 7's normals (the spanning tree flips whole branches
    # on small changes of its input); the sharper directions, filtered (step 7), take them
    wide, sharper, dist, near, rows, c_idx = _noisy_normals(p, tree, k_pca, k, max(k, FILTER_K))
    dist, idx = np.ascontiguousarray(dist[:, :k]), np.ascontiguousarray(near[:, :k])
    sharper = bilateral_normals(sharper, near[:, :FILTER_K], order=tree.indices)
    tree_signs = _oriented(p, tree, dist, idx, wide.copy())
    c = p[rows]  # judged at the centres' scale, where the chords are longer than the noise
    tree_share = inconsistent_share(c, np.ascontiguousarray(tree_signs[rows]), c_idx)
    if tree_share < inconsistent_share(c, np.ascontiguousarray(wide[rows]), c_idx) - TREE_MARGIN:
        wide = tree_signs
    return np.where((np.einsum("ij,ij->i", sharper, wide) < 0)[:, None], -sharper, sharper)


def _oriented(
    p: np.ndarray, tree: cKDTree, dist: np.ndarray, idx: np.ndarray, normals: np.ndarray
) -> np.ndarray:
    """Steps 2-4 on unoriented ``normals (n, 3)`` over the kNN ``dist, idx (n, k)``."""
    k = idx.shape[1]
    signs, labels = _orient(p, normals, _graph(p, normals, idx))
    normals *= signs[:, None]
    area = np.maximum(dist[:, -1], 1e-12) ** 2  # local area ~ squared kNN radius
    normals = _vote(p, normals, area, labels)
    bad = _inconsistent_points(p, normals, idx)
    share = float(bad.mean())
    if share <= INCONSISTENT_SHARE or len(p) <= THIN_K:
        return normals
    if len(p) > PROBE_POINTS:  # noisy clouds are inconsistent too: try a patch first
        centre = p[np.random.default_rng(0).choice(np.flatnonzero(bad))]
        _, sub = tree.query(centre, k=PROBE_POINTS)  # the patch keeps the sample density
        sub = np.sort(sub)
        q, q_tree = p[sub], cKDTree(p[sub])
        _, q_idx = _query(q_tree, q, k, q_tree.indices)
        q_thin = _thin_sheet_normals(q, q_tree)
        if inconsistent_share(q, q_thin, q_idx) >= inconsistent_share(q, normals[sub], q_idx):
            return normals
    thin = _thin_sheet_normals(p, tree)
    return thin if inconsistent_share(p, thin, idx) < share else normals


def pca_size(points: np.ndarray, tree: cKDTree, k: int) -> int:
    """Neighbours per point for the PCA of a cloud whose noise is unknown.

    Median surface variations ``l0 / (l0 + l1 + l2)`` (covariance eigenvalues, ascending)
    over :data:`SCALE_PROBES` random points decide. A clean cloud is planar among its
    :data:`LOCAL_K` nearest points (variation at most :data:`LOCAL_VARIATION`; paper-thin
    sheets too, whose ``k`` neighbours may span both sides) and keeps ``k``. Otherwise the
    size starts at ``k`` and doubles while the variation stays above :data:`NOISE_VARIATION`,
    up to :data:`MAX_PCA_K`.

    Parameters
    ----------
    points : (n, 3) float64
    tree : ``cKDTree`` of ``points``
    k : int
        Smallest size, >= 3.

    Returns
    -------
    int
        Between ``min(k, n)`` and ``min(max(k, MAX_PCA_K), n)``.
    """
    n = len(points)
    rows = np.random.default_rng(0).choice(n, min(n, SCALE_PROBES), replace=False)
    probes, order = points[rows], _tree_order(tree, rows)

    def variation(size: int) -> float:
        _, idx = _query(tree, probes, size, order)
        w = np.linalg.eigvalsh(_covariances(points, idx.reshape(len(probes), -1)))
        return float(np.median(w[:, 0] / np.maximum(w.sum(1), 1e-300)))

    size = min(k, n)
    if n <= LOCAL_K or variation(LOCAL_K) <= LOCAL_VARIATION:
        return size
    while size < min(MAX_PCA_K, n) and variation(size) > NOISE_VARIATION:
        size = min(2 * size, MAX_PCA_K, n)
    return size


def _noisy_normals(
    p: np.ndarray, tree: cKDTree, k: int, k_base: int, k_near: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Oriented normals ``(n, 3)`` of a noisy cloud from PCA over ``k`` neighbours, twice,
    the cloud's ``k_near``-nearest ``dist, near (n, min(k_near, n))`` (:func:`_nearest`), and
    the centres: their rows of ``p`` ``(m,)`` and ``k_base``-nearest centres ``(m, k_base)``.

    A wide neighbourhood hardly changes between nearby points, so the covariance is taken
    at a random ``k_base / k`` share of the points, the centres (each over its ``k`` nearest
    points of the whole cloud: a ``k = 256`` query of every point cost 20 s at 150k points),
    and every point averages the covariances of its :data:`COARSE_BLEND` nearest centres.
    The centres' signs come from :func:`spectral_signs` on their ``k_base``-nearest graph (a
    spanning tree flips whole branches on one wrong edge, and noise makes many), held to the
    inside/outside test of :func:`solid_signs` where it is sure, then the vote of step 3; each
    point takes the sign of its nearest centre, except on two-sheet centres
    (:func:`two_sheet_centres`), where it takes the side of the sheets' middle it lies on.
    Then, where the nearest centre's quadric fits worse than :data:`SIGN_GATE` times the
    median (sharp edges; not on two-sheet centres), the normal is that of
    :func:`_sharp_normals`, turned to the side found above: the first result, on which
    :func:`estimate_normals` decides the signs (session 7's normals). The second has
    :func:`_sharp_normals` wherever the fit is worse than :data:`SHARP_GATE` times the median
    (:func:`estimate_normals` filters it with :func:`bilateral_normals` and gives it the signs).
    """
    n = len(p)
    m = max(min(n, COARSE_BLEND, k_base), int(np.ceil(n * k_base / k)))
    rows = np.sort(np.random.default_rng(0).choice(n, m, replace=False))
    c, c_order = p[rows], _tree_order(tree, rows)
    # the centres' neighbourhoods in tree order (memory locality), results put back in place
    dist, idx = tree.query(c[c_order], k=k, workers=-1)
    cov = np.zeros((m, 3, 3))
    cov[c_order] = _covariances(p, idx)
    frames = np.ascontiguousarray(np.linalg.eigh(cov)[1].transpose(0, 2, 1))  # rows: n, t1, t2
    c_normals = frames[:, 0].copy()
    c_tree = cKDTree(c)
    c_dist, c_idx = _query(c_tree, c, min(k_base, m), c_order)
    quadrics, kurtosis, variance = np.zeros((m, 6)), np.zeros(m), np.zeros(m)
    fits = _quadric_fits(p, c[c_order], np.ascontiguousarray(frames[c_order]), idx)
    quadrics[c_order], kurtosis[c_order], variance[c_order] = fits
    two = two_sheet_centres(kurtosis, c_idx)
    radius = float(np.median(tree.query(p[:: max(1, n // 2000)], k=k_base)[0][:, -1]))
    reach = 2.0 * float(np.median(dist[:, -1]))
    grid = solid_grid(p, radius)
    prior = np.zeros(m)
    if grid is not None:
        c_signs, sure = solid_signs(grid, c, c_normals, radius, reach)
        prior = np.where(sure & ~two, c_signs, 0.0)
    signs, labels = spectral_signs(c, c_normals, c_idx, prior=prior)
    c_normals = _vote(c, c_normals * signs[:, None], np.maximum(c_dist[:, -1], 1e-12) ** 2, labels)
    # one query for the blend's nearest centres and the sharp-edge candidates of step 6
    near, cand = _nearest_centres(c_tree, p, min(COARSE_BLEND, m), tree.indices)
    normals = _smallest_eigenvectors(cov[near].mean(axis=1))
    first = near[:, 0]
    flip = np.einsum("ij,ij->i", normals, c_normals[first]) < 0
    normals[flip] *= -1
    sure = np.zeros(n, dtype=bool)
    if grid is not None:  # the grid is sure of a point's side wherever it sees an inside
        p_signs, sure = solid_signs(grid, p, normals, radius, reach)
        normals[sure] *= p_signs[sure, None]
    on_two = np.flatnonzero(two[first] & ~sure)
    if len(on_two):  # both sides of a wall: the side of the sheets' middle the point is on
        f = first[on_two]
        side = _sheet_side(p[on_two], c[f], frames[f], quadrics[f])
        up = np.einsum("ij,ij->i", normals[on_two], frames[f, 0]) >= 0
        normals[on_two] *= np.where(up == (side >= 0), 1.0, -1.0)[:, None]
    # sharp edges (step 6): where the nearest centre's quadric fits worse than most, the
    # quadric of an offset centre on the point's side of the edge; not on two-sheet centres
    ratio = np.where(two[first], 0.0, variance[first] / np.median(variance))
    edge = np.flatnonzero(ratio > min(SHARP_GATE, SIGN_GATE))
    sharper = normals.copy()
    k_near = min(k_near, n)
    edge = edge[_tree_order(tree, edge)]  # tree order: memory locality, same results
    k_edge = max(k_near, min(SHARP_LOCAL_K, n))
    slot = np.zeros(m, dtype=np.int64)
    slot[c_order] = np.arange(m)  # each centre's row of the centres' query
    dist, near = _nearest_points(p, tree, k_edge, c[c_order], idx, dist, slot[first])
    e_near = near[edge]
    if k_near < k_edge:
        dist, near = _nearest(tree, k_near, np.arange(n), dist, near)
    if len(edge):
        pts = e_near[:, : min(SHARP_LOCAL_K, n)]
        sharp = _sharp_normals(p[edge], p, pts, c, cand[edge], frames, quadrics, variance)
        turn = np.einsum("ij,ij->i", sharp, normals[edge]) < 0
        sharp = np.where(turn[:, None], -sharp, sharp)
        for out, gate in ((sharper, SHARP_GATE), (normals, SIGN_GATE)):
            keep = ratio[edge] > gate
            out[edge[keep]] = sharp[keep]
    return normals, sharper, dist, near, rows, c_idx


def _nearest(
    tree: cKDTree, k: int, rows: np.ndarray, r_dist: np.ndarray, r_near: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``tree.query(tree.data, k)``, reusing a wider query already made at some of the points.

    A row of the wider query whose first ``k + 1`` distances are strictly increasing holds
    the ``k`` nearest points in the only order there is, so its first ``k`` columns are the
    answer; the other points (ties: duplicate points) are queried anew.

    Parameters
    ----------
    tree : ``cKDTree`` of the cloud, ``n`` points
    k : int
        Neighbours per point, at most ``n``.
    rows : (q,) int64
        Points queried already, ``r_dist, r_near (q, kr)`` their ``kr >= k`` nearest.

    Returns
    -------
    dist, near : (n, k) float64, int64
    """
    n = tree.n
    dist, near = np.zeros((n, k)), np.zeros((n, k), dtype=np.int64)
    if r_dist.shape[1] == k:
        sure = np.ones(len(rows), dtype=bool)
    else:
        sure = (np.diff(r_dist[:, : k + 1], axis=1) > 0).all(axis=1)
    if sure.all():  # the same rows, without the boolean-mask copies of both tables
        dist[rows], near[rows] = r_dist[:, :k], r_near[:, :k]
    else:
        dist[rows[sure]], near[rows[sure]] = r_dist[sure, :k], r_near[sure, :k]
    left = np.ones(n, dtype=bool)
    left[rows[sure]] = False
    left = np.flatnonzero(left)
    left = left[_tree_order(tree, left)]
    d, i = tree.query(tree.data[left], k=k, workers=-1)
    dist[left], near[left] = d.reshape(len(left), k), i.reshape(len(left), k)
    return dist, near


def _nearest_points(
    p: np.ndarray,
    tree: cKDTree,
    k: int,
    centres: np.ndarray,
    balls: np.ndarray,
    ball_dist: np.ndarray,
    slot: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``tree.query(p, k)`` of every point, most rows read off its nearest centre's neighbourhood.

    Every point within ``r`` of a point ``x`` lies within ``|x - c| + r`` of a centre ``c``, so
    where that is less than ``R``, the distance of ``c``'s farthest neighbour in ``balls``, the
    ball holds every such point: where ``r`` is the ``(k + 1)``-th smallest distance from ``x``
    to the ball's points, the ball holds ``x``'s ``k + 1`` nearest points, and where their
    distances strictly increase, the ``k`` nearest in the only order there is (as in
    :func:`_nearest`). The distances are the k-d tree's, bit for bit (the squared coordinate
    differences summed in axis order, then the square root). The other points are queried:
    about a quarter of a 150k-point cloud at 1 % noise (``K = 256``, ``k = 64``), where the
    whole costs about 0.6 of the query of every point (docs/BENCHMARKS.md, "The product
    path's CPU time (session 13)").

    Parameters
    ----------
    p : (n, 3) float64, the points of ``tree``
    k : int, at most ``n``
    centres : (m, 3) float64
    balls, ball_dist : (m, K) int64, float64
        Each centre's ``K`` nearest points, nearest first, and their distances
        (``tree.query(centres, K)``).
    slot : (n,) int64
        Each point's nearest centre (a row of ``centres``; another centre gives the same
        result, only more points are queried).

    Returns
    -------
    dist, near : (n, k) float64, int64, as ``tree.query(p, k)``
    """
    order = tree.indices  # the points along the tree's leaves: memory locality
    dist, near, ok = _nearest_in_balls(p, order, centres, balls, ball_dist, slot, k)
    left = order[~ok[order]]
    if len(left):
        d, i = tree.query(p[left], k=k, workers=-1)
        dist[left], near[left] = d.reshape(len(left), k), i.reshape(len(left), k)
    return dist, near


@numba.njit(cache=True)
def _nearest_in_balls(p, order, centres, balls, ball_dist, slot, k):
    """The rows of :func:`_nearest_points` its balls answer: ``dist, near (n, k)``, ``ok (n,)``.

    Per point (taken in ``order``) the ``k + 1`` smallest squared distances to its ball's
    points, kept sorted by insertion; the ball's points come nearest its centre first, so the
    scan stops at the first one farther from the centre than ``|x - c| + r`` (``r`` the
    ``(k + 1)``-th distance so far): it and the points after it, and those outside the ball,
    are farther than ``r`` from ``x``.
    """
    n, size = p.shape[0], balls.shape[1]
    dist, near = np.zeros((n, k)), np.zeros((n, k), dtype=np.int64)
    ok = np.zeros(n, dtype=np.bool_)
    if size <= k:
        return dist, near, ok
    sq, at = np.zeros(k + 1), np.zeros(k + 1, dtype=np.int64)
    slack = 1.0 + 1e-12  # rounding of the distances: the test must hold for the exact ones
    for i in order:
        b = slot[i]
        d0, d1 = p[i, 0] - centres[b, 0], p[i, 1] - centres[b, 1]
        d2 = p[i, 2] - centres[b, 2]
        to_centre = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        filled, bound = 0, np.inf
        for j in range(size):
            if ball_dist[b, j] > bound:
                ok[i] = True
                break
            y = balls[b, j]
            d0, d1, d2 = p[i, 0] - p[y, 0], p[i, 1] - p[y, 1], p[i, 2] - p[y, 2]
            s = d0 * d0
            s += d1 * d1
            s += d2 * d2
            if filled <= k:
                pos = filled
                filled += 1
            elif s < sq[k]:
                pos = k
            else:
                continue
            while pos > 0 and sq[pos - 1] > s:
                sq[pos], at[pos] = sq[pos - 1], at[pos - 1]
                pos -= 1
            sq[pos], at[pos] = s, y
            if filled > k:
                bound = (to_centre + np.sqrt(sq[k])) * slack
        if not ok[i]:  # the whole ball scanned: the points outside it are at ball_dist or more
            ok[i] = filled > k and ball_dist[b, size - 1] > (to_centre + np.sqrt(sq[k])) * slack
        last = np.sqrt(sq[k])
        for j in range(k - 1, -1, -1):  # the k + 1 distances must strictly increase
            if not ok[i]:
                break
            r = np.sqrt(sq[j])
            ok[i] = r < last
            dist[i, j], near[i, j], last = r, at[j], r
    return dist, near, ok


def bilateral_normals(
    normals: np.ndarray,
    neighbors: np.ndarray,
    angle: float = FILTER_ANGLE,
    rounds: int = FILTER_ROUNDS,
    order: np.ndarray | None = None,
) -> np.ndarray:
    """Normals filtered in normal space: faces that meet at an edge do not mix.

    Each round, every normal becomes the normalised sum of its neighbours' normals
    ``s_ij w_ij n_j``, with ``w_ij = exp(-((1 - |n_i . n_j|) / (1 - cos angle))^2)`` and
    ``s_ij = sign(n_i . n_j)``: neighbours within about ``angle`` count, those across an edge
    hardly. Orientation is ignored (both sides of a thin wall average alike) and each output
    keeps the sign of its input.

    Parameters
    ----------
    normals : (n, 3) float64
        Unit normals.
    neighbors : (n, k) int64
        Each point's nearest points (itself included).
    angle : float
        Width of the angle weight, degrees, in (0, 90].
    rounds : int
        Filter rounds, >= 0.
    order : (n,) int64, optional
        Order in which to filter the points, a permutation (nearby points next to each other,
        :func:`_tree_order`, reads memory in a better order); the result does not depend on it.

    Returns
    -------
    (n, 3) float64
        Unit normals, each on the side of its input (``out_i . normals_i > 0``).
    """
    width = 1.0 - np.cos(np.radians(angle))
    out = np.ascontiguousarray(normals, dtype=np.float64)
    order = np.arange(len(out)) if order is None else np.asarray(order, dtype=np.int64)
    for _ in range(rounds):
        out = _bilateral_round(out, np.ascontiguousarray(neighbors, dtype=np.int64), width, order)
    return out


@numba.njit(cache=True)
def _bilateral_round(n, idx, width, order):
    """One round of :func:`bilateral_normals`, points taken in ``order``: ``(n, 3)`` normals."""
    out = np.empty_like(n)
    for i in order:
        acc = np.zeros(3)
        for t in range(idx.shape[1]):
            j = idx[i, t]
            d = n[i, 0] * n[j, 0] + n[i, 1] * n[j, 1] + n[i, 2] * n[j, 2]
            w = np.exp(-(((1.0 - abs(d)) / width) ** 2))
            w = w if d >= 0 else -w
            for a in range(3):
                acc[a] += w * n[j, a]
        length = np.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
        for a in range(3):
            out[i, a] = acc[a] / length
    return out


def _sharp_normals(
    x: np.ndarray,
    p: np.ndarray,
    pts: np.ndarray,
    c: np.ndarray,
    candidates: np.ndarray,
    frames: np.ndarray,
    quadrics: np.ndarray,
    variance: np.ndarray,
) -> np.ndarray:
    """Unoriented normals ``(q, 3)`` at points ``x`` of a noisy cloud near its sharp edges.

    A centre's wide neighbourhood that straddles an edge fits a plane (and quadric) between
    the faces. Each point takes, among the height quadrics of its :data:`SHARP_CANDIDATES`
    nearest centres, the one that best fits its own :data:`SHARP_LOCAL_K` nearest points
    (mean squared height residual plus the quadric's own residual variance over its
    neighbourhood): an offset neighbourhood on the point's side of the edge. The normal is
    that quadric's at the point.

    Parameters
    ----------
    x : (q, 3) float64
        Points of the cloud ``p (n, 3)``, best in the order of its k-d tree's leaves
        (:func:`_tree_order`: memory locality; the result does not depend on it).
    pts : (q, SHARP_LOCAL_K) int64
        Each point's nearest points of the cloud (itself included).
    c : (m, 3) float64
        The centres (:func:`_noisy_normals`).
    candidates : (q, min(SHARP_CANDIDATES, m)) int64
        Each point's :data:`SHARP_CANDIDATES` nearest centres, nearest first
        (:func:`_nearest_centres`).
    frames, quadrics, variance : (m, 3, 3), (m, 6), (m,) float64
        Each centre's frame (rows: normal, two tangents) and :func:`_quadric_fits`.

    Returns
    -------
    (q, 3) float64
        Unit normals, signs arbitrary.
    """
    cand = np.ascontiguousarray(candidates).reshape(len(x), -1)
    pts = np.ascontiguousarray(pts)
    best = _best_quadric(p, pts, cand, c, frames, quadrics, variance)
    return _quadric_normals(x, best, c, frames, quadrics)


def _nearest_centres(
    c_tree: cKDTree, p: np.ndarray, k: int, order: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest centres of every point and its :data:`SHARP_CANDIDATES` nearest, from
    one query (queries in ``order``, :func:`_tree_order`).

    A row whose first ``k + 1`` distances strictly increase holds the ``k`` nearest in the
    only order there is, so its first ``k`` columns are ``c_tree.query(p, k)``'s row; the other
    rows (equal distances) are queried anew with ``k``, as :func:`_nearest` does.

    Parameters
    ----------
    c_tree : ``cKDTree`` of the ``m`` centres
    p : (n, 3) float64
    k : int
        At most ``m``.
    order : (n,) int64
        A permutation of ``range(n)``.

    Returns
    -------
    near : (n, k) int64
    cand : (n, min(SHARP_CANDIDATES, m)) int64, ``c_tree.query(p, that many)``'s indices
    """
    n, k_cand = len(p), max(k, min(SHARP_CANDIDATES, c_tree.n))
    dist, cand = _query(c_tree, p, k_cand, order)
    dist, cand = dist.reshape(n, k_cand), cand.reshape(n, k_cand)
    near = np.ascontiguousarray(cand[:, :k])
    if k_cand > k:
        left = np.flatnonzero(~(np.diff(dist[:, : k + 1], axis=1) > 0).all(axis=1))
        if len(left):
            _, again = c_tree.query(p[left], k=k, workers=-1)
            near[left] = np.asarray(again).reshape(len(left), k)
    return near, cand


@numba.njit(cache=True, inline="always")
def _height_residual(q, c, frame, coef):
    """Height of point ``q`` above the quadric ``coef`` in ``frame`` at ``c``."""
    d0, d1, d2 = q[0] - c[0], q[1] - c[1], q[2] - c[2]
    h = d0 * frame[0, 0] + d1 * frame[0, 1] + d2 * frame[0, 2]
    x = d0 * frame[1, 0] + d1 * frame[1, 1] + d2 * frame[1, 2]
    y = d0 * frame[2, 0] + d1 * frame[2, 1] + d2 * frame[2, 2]
    h -= coef[0] * x * x + coef[1] * x * y + coef[2] * y * y
    return h - (coef[3] * x + coef[4] * y + coef[5])


@numba.njit(cache=True)
def _best_quadric(p, pts, cand, c, frames, coef, variance):
    """Per row: the candidate centre whose quadric best fits the points ``p[pts[row]]``.

    The row's points are copied once into a buffer and each candidate's heights
    (:func:`_height_residual`, inlined by numba: as a call the loop is 2x slower) are taken
    over them in one loop, which the compiler vectorises; the sum of squares is then added up
    in point order. It only grows (rounding is monotone), so a candidate is abandoned as soon
    as its partial score is no better than the best so far. The same choice as the full sums
    one point at a time, about 2x faster on noisy 150k-point clouds (docs/BENCHMARKS.md, "The
    product path at 150k points (session 12)").
    """
    rows, kl = pts.shape
    best = np.zeros(rows, dtype=np.int64)
    X = np.zeros((kl, 3))
    H = np.zeros(kl)
    for r in range(rows):
        for j in range(kl):
            for a in range(3):
                X[j, a] = p[pts[r, j], a]
        score = np.inf
        for t in range(cand.shape[1]):
            q = cand[r, t]
            cq, fq, kq = c[q], frames[q], coef[q]
            for j in range(kl):
                H[j] = _height_residual(X[j], cq, fq, kq)
            s = 0.0
            lost = False
            for j in range(kl):
                s += H[j] * H[j]
                if (j & 7) == 7 and s / kl + variance[q] >= score:
                    lost = True
                    break
            if lost:
                continue
            s = s / kl + variance[q]
            if s < score:
                score, best[r] = s, q
    return best


@numba.njit(cache=True)
def _quadric_normals(x, best, c, frames, coef):
    """Unit normal ``(q, 3)`` at each point ``x[i]`` of the height quadric of centre ``best[i]``."""
    out = np.zeros((x.shape[0], 3))
    for i in range(x.shape[0]):
        b, f = best[i], frames[best[i]]
        d0, d1, d2 = x[i, 0] - c[b, 0], x[i, 1] - c[b, 1], x[i, 2] - c[b, 2]
        u = d0 * f[1, 0] + d1 * f[1, 1] + d2 * f[1, 2]
        v = d0 * f[2, 0] + d1 * f[2, 1] + d2 * f[2, 2]
        gu = 2.0 * coef[b, 0] * u + coef[b, 1] * v + coef[b, 3]
        gv = coef[b, 1] * u + 2.0 * coef[b, 2] * v + coef[b, 4]
        for a in range(3):
            out[i, a] = f[0, a] - gu * f[1, a] - gv * f[2, a]
        for _ in range(2):  # twice, as in the version measured (the second pass only rounds)
            out[i] /= np.sqrt(out[i, 0] * out[i, 0] + out[i, 1] * out[i, 1] + out[i, 2] * out[i, 2])
    return out


@numba.njit(cache=True)
def _quadric_fits(p, c, frames, idx):
    """Height quadric of each centre's neighbourhood and the kurtosis of its residuals.

    In the frame ``frames[i] (3, 3)`` (rows: normal, two tangents) at ``c[i] (3,)`` the
    heights ``z`` of the neighbours ``p[idx[i]]`` (``idx (m, k)``) are fitted by
    ``a x^2 + b xy + c y^2 + d x + e y + f`` (least squares). Returns the coefficients
    ``(m, 6)`` and the residuals' kurtosis ``E r^4 / (E r^2)^2`` ``(m,)``: 3 for noise about
    one sheet, below 2.5 for two sheets more than about two noise deviations apart (1 for
    two clean sheets).
    """
    m, k = idx.shape
    coef = np.zeros((m, 6))
    kurtosis = np.zeros(m)
    variance = np.zeros(m)
    row = np.zeros(6)
    z = np.zeros(k)
    rows = np.zeros((k, 6))
    for i in range(m):
        AtA = np.zeros((6, 6))
        Atz = np.zeros(6)
        for j in range(k):
            d = p[idx[i, j]] - c[i]
            h = d[0] * frames[i, 0, 0] + d[1] * frames[i, 0, 1] + d[2] * frames[i, 0, 2]
            x = d[0] * frames[i, 1, 0] + d[1] * frames[i, 1, 1] + d[2] * frames[i, 1, 2]
            y = d[0] * frames[i, 2, 0] + d[1] * frames[i, 2, 1] + d[2] * frames[i, 2, 2]
            row[0], row[1], row[2], row[3], row[4], row[5] = x * x, x * y, y * y, x, y, 1.0
            rows[j] = row
            z[j] = h
            for a in range(6):
                Atz[a] += row[a] * h
                for b in range(a, 6):  # the lower half is the same products: mirrored below
                    AtA[a, b] += row[a] * row[b]
        for a in range(6):
            for b in range(a):
                AtA[a, b] = AtA[b, a]
        ridge = 0.0
        for a in range(6):
            ridge = max(ridge, 1e-12 * AtA[a, a])
        for a in range(6):
            AtA[a, a] += ridge
        coef[i] = np.linalg.solve(AtA, Atz)
        m2, m4 = 0.0, 0.0
        for j in range(k):
            fit = 0.0  # the sum of (rows[j] * coef[i]).sum(), in its order, without the array
            for a in range(6):
                fit += rows[j, a] * coef[i, a]
            r = z[j] - fit
            m2 += r * r
            m4 += r**4
        m2, m4 = m2 / k, m4 / k
        kurtosis[i] = m4 / max(m2 * m2, 1e-300)
        variance[i] = m2
    return coef, kurtosis, variance


def two_sheet_centres(kurtosis: np.ndarray, neighbors: np.ndarray) -> np.ndarray:
    """Centres whose neighbourhood holds two sheets (both sides of a wall), ``(m,)`` bool.

    Parameters
    ----------
    kurtosis : (m,) float64
        Kurtosis of each centre's quadric residuals (:func:`_quadric_fits`).
    neighbors : (m, j) int64
        Each centre's nearest centres, itself first; the kurtosis is averaged over them
        (one neighbourhood's estimate scatters by about 0.3 at 256 points).

    Returns
    -------
    (m,) bool
        Mean kurtosis below :data:`TWO_SHEET_KURTOSIS`.
    """
    return kurtosis[neighbors].mean(axis=1) < TWO_SHEET_KURTOSIS


@numba.njit(cache=True)
def _sheet_side(q, c, frames, coef):
    """Signed height ``(q,)`` of points ``q (q, 3)`` above their centres' quadrics
    (:func:`_height_residual`; per point its centre ``c (q, 3)``, ``frames (q, 3, 3)`` and
    ``coef (q, 6)``)."""
    out = np.zeros(len(q))
    for i in range(len(q)):
        out[i] = _height_residual(q[i], c[i], frames[i], coef[i])
    return out


def solid_grid(p: np.ndarray, radius: float) -> tuple | None:
    """Inside/outside grid of a cloud, or ``None`` where it encloses nothing.

    The cells of a grid (:data:`GRID_RES` along the box's longest side) within about
    ``radius`` of a point are the wall; the free cells connected to the box's border are
    outside, the other free components of at least :data:`MIN_INTERIOR_CELLS` cells inside
    (smaller ones are gaps among the noisy points of a wall).

    Parameters
    ----------
    p : (n, 3) float64
    radius : float
        Wall half-width (about the ``k``-nearest radius of the cloud).

    Returns
    -------
    (origin (3,), cell size, cell kind (a, b, c) int8: 0 wall, 1 outside, 2 inside) or None
    """
    lo, hi = p.min(axis=0), p.max(axis=0)
    h = max(float((hi - lo).max()) / GRID_RES, 1e-12)
    grow = max(1, int(np.ceil(radius / h)))
    pad = grow + 2
    wall = np.zeros(tuple(np.floor((hi - lo) / h).astype(int) + 1 + 2 * pad), dtype=bool)
    wall[tuple((np.floor((p - lo) / h).astype(int) + pad).T)] = True
    wall = ndimage.binary_dilation(wall, iterations=grow)
    labels, _ = ndimage.label(~wall)
    faces = [labels[0], labels[-1], labels[:, 0], labels[:, -1], labels[:, :, 0], labels[:, :, -1]]
    kind = np.full(labels.max() + 1, 2, dtype=np.int8)
    kind[np.bincount(labels.ravel()) < MIN_INTERIOR_CELLS] = 0
    kind[np.unique(np.concatenate([f.ravel() for f in faces]))] = 1
    kind[0] = 0
    if not (kind == 2).any():
        return None
    return lo - pad * h, h, kind[labels]


def solid_signs(
    grid: tuple, x: np.ndarray, normals: np.ndarray, radius: float, reach: float
) -> tuple[np.ndarray, np.ndarray]:
    """Outward signs of unoriented normals at ``x`` from the grid of :func:`solid_grid`.

    Two rays along ``+-normals`` (up to ``reach``) stop at their first free cell. The test
    is sure where one ray ends inside and the other outside (the normal's sign: towards the
    outside), or both inside, one more than ``radius`` farther than the other (a gap between
    two close parts, closed by the wall: towards the farther inside). A thin wall or an open
    sheet (outside on both sides) leaves it unsure.

    Parameters
    ----------
    grid : tuple
        :func:`solid_grid` of the cloud.
    x : (m, 3) float64
        Where to orient.
    normals : (m, 3) float64
        Unit normals at ``x``, signs arbitrary.
    radius : float
        The grid's wall half-width.
    reach : float
        Length of the rays.

    Returns
    -------
    signs : (m,) float64 of +-1
        ``+1`` where ``normals`` point outward (meaningless where not ``sure``).
    sure : (m,) bool
    """
    origin, h, kind = grid
    steps = np.arange(0.5 * h, reach, 0.5 * h)
    ends, dists = [], []
    for sign in (1.0, -1.0):
        found = np.zeros(len(x), dtype=np.int8)
        dist = np.full(len(x), np.inf)
        for s in steps:  # one step of all rays at a time (bounded memory)
            cell = np.floor((x + sign * s * normals - origin) / h).astype(np.int64)
            cell = np.clip(cell, 0, np.array(kind.shape) - 1)
            hit = kind[cell[:, 0], cell[:, 1], cell[:, 2]]
            new = (found == 0) & (hit > 0)
            found[new], dist[new] = hit[new], s
        ends.append(found)
        dists.append(dist)
    (up, down), (d_up, d_down) = ends, dists
    outward = (up == 1) & (down == 2)
    both_in = (up == 2) & (down == 2)
    gap = both_in & (np.abs(np.where(both_in, d_up, 0.0) - np.where(both_in, d_down, 0.0)) > radius)
    signs = np.where(outward | (gap & (d_up > d_down)), 1.0, -1.0)
    return signs, outward | ((up == 2) & (down == 1)) | gap


def spectral_signs(
    p: np.ndarray, normals: np.ndarray, neighbors: np.ndarray, prior: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Signs making unoriented normals consistent, from one global eigenproblem.

    Each kNN edge ``(i, j)`` wants ``s_i s_j = sign(n_i . n_j)`` with weight
    ``w_ij = (n_i . n_j) max(0, 1 - |n_i . e| - |n_j . e|)`` (``e`` the unit chord: edges
    along the normals, between two close sheets, count for nothing). The signs are those of
    the eigenvector of the smallest eigenvalue of the signed Laplacian ``diag(sum_j |w_ij|) - W``
    per connected component, which minimises ``sum_ij |w_ij| (s_i - sign(w_ij) s_j)^2``
    relaxed to real ``s``: one wrong edge costs its weight, not a flipped branch. A component
    with known signs (``prior``) instead minimises that plus ``sum_i |prior_i| (s_i - prior_i)^2``
    (one sparse solve).

    Parameters
    ----------
    p : (n, 3) float64
    normals : (n, 3) float64
        Unit normals, signs arbitrary.
    neighbors : (n, k) int64
        Each point's nearest neighbours, itself first.
    prior : (n,) float64, optional
        Wanted sign per point (+-1), 0 where unknown.

    Returns
    -------
    signs : (n,) float64 of +-1
    labels : (n,) int64
        Connected component of each point in the weighted graph.
    """
    n, k = neighbors.shape
    rows, cols = np.repeat(np.arange(n), k - 1), neighbors[:, 1:].ravel()
    e = p[cols] - p[rows]
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-12)
    nn = np.einsum("ij,ij->i", normals[rows], normals[cols])
    ne = np.abs(np.einsum("ij,ij->i", normals[rows], e))
    ne += np.abs(np.einsum("ij,ij->i", normals[cols], e))
    W = csr_matrix((nn * np.clip(1.0 - ne, 0.0, None), (rows, cols)), shape=(n, n))
    W = (W + W.T) * 0.5
    W.eliminate_zeros()
    _, labels = connected_components(W, directed=False)
    laplacian = diags(np.asarray(abs(W).sum(axis=1)).ravel()) - W
    prior = np.zeros(n) if prior is None else prior
    signs = np.ones(n)
    for c in np.unique(labels):
        members = np.flatnonzero(labels == c)
        known = prior[members]
        if len(members) < 3 and not known.any():
            continue
        block = laplacian[members][:, members] + 1e-8 * identity(len(members))
        if known.any():
            vec = spsolve((block + diags(np.abs(known))).tocsc(), known)
        else:
            start = np.random.default_rng(0).uniform(0.5, 1.5, len(members))  # reproducible
            vec = eigsh(block, k=1, sigma=0, which="LM", v0=start)[1][:, 0]
        signs[members] = np.where(vec >= 0, 1.0, -1.0)
    return signs, labels.astype(np.int64)


def inconsistent_share(points: np.ndarray, normals: np.ndarray, neighbors: np.ndarray) -> float:
    """Share of points with a neighbour whose normal contradicts theirs (``g < -0.5``).

    Parameters
    ----------
    points : (n, 3) float64
    normals : (n, 3) float64
        Oriented unit normals.
    neighbors : (n, k) int64
        Each point's neighbours (the point itself may be included; it is skipped).

    Returns
    -------
    float
        In [0, 1]; ``g`` is the chord-reflection relation of the module docstring.
    """
    return float(_inconsistent_points(points, normals, neighbors).mean())


def _inconsistent_points(p: np.ndarray, normals: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``(n,)`` bool: the point has a neighbour with ``g < -0.5``."""
    rows, cols = _edges(idx)
    g = _reflection(p, normals, rows, cols)
    bad = np.zeros(len(p), dtype=bool)
    bad[rows[g < -0.5]] = True
    return bad


def _edges(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directed kNN edges ``(rows, cols)`` without self-loops (rows sorted)."""
    n, k = idx.shape
    rows = np.repeat(np.arange(n), k - 1)
    cols = idx[:, 1:].reshape(-1)
    keep = rows != cols
    return rows[keep], cols[keep]


@numba.njit(cache=True)
def _relation(p, normals, i, j, reflect):
    """``n_i . n_j``, minus ``2 (n_i . e)(n_j . e)`` with ``reflect`` (``e`` the unit chord)."""
    d = normals[i, 0] * normals[j, 0] + normals[i, 1] * normals[j, 1]
    d += normals[i, 2] * normals[j, 2]
    if not reflect:
        return d
    ex, ey, ez = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1], p[j, 2] - p[i, 2]
    length = np.sqrt(ex * ex + ey * ey + ez * ez)
    if length > 0:
        ex, ey, ez = ex / length, ey / length, ez / length
    ae = normals[i, 0] * ex + normals[i, 1] * ey + normals[i, 2] * ez
    be = normals[j, 0] * ex + normals[j, 1] * ey + normals[j, 2] * ez
    return d - 2.0 * ae * be


@numba.njit(cache=True)
def _reflection(p, normals, rows, cols):
    """``g = n_i . (I - 2 e e^T) n_j`` per edge ``(i, j)``, ``e`` the unit chord."""
    g = np.zeros(rows.shape[0])
    for t in range(rows.shape[0]):
        g[t] = _relation(p, normals, rows[t], cols[t], True)
    return g


def _thin_sheet_normals(p: np.ndarray, tree: cKDTree) -> np.ndarray:
    """Normals for thin walls: plane-weighted PCA, reflection-relation spanning tree, vote."""
    dist, idx = _query(tree, p, THIN_K, tree.indices)
    normals = _reweighted_pca(p, pca_normals(p, idx), idx, dist[:, -1].copy(), THIN_WIDTH)
    for _ in range(THIN_PASSES - 1):
        normals = _reweighted_pca(p, normals, idx, dist[:, -1].copy(), THIN_WIDTH)
    rows, cols = _tree_edges(idx)
    cost = 1.0 - np.abs(_reflection(p, normals, rows, cols)) + 1e-6
    signs, labels = _orient(p, normals, _csr(rows, cols, cost, len(p)), reflect=True)
    normals *= signs[:, None]
    area = np.maximum(dist[:, -1], 1e-12) ** 2
    return _vote(p, normals, area, labels)


@numba.njit(cache=True)
def _reweighted_pca(p, normals, idx, radius, width):
    """One pass of PCA with weights ``exp(-(n . (p_j - p_i) / (width r_i))^2)``: unit normals."""
    n, k = idx.shape
    out = np.zeros_like(normals)
    w = np.zeros(k)
    for i in range(n):
        sigma = max(width * radius[i], 1e-300)
        total = 0.0
        mean = np.zeros(3)
        for j in range(k):
            q = idx[i, j]
            off = 0.0
            for a in range(3):
                off += (p[q, a] - p[i, a]) * normals[i, a]
            w[j] = np.exp(-((off / sigma) ** 2))
            total += w[j]
            for a in range(3):
                mean[a] += w[j] * p[q, a]
        mean /= total
        cov = np.zeros((3, 3))
        for j in range(k):
            q = idx[i, j]
            for a in range(3):
                for b in range(3):
                    cov[a, b] += w[j] * (p[q, a] - mean[a]) * (p[q, b] - mean[b])
        _, vecs = np.linalg.eigh(cov)
        out[i] = vecs[:, 0]
    return out


def _graph(p: np.ndarray, normals: np.ndarray, idx: np.ndarray):
    """Symmetric-use kNN graph (CSR) with the orientation cost of the module docstring."""
    rows, cols = _tree_edges(idx)
    return _csr(rows, cols, _edge_costs(p, normals, rows, cols), len(p))


def _tree_edges(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The edges of :func:`_edges` for a spanning tree: an edge both ends list once, in the
    smaller row.

    Both orientation costs are symmetric bit for bit, and ``minimum_spanning_tree`` (Kruskal,
    a stable sort of the costs) meets the copy in the larger row after the other one and drops
    it, so the tree is the same, its stored entries included, from fewer edges to sort
    (docs/BENCHMARKS.md, "The product path's CPU time (session 13)").

    Parameters
    ----------
    idx : (n, k) int64, each point's nearest points (itself first, as a rule)

    Returns
    -------
    rows, cols : (e,) int64, rows sorted
    """
    rows, cols = _edges(idx)
    keep = _first_copies(idx, rows, cols)
    return rows[keep], cols[keep]


@numba.njit(cache=True)
def _first_copies(idx, rows, cols):
    """``(e,)`` bool: the edge ``(i, j)`` is not the copy of an edge ``(j, i)`` with ``j < i``."""
    keep = np.ones(rows.shape[0], dtype=np.bool_)
    for t in range(rows.shape[0]):
        i, j = rows[t], cols[t]
        if j < i:
            for s in range(1, idx.shape[1]):
                if idx[j, s] == i:
                    keep[t] = False
                    break
    return keep


def _csr(rows: np.ndarray, cols: np.ndarray, cost: np.ndarray, n: int) -> csr_matrix:
    """``(n, n)`` CSR graph of the edges ``(rows, cols)`` (rows sorted) weighted by ``cost``."""
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n))])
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


def _orient(
    p: np.ndarray, normals: np.ndarray, graph: csr_matrix, reflect: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Signs ``(n,)`` of +-1 making the normals consistent along the spanning tree of ``graph``.

    Across a tree edge the sign follows ``n_i . n_j`` (Hoppe), or with ``reflect`` the
    chord-reflection relation ``g``. Also returns the connected-component label ``(n,)``.
    """
    tree = minimum_spanning_tree(graph)
    tree = tree + tree.T
    n_comp, labels = connected_components(tree, directed=False)
    signs = np.ones(len(p))
    for c in range(n_comp):
        members = np.flatnonzero(labels == c)
        centroid = p[members].mean(axis=0)
        seed = members[np.argmax(np.linalg.norm(p[members] - centroid, axis=1))]
        order, parent = breadth_first_order(tree, seed, directed=False)
        seed_sign = 1.0 if normals[seed] @ (p[seed] - centroid) >= 0 else -1.0
        _propagate(order, parent, p, normals, seed_sign, signs, reflect)
    return signs, labels


@numba.njit(cache=True)
def _propagate(order, parent, p, normals, seed_sign, signs, reflect):
    """Walk ``order`` (parents first) giving each node its parent's sign, flipped if opposed."""
    signs[order[0]] = seed_sign
    for t in range(1, order.shape[0]):
        i = order[t]
        j = parent[i]
        signs[i] = signs[j] if _relation(p, normals, j, i, reflect) >= 0 else -signs[j]


def _vote(p: np.ndarray, normals: np.ndarray, area: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Flip each component whose area-weighted outward flux is clearly negative."""
    for c in np.unique(labels):
        members = labels == c
        q = p[members]
        terms = area[members] * np.einsum("ij,ij->i", normals[members], q - q.mean(axis=0))
        if terms.sum() < -VOTE_MARGIN * np.abs(terms).sum():
            normals[members] *= -1.0
    return normals
