"""field_smoothing.py: smooth a cross field over the nearest-neighbour graph of its points.

The learned field is predicted point by point, so its errors include a part that changes
from one point to the next. Rounds of averaging over each point's ``k`` nearest neighbours
(:func:`smooth_cross_field`) or one global solve on the same graph (:func:`solve_cross_field`,
the runtime's, below) remove that part while keeping the field's large-scale layout.

Averaging crosses: a cross ``{u, n x u, -u, -n x u}`` in the tangent frame ``(e1, e2)`` of
a point is the unit complex number ``exp(4 i alpha)`` (``alpha`` the angle of ``u``), the
same for all four directions; a weighted cross is ``w = m exp(4 i alpha)``. A neighbour's
cross is carried into the point's tangent plane by the smallest rotation that takes its
normal to the point's, with the normal's sign matched first, so neighbours whose normals
point the other way (the two sides of a thin sheet, estimated normals with flipped signs)
count alike. If that rotation takes the neighbour's ``e1`` to the angle ``rho`` of the
point's frame, the carried cross is ``exp(4 i rho) w`` when the normals agree in sign and
``exp(4 i rho) conj(w)`` when they do not (the frame is mirrored). Each round is then the
linear map

    w_i <- (1 / k) sum_{j in N(i)} carried(w_j)

(a sparse product, over the real and imaginary parts), starting from the given weights
(e.g. how sharply the model's tensor defines the direction): confident points carry more,
and a point whose neighbours disagree carries less in the next round. The direction is
``arg(w) / 4``.

The runtime's smoothing (:func:`smooth_learned_field`) is instead one global solve of the
teacher's kind of energy (:func:`solve_cross_field`, :mod:`crossgen.field`) on the same
graph, without the point itself:

    E(z) = sum_{i, j in N(i)} |z_i - carried(z_j)|^2 + lambda sum_i c_i |z_i - h_i|^2

with ``h_i = exp(4 i alpha_i)`` the head's cross and ``c_i`` its confidence (the squared
definiteness). Where ``c`` is high the solution stays near the head over a screened-Poisson
length ``ell`` (``lambda = (k - 1) mean|p_j - p_i|^2 / ell^2``, so it does not depend on the
density); where ``c`` is low it is the harmonic interpolation from confident points however
far they are, as the teacher's field is on flat parts. Because a mirrored neighbour enters
conjugated, ``E`` is not a complex-linear form; it is solved as a real quadratic form in
``(re, im)`` pairs, ``H x = b`` with ``H`` symmetric positive definite (conjugate
gradients). For each directed edge, ``|x_i - T_ij x_j|^2`` with ``T_ij`` the 2 x 2 rotation
``[[c, -s], [s, c]]`` or mirror ``[[c, s], [s, -c]]`` of :func:`_operator` (both
orthogonal), so ``H / 2 = diag(out + in degree) - B - B^T + lambda diag(c)`` per pair,
``B`` the matrix of blocks ``T_ij``, and ``b = lambda c h``.

Feature targets: near a sharp edge a point's neighbours' normals fall into two groups, and
their tensor ``M = (1 / k) sum_j n_j n_j^T`` (sign-free) then has two clear eigenvalues and a
third near 0, whose eigenvector is ``n_a x n_b``, the edge direction. A point whose second
eigenvalue is at least ``FEATURE_SPREAD`` (normals about 30 degrees apart or more) and whose
smallest is at most ``FEATURE_PLANAR`` times the second (the normals lie about one plane, so
not a corner nor noise) gets that direction, projected to its tangent plane, as a second
target of weight ``FEATURE_WEIGHT``, added as the teacher adds its targets:
``c_i <- c_i + w_f`` and ``c_i h_i <- c_i h_i + w_f f_i``. On a strongly curved smooth part
the same test passes and its direction is the principal direction of least curvature,
which the teacher's curvature target aligns the cross with too. (Open boundaries, by the
one-sided neighbourhood, did not help: docs/MODEL.md.)

Curvature targets: at anisotropic points the teacher follows the principal curvature
directions, which a clean cloud determines by itself. Each node fits a height quadric
``h = a x^2 + b x y + c y^2 + d x + e y + f`` in its tangent frame to its nearest points among
a fixed random subsample of the nodes (a wide neighbourhood at half the cost; the
clouds' normals are the faces' of a tessellated mesh, so a narrow fit follows the facets), the
neighbours whose normals point within about 45 degrees of its own only, and again to its
nearest points among all the nodes (a narrower neighbourhood, for a fine mesh's detail); the
two fits' targets count half each. The Hessian
``[[2a, b], [b, 2c]]`` gives the principal direction and ``g = |k1 - k2|``; the target's
confidence ``g^2 / (g^2 + g_0^2)`` vanishes near umbilics and on flat parts, a factor
``1 / (1 + (sigma / (beta g r^2))^2)`` (``sigma`` the fit's RMS height residual, ``r`` its
radius) lowers it where a quadric does not fit, and a factor
``1 / (1 + (noise / noise_0)^4)`` of the cloud's :func:`noise_level` (reaching 0 at
``3 noise_0``) turns the targets off on noisy clouds, where a fit over this neighbourhood is
worse than the head. On a coarse mesh's cloud, whose points share their facet's normal with
most of their neighbours (:func:`facet_share`), a fit across facets follows the tessellation,
and the targets fade out there (``FACET_SHARE``). Where a target is sure, the head gives way to
it: its confidence is scaled by ``1 - CURVATURE_HEAD_YIELD conf``. The targets are added as the
feature targets are. Where the fit finds a plane (no target: a flat face, a coarse mesh's
facet) the head's ``lambda c`` is scaled down to ``FLAT_WEIGHT``, so the field there follows
the edges around over a longer length.
On a clean cloud, where these targets hold, :func:`smooth_learned_field` also halves the
head's confidence and doubles the feature weight (``CLEAN_HEAD_WEIGHT``,
``CLEAN_FEATURE_WEIGHT``), nearer the teacher, whose field follows its targets alone.
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from crossgen.runtime import SMOOTHING_LENGTH, tangent_unit
from crossgen.sparse import keys

#: Noise-adaptive width (:func:`smoothing_length`): the width is ``SMOOTHING_LENGTH`` up to an
#: estimated noise (:func:`noise_level`) of ``NOISE_KNEE`` and grows by ``NOISE_SLOPE`` per
#: unit of noise above it, up to ``MAX_LENGTH``. Chosen on training shapes with model 0.5
#: (docs/MODEL.md, "Field smoothing at inference"): clean clouds estimate 0-0.0025 (one
#: mesh; the others at most 0.001), 0.5 / 1 / 2 % noise 0.0045 / 0.0075 / 0.0106 (medians),
#: and the best widths there were 0.065 / 0.08-0.1 / 0.12 against 0.05 clean.
NOISE_KNEE, NOISE_SLOPE, MAX_LENGTH = 0.0015, 0.05 / 0.006, 0.12
#: :func:`noise_level`: probe points, neighbours per probe, and the size the cloud is first
#: thinned to (so that the neighbourhood, and with it the estimate, does not shrink with
#: the density; the validation protocol's clouds have 30k points).
NOISE_PROBES, NOISE_K, NOISE_POINTS = 2000, 32, 30_000
#: :func:`smooth_learned_field`: the global solve's screened-Poisson length is
#: ``SOLVE_LENGTH`` times the cloud's width, and its confidence is the definiteness to the
#: power ``SOLVE_POWER``. Chosen on training shapes 0-15 with model 0.6 (docs/MODEL.md,
#: "Global field solve (session 9)").
SOLVE_LENGTH, SOLVE_POWER = 0.7, 2.0
#: :func:`feature_targets`: the normal tensor's second eigenvalue at least ``FEATURE_SPREAD``
#: and its smallest at most ``FEATURE_PLANAR`` times the second; :func:`smooth_learned_field`
#: weights those targets ``FEATURE_WEIGHT`` (in units of ``c``, about 2 where the head is
#: sure). Chosen on training shapes 0-15 with model 0.6 (docs/MODEL.md, "Feature targets in
#: the solve (session 9)").
FEATURE_SPREAD, FEATURE_PLANAR, FEATURE_WEIGHT = 0.05, 0.3, 2.0
#: :func:`curvature_targets`: each node fits a height quadric to its ``CURVATURE_NEIGHBOURS``
#: nearest points among a fixed random ``1 / t`` of the nodes for each ``t`` in
#: ``CURVATURE_THIN`` (the fits' targets averaged, :func:`_curvatures`), those whose normal
#: is within ``arccos(CURVATURE_COS)`` of its own (signed: not the far side of a thin wall nor
#: the other face of a sharp edge); the target's confidence is
#: ``g^2 / (g^2 + CURVATURE_GAP^2)`` with ``g = |k1 - k2|`` (unit-cube curvature) times a fade
#: in the cloud's :func:`noise_level`, about ``1 / (1 + (noise / CURVATURE_NOISE)^4)`` and 0
#: from ``3 CURVATURE_NOISE`` (:func:`_noise_fade`), and
#: :func:`smooth_learned_field` weights it ``CURVATURE_WEIGHT``. Chosen on training shapes
#: 0-15 with model 0.6 (docs/MODEL.md, "Curvature targets in the solve (session 10)"); the
#: 96 nearest of a half at weight 4 replaced the 64 nearest of a quarter at weight 2
#: (docs/MODEL.md, "Multi-scale curvature targets (session 10)"). ``CURVATURE_GAP`` went
#: 1 -> 0.5 with ``CURVATURE_RESIDUAL`` 0.2 -> 0.15 (session 13): a weakly anisotropic part
#: (``g`` 0.25-1, superquadrics, thin shells) is still fitted well there and the head is not
#: (docs/MODEL.md, "The clean field against exact directions (session 13)").
#: ``CURVATURE_THIN`` went 2 -> (2, 1) (session 14): a second fit over all the nodes (a radius
#: about 0.71x) follows a fine mesh's detail (bunnies, skulls, a terrain) and a blend's narrow
#: parts, and together with the wider one loses nothing on the procedural shapes (the narrow
#: one alone loses organic shapes against the teacher; docs/MODEL.md, "The field on the
#: shared meshes (session 14)").
CURVATURE_NEIGHBOURS, CURVATURE_THIN, CURVATURE_COS = 96, (2, 1), 0.7
CURVATURE_GAP, CURVATURE_NOISE, CURVATURE_WEIGHT = 0.5, 0.002, 4.0
#: the noise estimate from which the curvature targets are off (:func:`_noise_fade` is 0)
CURVATURE_NOISE_OFF = 3.0 * CURVATURE_NOISE
#: ... and times ``1 / (1 + (sigma / (CURVATURE_RESIDUAL g r^2))^2)``, ``sigma`` the fit's RMS
#: height residual and ``r`` its RMS radius: a quadric that does not fit (a fillet narrower than
#: the neighbourhood, an edge, facets) counts less.
CURVATURE_RESIDUAL = 0.15
#: A fit with fewer usable neighbours than this gives no target.
CURVATURE_MIN_USED = 12
#: Where the fit finds a plane (a flat part, a coarse mesh's facet) and so no target, the
#: solve trusts the head less: the node's data weight ``lambda c`` is scaled by
#: ``1 - (1 - FLAT_WEIGHT) (fade - conf) flat``, ``flat = 1 / (1 + (k1^2 + k2^2) /
#: FLAT_CURVATURE^2)`` with ``k1, k2`` the fit's curvatures (unit cube), ``conf`` its target's
#: confidence and ``fade`` the noise fade, so the field averages over a longer length there
#: and not on curved parts nor on noisy clouds. Chosen on training shapes 0-15 with model 0.6
#: (docs/MODEL.md, "3D-print meshes in the solve (session 10)").
FLAT_WEIGHT, FLAT_CURVATURE = 0.5, 2.0**0.5
#: A coarse mesh's cloud (a 3D print of a few hundred faces) holds many points of each flat
#: facet, whose normals are the facet's to the bit; a quadric fitted across facets follows the
#: tessellation, not the surface it stands for, so the curvature targets fade out where a
#: node's facet is large: with ``s`` the share of the node's ``k - 1`` graph neighbours whose
#: unit normal equals its own to ``FACET_TOLERANCE`` (largest coordinate difference), the
#: targets are scaled by ``1 - clip((s - lo) / (hi - lo), 0, 1)``, ``(lo, hi) = FACET_SHARE``
#: (:func:`facet_share`, :func:`_facet_fade`). A fine mesh's nodes share a face with 0-3 of their
#: 15 neighbours; a coarse one's 8-15. Chosen on the 37 coarse 3D-print training meshes with
#: the 39 fine ones and 44 procedural training shapes as guards (docs/MODEL.md, "The field on
#: the shared meshes, continued (session 15)").
FACET_TOLERANCE, FACET_SHARE = 1e-4, (0.5, 0.7)
#: Where a curvature target is sure, the head's confidence is scaled by ``1 - CURVATURE_HEAD_YIELD
#: conf`` (``conf`` the target's, after the fades), so a rough fine mesh's field (a terrain) follows
#: the cloud's own fit more than a head that is wrong there (docs/MODEL.md, "The field on the
#: shared meshes, continued (session 15)").
CURVATURE_HEAD_YIELD = 0.5
#: On a clean cloud, where the curvature targets hold, :func:`smooth_learned_field` trusts the
#: head less and the sharp edges more, as the teacher, which has no head, holds its field to
#: its targets: with ``w`` = :func:`_clean_share` (1 on a clean cloud, 0 from a noise of
#: ``CURVATURE_NOISE``) the head's confidence is scaled by ``1 - (1 - CLEAN_HEAD_WEIGHT) w``
#: and the feature targets weigh ``FEATURE_WEIGHT + (CLEAN_FEATURE_WEIGHT - FEATURE_WEIGHT) w``;
#: noisier clouds keep ``FEATURE_WEIGHT`` and the head's full weight. Chosen on training shapes
#: 0-15 with model 0.6 (docs/MODEL.md, "The solve on thin walls and the teacher's energy
#: (session 11)").
CLEAN_HEAD_WEIGHT, CLEAN_FEATURE_WEIGHT = 0.5, 4.0


def noise_level(points: np.ndarray, seed: int = 0) -> float:
    """Estimated standard deviation of a cloud's scatter off its surface.

    The square root of the median, over ``NOISE_PROBES`` random points, of the smallest
    eigenvalue of the covariance of their ``NOISE_K`` nearest points, the cloud first
    thinned at random to at most ``NOISE_POINTS`` points. A clean surface only bends
    within such a neighbourhood (about 1e-4 to 1e-3 in the unit cube at 30k points);
    Gaussian noise of std ``s`` adds about ``s^2`` to that eigenvalue while ``s`` is well
    below the neighbourhood's radius (it reads about 0.75 s at 1 % noise, less at 2 %).

    Parameters
    ----------
    points : (n, 3) float, unit-cube frame
    seed : seed of the thinning and the probes

    Returns
    -------
    float >= 0 (0 for fewer than 4 points)
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError("points must be an (n, 3) array")
    if len(p) < 4:
        return 0.0
    rng = np.random.default_rng(seed)
    if len(p) > NOISE_POINTS:
        p = p[rng.choice(len(p), NOISE_POINTS, replace=False)]
    k = min(NOISE_K, len(p))
    probes = p[rng.choice(len(p), min(len(p), NOISE_PROBES), replace=False)]
    _, idx = cKDTree(p).query(probes, k, workers=-1)
    nb = p[idx] - p[idx].mean(axis=1, keepdims=True)
    smallest = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", nb, nb) / k)[:, 0]
    return float(np.sqrt(max(float(np.median(smallest)), 0.0)))


def smoothing_length(noise: float) -> float:
    """Averaging width (unit cube) for a cloud whose :func:`noise_level` is ``noise``."""
    if not np.isfinite(noise) or noise < 0:
        raise ValueError(f"noise must be a finite number >= 0, got {noise}")
    grown = SMOOTHING_LENGTH + NOISE_SLOPE * max(0.0, noise - NOISE_KNEE)
    return float(min(grown, MAX_LENGTH))


def smooth_learned_field(
    points: np.ndarray,
    normals: np.ndarray,
    u: np.ndarray,
    definiteness: np.ndarray,
    length: float,
    *,
    noise: float | None = None,
) -> np.ndarray:
    """The runtime's smoothing of a learned cross field: :func:`solve_cross_field` with
    confidence ``definiteness ** SOLVE_POWER`` over a length of ``SOLVE_LENGTH * length``,
    sharp-edge targets of weight ``FEATURE_WEIGHT`` and curvature targets of weight
    ``CURVATURE_WEIGHT`` that fade with the cloud's noise. On a clean cloud
    (:func:`_clean_share`) the head's confidence goes down to ``CLEAN_HEAD_WEIGHT`` times and
    the sharp-edge weight up to ``CLEAN_FEATURE_WEIGHT``.

    Parameters
    ----------
    points, normals, u : (n, 3) float, the head's directions ``u`` at ``points``
    definiteness : (n,) float >= 0, the head's (all 1 for models without that output)
    length : the cloud's width (:func:`smoothing_length`)
    noise : the cloud's :func:`noise_level`; None (the default) estimates it from ``points``

    Returns
    -------
    (n, 3) float64 unit directions tangent to ``normals``
    """
    s = np.asarray(definiteness, dtype=np.float64)
    if s.shape != (len(points),) or not np.all(np.isfinite(s)) or (s < 0).any():
        raise ValueError("definiteness must be (n,) finite and >= 0, one per point")
    if noise is None:
        noise = noise_level(points)
    clean = _clean_share(noise)
    return solve_cross_field(
        points,
        normals,
        u,
        s**SOLVE_POWER * (1.0 - (1.0 - CLEAN_HEAD_WEIGHT) * clean),
        SOLVE_LENGTH * length,
        feature_weight=FEATURE_WEIGHT + (CLEAN_FEATURE_WEIGHT - FEATURE_WEIGHT) * clean,
        curvature_weight=CURVATURE_WEIGHT,
        noise=noise,
    )


def feature_targets(
    points: np.ndarray, normals: np.ndarray, neighbours: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """Sharp-edge directions of a cloud (module docstring, "Feature targets").

    Parameters
    ----------
    points : (n, 3) float
    normals : (n, 3) float, nonzero (signs do not matter)
    neighbours : k of the neighbourhood (the point itself included)

    Returns
    -------
    dirs : (n, 3) float64, unit directions tangent to ``normals`` (the edge direction where
        ``found``, an arbitrary tangent elsewhere)
    found : (n,) bool, the points next to a sharp edge
    """
    p = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or nrm.shape != p.shape:
        raise ValueError("points and normals must be (n, 3) arrays of one length")
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    _, nbr = cKDTree(p).query(p, min(int(neighbours), len(p)), workers=-1)
    return _features(nbr.reshape(len(p), -1), nrm)


def _features(nbr: np.ndarray, nrm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`feature_targets` on a neighbour table ``nbr (n, k)`` and unit normals."""
    nj = nrm[nbr]
    lam, vec = np.linalg.eigh(np.einsum("nki,nkj->nij", nj, nj) / nbr.shape[1])
    found = (lam[:, 1] >= FEATURE_SPREAD) & (lam[:, 0] <= FEATURE_PLANAR * lam[:, 1])
    return tangent_unit(vec[:, :, 0], nrm), found


def curvature_targets(
    points: np.ndarray, normals: np.ndarray, noise: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Principal curvature directions of a cloud and how well they are determined (module
    docstring, "Curvature targets").

    Parameters
    ----------
    points : (n, 3) float, unit-cube frame (the confidence's scales are in its units)
    normals : (n, 3) float, nonzero; their signs matter only in that a neighbour whose normal
        points away from a point's (the far side of a thin wall) is left out of its fit
    noise : float >= 0, the cloud's :func:`noise_level`

    Returns
    -------
    dirs : (n, 3) float64, unit directions tangent to ``normals``, one principal direction
        (the other is ``n x dirs``, the same cross)
    confidence : (n,) float64 in [0, 1), 0 where the fit is not determined
    """
    p = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or nrm.shape != p.shape:
        raise ValueError("points and normals must be (n, 3) arrays of one length")
    if not (np.isfinite(noise) and noise >= 0):
        raise ValueError(f"noise must be finite and >= 0, got {noise}")
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    from crossgen.quad.prepare import tangent_frames

    e1, e2 = tangent_frames(nrm)
    target, conf, _ = _curvatures(p, nrm, e1, e2, _noise_fade(float(noise)))
    theta = np.angle(target) / 4.0
    return np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2, conf


def _curvatures(p, nrm, e1, e2, fade) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`curvature_targets` in given unit normals and frames ``(e1, e2)`` at the noise
    fade ``fade`` (:func:`_noise_fade` of the cloud's noise; 0 skips the fits): the fits of
    ``CURVATURE_THIN`` (:func:`_quadric_targets`) as the mean of their weighted crosses
    ``conf exp(4 i theta)`` (complex, in each frame), the mean confidence, and how flat the
    first (widest) fit is, ``(n,)`` each. Summed into the solve, the mean is the fits' targets
    at ``1 / len(CURVATURE_THIN)`` of the weight each."""
    n = len(p)
    if n < CURVATURE_MIN_USED or fade == 0:
        return np.zeros(n, dtype=np.complex128), np.zeros(n), np.zeros(n)
    fits = [_quadric_targets(p, nrm, e1, e2, fade, thin) for thin in CURVATURE_THIN]
    target = sum(c * np.exp(4j * theta) / len(fits) for theta, c, _ in fits)
    return target, sum(c / len(fits) for _, c, _ in fits), fits[0][2]


def _quadric_targets(p, nrm, e1, e2, fade, thin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One fit of :func:`_curvatures` over the nearest points among a fixed random ``1 / thin``
    of the nodes: the angle of the principal direction in each frame, the confidence and how
    flat the fit is (``1 / (1 + (k1^2 + k2^2) / FLAT_CURVATURE^2)``, 0 where not determined),
    ``(n,)`` each."""
    n = len(p)
    conf, flat = np.zeros(n), np.zeros(n)
    rng = np.random.default_rng(0)
    m = max(n // thin, min(n, CURVATURE_NEIGHBOURS))
    sub = np.arange(n) if m == n else np.sort(rng.choice(n, m, replace=False))
    k = min(CURVATURE_NEIGHBOURS, m)
    _, nb = cKDTree(p[sub]).query(p, k, workers=-1)
    nbr = sub[nb.reshape(n, k)].astype(np.int64)
    s11, s12, s22 = np.zeros(n), np.zeros(n), np.zeros(n)
    r2, res2, used = np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int64)
    _fit_quadrics(p, nrm, e1, e2, nbr, CURVATURE_COS, s11, s12, s22, r2, res2, used)
    gap2 = (s11 - s22) ** 2 + 4.0 * s12**2  # |k1 - k2|^2
    scale2 = CURVATURE_RESIDUAL**2 * gap2 * r2**2  # (beta g r^2)^2
    ok = (used >= CURVATURE_MIN_USED) & (scale2 > 0)
    fit = 1.0 / (1.0 + res2[ok] / scale2[ok])
    conf[ok] = fade * fit * gap2[ok] / (gap2[ok] + CURVATURE_GAP**2)
    det = used >= CURVATURE_MIN_USED
    size2 = gap2[det] + (s11[det] + s22[det]) ** 2  # 2 (k1^2 + k2^2)
    flat[det] = 1.0 / (1.0 + 0.5 * size2 / FLAT_CURVATURE**2)
    return 0.5 * np.arctan2(2.0 * s12, s11 - s22), conf, flat


def facet_share(nbr: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Share of each point's neighbours whose normal is its own to ``FACET_TOLERANCE``.

    Parameters
    ----------
    nbr : (n, k) int, each point's neighbours (not the point itself)
    normals : (n, 3) float, unit

    Returns
    -------
    (n,) float64 in [0, 1]: about 1 inside a flat facet of a coarse mesh (and on any plane),
    0-0.2 on a fine mesh or a smooth surface
    """
    nrm = np.asarray(normals, dtype=np.float64)
    diff = np.abs(nrm[nbr] - nrm[:, None, :]).max(axis=2)
    return (diff < FACET_TOLERANCE).mean(axis=1)


def _facet_fade(share: np.ndarray) -> np.ndarray:
    """Factor ``(n,)`` of the curvature targets at a node's :func:`facet_share`: 1 up to
    ``FACET_SHARE[0]``, 0 from ``FACET_SHARE[1]``, linear between."""
    lo, hi = FACET_SHARE
    return 1.0 - np.clip((share - lo) / (hi - lo), 0.0, 1.0)


def _clean_share(noise: float) -> float:
    """How far :func:`smooth_learned_field` takes its clean-cloud weights (``CLEAN_HEAD_WEIGHT``,
    ``CLEAN_FEATURE_WEIGHT``) at a cloud's noise: ``2 f - 1`` of the curvature targets' fade
    ``f`` (:func:`_noise_fade`), clipped to [0, 1]: 1 when clean, 0.86 at ``CURVATURE_NOISE / 2``
    and 0 from ``CURVATURE_NOISE`` (``f`` 0.49) on, so a cloud whose targets are mostly faded
    (every 1 % noise draw) keeps the noisy weights exactly."""
    return min(max(2.0 * _noise_fade(noise) - 1.0, 0.0), 1.0)


def _noise_fade(noise: float) -> float:
    """Factor of the curvature targets at a cloud's noise: ``1 / (1 + (noise / noise_0)^4)``
    with ``noise_0 = CURVATURE_NOISE``, shifted and scaled to reach 0 at ``3 noise_0`` (1 at 0;
    0.93 at ``noise_0 / 2``, 0.49 at ``noise_0``, 0 from ``3 noise_0``, so the fit is skipped)."""
    end = 1.0 / (1.0 + (CURVATURE_NOISE_OFF / CURVATURE_NOISE) ** 4)
    return max(0.0, (1.0 / (1.0 + (noise / CURVATURE_NOISE) ** 4) - end) / (1.0 - end))


@numba.njit(parallel=True, cache=True)
def _fit_quadrics(p, nrm, e1, e2, nbr, cos_min, s11, s12, s22, r2, res2, used):  # pragma: no cover
    """Per point ``i``: least-squares height quadric ``h = a x^2 + b x y + c y^2 + d x + e y +
    f`` over its neighbours ``nbr[i]`` whose normal ``n_j . n_i > cos_min``, in the frame
    ``(e1_i, e2_i, n_i)`` (coordinates scaled by their RMS radius for conditioning; a ridge of
    1e-6 there). Writes the Hessian ``s11 = 2a, s12 = b, s22 = 2c`` (the shape operator at a
    level tangent plane), the RMS radius squared, the mean square height residual (over
    ``used - 6`` degrees of freedom) and the number of neighbours used."""
    n, k = nbr.shape
    for i in numba.prange(n):
        xs, ys, hs = np.zeros(k), np.zeros(k), np.zeros(k)
        cnt, acc = 0, 0.0
        for t in range(k):
            j = nbr[i, t]
            if nrm[j, 0] * nrm[i, 0] + nrm[j, 1] * nrm[i, 1] + nrm[j, 2] * nrm[i, 2] <= cos_min:
                continue
            dx, dy, dz = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1], p[j, 2] - p[i, 2]
            x = dx * e1[i, 0] + dy * e1[i, 1] + dz * e1[i, 2]
            y = dx * e2[i, 0] + dy * e2[i, 1] + dz * e2[i, 2]
            xs[cnt], ys[cnt] = x, y
            hs[cnt] = dx * nrm[i, 0] + dy * nrm[i, 1] + dz * nrm[i, 2]
            acc += x * x + y * y
            cnt += 1
        used[i] = cnt
        if cnt < 6 or acc <= 0.0:
            continue
        rr = acc / cnt
        sc = 1.0 / np.sqrt(rr)
        A = np.zeros((6, 6))
        b = np.zeros(6)
        v = np.zeros(6)
        for t in range(cnt):
            x, y = xs[t] * sc, ys[t] * sc
            v[0], v[1], v[2], v[3], v[4], v[5] = x * x, x * y, y * y, x, y, 1.0
            for r in range(6):
                b[r] += v[r] * hs[t]
                for c in range(r, 6):
                    A[r, c] += v[r] * v[c]
        for r in range(6):
            A[r, r] += 1e-6
            for c in range(r):
                A[r, c] = A[c, r]
        q = np.linalg.solve(A, b)
        sq = 0.0
        for t in range(cnt):
            x, y = xs[t] * sc, ys[t] * sc
            e = hs[t] - (q[0] * x * x + q[1] * x * y + q[2] * y * y + q[3] * x + q[4] * y + q[5])
            sq += e * e
        ss = sc * sc
        s11[i], s12[i], s22[i], r2[i] = 2.0 * q[0] * ss, q[1] * ss, 2.0 * q[2] * ss, rr
        res2[i] = sq / max(cnt - 6, 1)


@numba.njit(parallel=True, cache=True)
def _carry(nbr, n_src, e1_src, n_dst, e1_dst, e2_dst, cos4, sin4, mirror):  # pragma: no cover
    """Per edge ``(i, nbr[i, t])``: ``exp(4 i rho)`` as ``cos4, sin4`` and whether the
    normals disagree in sign (``mirror``), for source frames ``(n_src, e1_src)`` carried
    into destination frames ``(n_dst, e1_dst, e2_dst)``."""
    n, k = nbr.shape
    for i in numba.prange(n):
        for t in range(k):
            j = nbr[i, t]
            # R x = x + w x x + w x (w x x) / (1 + c), w = n_j x n_i, c = n_j . n_i
            c = n_src[j, 0] * n_dst[i, 0] + n_src[j, 1] * n_dst[i, 1] + n_src[j, 2] * n_dst[i, 2]
            sg = 1.0 if c >= 0.0 else -1.0
            c *= sg
            wx = sg * (n_src[j, 1] * n_dst[i, 2] - n_src[j, 2] * n_dst[i, 1])
            wy = sg * (n_src[j, 2] * n_dst[i, 0] - n_src[j, 0] * n_dst[i, 2])
            wz = sg * (n_src[j, 0] * n_dst[i, 1] - n_src[j, 1] * n_dst[i, 0])
            ux, uy, uz = e1_src[j, 0], e1_src[j, 1], e1_src[j, 2]
            ax = wy * uz - wz * uy
            ay = wz * ux - wx * uz
            az = wx * uy - wy * ux
            f = 1.0 / (1.0 + c)
            rx = ux + ax + f * (wy * az - wz * ay)
            ry = uy + ay + f * (wz * ax - wx * az)
            rz = uz + az + f * (wx * ay - wy * ax)
            x = rx * e1_dst[i, 0] + ry * e1_dst[i, 1] + rz * e1_dst[i, 2]
            y = rx * e2_dst[i, 0] + ry * e2_dst[i, 1] + rz * e2_dst[i, 2]
            r2 = x * x + y * y
            if r2 < 1e-24:  # cannot happen for unit normals with c >= 0; be safe
                x, y, r2 = 1.0, 0.0, 1.0
            c2 = (x * x - y * y) / r2
            s2 = 2.0 * x * y / r2
            cos4[i, t] = c2 * c2 - s2 * s2
            sin4[i, t] = 2.0 * c2 * s2
            mirror[i, t] = sg < 0.0


def _operator(nbr, n_src, e1_src, n_dst, e1_dst, e2_dst) -> sp.csr_matrix:
    """The averaging map as a real sparse matrix ``(2 n_dst, 2 n_src)`` over interleaved
    ``(re, im)`` of the weighted crosses (built row by row, no sort)."""
    n, k = nbr.shape
    c, s = np.zeros((n, k)), np.zeros((n, k))
    mirror = np.zeros((n, k), dtype=np.bool_)
    _carry(nbr, n_src, e1_src, n_dst, e1_dst, e2_dst, c, s, mirror)
    c, s = c / k, s / k
    f = np.where(mirror, -1.0, 1.0)
    # e^{4i rho} w: [[c, -s], [s, c]]; e^{4i rho} conj(w): [[c, s], [s, -c]]
    data = np.zeros((n, 2, k, 2))
    data[:, 0, :, 0], data[:, 0, :, 1] = c, -s * f
    data[:, 1, :, 0], data[:, 1, :, 1] = s, c * f
    cols = np.zeros((n, 2, k, 2), dtype=np.int64)
    cols[:, :, :, 0] = 2 * nbr[:, None, :]
    cols[:, :, :, 1] = 2 * nbr[:, None, :] + 1
    indptr = np.arange(0, 4 * n * k + 1, 2 * k, dtype=np.int64)
    return sp.csr_matrix((data.ravel(), cols.ravel(), indptr), shape=(2 * n, 2 * len(n_src)))


def smooth_cross_field(
    points: np.ndarray,
    normals: np.ndarray,
    u: np.ndarray,
    weights: np.ndarray | None = None,
    length: float = 0.05,
    neighbours: int = 16,
    max_points: int = 40_000,
    max_rounds: int = 512,
) -> np.ndarray:
    """Cross field ``u`` averaged over its points' nearest-neighbour graph.

    Each round averages over the ``neighbours`` nearest points (the point itself included),
    a step of mean square length ``s^2``; ``round((length / s)^2)`` rounds (at least 1, at
    most ``max_rounds``) average over a width of about ``length``, whatever the density.
    Above ``max_points`` points the crosses are first averaged into grid cells (of side
    ``length / 6``, or coarser until at most ``max_points`` cells hold points), the
    cells are smoothed, and every point takes its cell's cross, so the cost stays bounded.

    Parameters
    ----------
    points : (n, 3) float, where the field is given (unit-cube frame for the default length)
    normals : (n, 3) float, normals there (their signs do not matter; rows of zeros are
        left out and keep their ``u``)
    u : (n, 3) float, one direction of the cross per point
    weights : (n,) float >= 0, confidence of each direction (default all 1); a point whose
        neighbourhood carries no weight at all keeps its own direction
    length : float >= 0, width of the averaging, in the units of ``points``; 0 returns
        ``u`` projected and normalised
    neighbours : k of the graph
    max_points, max_rounds : cost bounds (above)

    Returns
    -------
    (n, 3) float64 unit directions tangent to ``normals``
    """
    return _on_graph(
        points, normals, u, weights, length, neighbours, max_points, _smooth, max_rounds
    )


def solve_cross_field(
    points: np.ndarray,
    normals: np.ndarray,
    u: np.ndarray,
    confidence: np.ndarray | None = None,
    length: float = 0.035,
    *,
    neighbours: int = 16,
    max_points: int = 40_000,
    tolerance: tuple[float, int] = (1e-6, 2000),
    feature_weight: float = 0.0,
    curvature_weight: float = 0.0,
    noise: float = 0.0,
) -> np.ndarray:
    """Cross field closest to ``u`` where it is confident and smooth elsewhere: the minimum
    of the module docstring's ``E`` on the points' nearest-neighbour graph.

    Where ``confidence`` is high the solution follows ``u`` up to a screened-Poisson length of
    about ``length``; where it is low (or 0) the solution is the smooth (harmonic) fill from
    the confident points around, however far. A constant field (parallel transport aside)
    is reproduced exactly. Above ``max_points`` points the energy is written on grid cells
    as in :func:`smooth_cross_field` (cell side ``length / 6`` or coarser; each cell's
    confidence the mean of its points', its target their confidence-weighted mean cross),
    and every point takes its cell's cross.

    Parameters
    ----------
    points : (n, 3) float (unit-cube frame for the default length)
    normals : (n, 3) float (signs do not matter; rows of zeros are left out and keep ``u``)
    u : (n, 3) float, one direction of each target cross
    confidence : (n,) float >= 0, the weight ``c`` of each target (default all 1); a
        connected part of the graph without any keeps its own directions
    length : float >= 0, the screened-Poisson length (units of ``points``); 0 returns ``u``
        projected and normalised
    neighbours : k of the graph (the point itself included, as in :func:`smooth_cross_field`)
    max_points : cost bound (above)
    tolerance : conjugate gradients' relative residual and iteration cap
    feature_weight : float >= 0, weight of the sharp-edge targets (:func:`feature_targets`,
        found on the graph's nodes) added to ``confidence``; 0 (the default) adds none
    curvature_weight : float >= 0, weight of the curvature targets (:func:`curvature_targets`
        on the graph's nodes, times their confidence); 0 (the default) adds none
    noise : float >= 0, the cloud's :func:`noise_level`, which fades the curvature targets

    Returns
    -------
    (n, 3) float64 unit directions tangent to ``normals``
    """
    for name, value in (("feature_weight", feature_weight), ("curvature_weight", curvature_weight),
                        ("noise", noise)):  # fmt: skip
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {value}")
    extra = (*tolerance, float(feature_weight), float(curvature_weight), float(noise))
    return _on_graph(points, normals, u, confidence, length, neighbours, max_points, _solve, extra)


def _on_graph(points, normals, u, weights, length, neighbours, max_points, kernel, extra):
    """Shared driver of :func:`smooth_cross_field` and :func:`solve_cross_field`: checks,
    zero normals, tangent frames, the grid-cell reduction above ``max_points`` points and
    the directions back. ``kernel(p, nrm, e1, e2, w, m, k, length, extra, at)`` maps the
    nodes' weighted crosses ``w = m exp(4 i alpha)`` (``(n,)`` complex) and weights
    ``m (n,)`` to one complex cross per query, in node ``at[q]``'s frame."""
    p = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or nrm.shape != p.shape or u.shape != p.shape:
        raise ValueError("points, normals and u must all be (n, 3) arrays of one length")
    m = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64).copy()
    if m.shape != (len(p),) or not np.all(np.isfinite(m)) or (m < 0).any():
        raise ValueError("weights must be (n,) finite and >= 0")
    if np.ndim(length) != 0:
        raise ValueError("length must be one number")
    length = float(length)
    if not (np.isfinite(length) and length >= 0):
        raise ValueError(f"length must be finite and >= 0, got {length}")
    size = np.linalg.norm(nrm, axis=1)
    if (size < 1e-12).any():  # zero normals (degenerate faces): left out, kept as given
        ok = size >= 1e-12
        out = tangent_unit(u, nrm)
        if ok.any():
            out[ok] = _on_graph(
                p[ok], nrm[ok], u[ok], m[ok], length, neighbours, max_points, kernel, extra
            )
        return out
    nrm = nrm / size[:, None]
    cur = tangent_unit(u, nrm)
    k = min(int(neighbours), len(p))
    if length == 0 or k < 2:
        return cur
    from crossgen.quad.prepare import tangent_frames  # any frame: the result does not depend on it

    e1, e2 = tangent_frames(nrm)
    alpha = 4.0 * np.arctan2(np.einsum("ij,ij->i", cur, e2), np.einsum("ij,ij->i", cur, e1))
    w = m * np.exp(1j * alpha)  # weighted crosses, each in its own frame
    if len(p) <= max_points:
        w = kernel(p, nrm, e1, e2, w, m, k, length, extra, np.arange(len(p)))
    else:  # averaged into grid cells, smoothed there, carried back to every point
        lo = p.min(axis=0)
        h = max(length / 6.0, float((p.max(axis=0) - lo).max()) / 2**20)
        while True:
            _, first, cell, count = np.unique(
                keys(np.floor((p - lo) / h).astype(np.int64)),
                return_index=True, return_inverse=True, return_counts=True,
            )  # fmt: skip
            if len(first) <= max_points:
                break
            h *= 1.25
        rep = (nrm[first], e1[first], e2[first])
        into = _transport(
            np.arange(len(p)), (nrm, e1), (rep[0][cell], rep[1][cell], rep[2][cell]), w
        )
        wc = (np.bincount(cell, into.real) + 1j * np.bincount(cell, into.imag)) / count
        mc = np.bincount(cell, m) / count
        wc = kernel(p[first], *rep, wc, mc, k, length, extra, cell)  # one per point
        w = _transport(np.arange(len(p)), (rep[0][cell], rep[1][cell]), (nrm, e1, e2), wc)
    a = np.where(np.abs(w) > 1e-150, np.angle(w), alpha) / 4.0
    return np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2


def _transport(idx, src, dst, w) -> np.ndarray:
    """Crosses ``w[idx]`` (complex, in the frames ``src = (normals, e1)``) carried into
    the frames ``dst = (normals, e1, e2)``, one per row of ``dst``."""
    c, s = np.zeros((len(idx), 1)), np.zeros((len(idx), 1))
    mirror = np.zeros((len(idx), 1), dtype=np.bool_)
    _carry(idx.astype(np.int64)[:, None], src[0], src[1], *dst, c, s, mirror)
    v = w[idx]
    return (c[:, 0] + 1j * s[:, 0]) * np.where(mirror[:, 0], np.conj(v), v)


def _smooth(p, nrm, e1, e2, w, m, k, length, max_rounds, at) -> np.ndarray:
    """The rounds of :func:`smooth_cross_field` of width ``length`` on complex crosses
    ``w (n,)`` at nodes ``p (n, 3)``: node ``at[q]``'s cross per query ``q`` (``(q,)``
    complex, in node ``at[q]``'s frame; ``m`` unused)."""
    dist, nbr = cKDTree(p).query(p, k, workers=-1)
    step2 = max(float(np.mean(dist**2)), 1e-30)
    rounds = int(np.clip(np.rint(length**2 / step2), 1, max_rounds))
    T = _operator(nbr.astype(np.int64), nrm, e1, nrm, e1, e2)
    x = np.zeros(2 * len(w))
    x[0::2], x[1::2] = w.real, w.imag
    for _ in range(rounds):
        x = T @ x
    return x[2 * at] + 1j * x[2 * at + 1]


def _solve(p, nrm, e1, e2, w, m, k, length, extra, at) -> np.ndarray:
    """The global solve of :func:`solve_cross_field` at nodes ``p (n, 3)`` with targets
    ``w = m exp(4 i alpha)`` and confidences ``m`` (plus the sharp-edge and curvature targets
    at the nodes when ``extra``'s weights are positive): node ``at[q]``'s cross per query."""
    rtol, maxiter, feature_weight, curvature_weight, noise = extra
    dist, nbr = cKDTree(p).query(p, k, workers=-1)
    n, nb = len(p), nbr[:, 1:].astype(np.int64)  # the point itself adds nothing to E
    scale = 1.0  # the data weight's factor per node (FLAT_WEIGHT)
    if curvature_weight > 0:  # the principal directions, as far as the cloud determines them
        fade = _noise_fade(noise)
        target, conf, flat = _curvatures(p, nrm, e1, e2, fade)
        if fade > 0:  # off on a coarse mesh's large facets (FACET_SHARE)
            keep = _facet_fade(facet_share(nb, nrm))
            target, conf = target * keep, conf * keep
            give = 1.0 - CURVATURE_HEAD_YIELD * conf  # the head yields to a sure target
            w, m = w * give, m * give
        scale = 1.0 - (1.0 - FLAT_WEIGHT) * np.maximum(fade - conf, 0.0) * flat
    if feature_weight > 0:  # the sharp-edge targets, added as the teacher adds its targets
        t, found = _features(nbr, nrm)
        wf = feature_weight * found
        angle = np.arctan2(np.einsum("ij,ij->i", t, e2), np.einsum("ij,ij->i", t, e1))
        w = w + wf * np.exp(4j * angle)
        m = m + wf
    if curvature_weight > 0:
        w = w + curvature_weight * target
        m = m + curvature_weight * conf
    B = _operator(nb, nrm, e1, nrm, e1, e2) * (k - 1)  # blocks T_ij of the edges
    deg = np.bincount(nb.ravel(), minlength=n) + float(k - 1)  # in + out
    lam = (k - 1) * max(float(np.mean(dist[:, 1:] ** 2)), 1e-30) / length**2
    d = np.repeat(deg + lam * scale * m, 2)
    H = (sp.diags(d) - B - B.T).tocsr()
    b = np.zeros(2 * n)
    b[0::2], b[1::2] = lam * scale * w.real, lam * scale * w.imag
    jacobi = sp.diags(1.0 / np.maximum(H.diagonal(), 1e-30))  # a point among its duplicates
    x, _ = spla.cg(H, b, rtol=rtol, maxiter=maxiter, M=jacobi)
    return (x[0::2] + 1j * x[1::2])[at]
