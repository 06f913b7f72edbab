"""field_transfer.py: carry a cross field from the points it was solved on to other points.

The learned field is solved on the encoded point cloud (the protocol the headline AE
measures, docs/MODEL.md); the product writes it on a mesh's faces.
:func:`transfer_crosses` gives each destination the 4-RoSy power mean of its ``k``
nearest sources' crosses, read in the destination's tangent plane.
"""

from __future__ import annotations

import numpy as np

TRANSFER_NEIGHBOURS = 8  # k of crossgen run (docs/MODEL.md, "The product path carries ...")


def transfer_crosses(
    src_points: np.ndarray,
    src_normals: np.ndarray,
    src_u: np.ndarray,
    dst_points: np.ndarray,
    dst_normals: np.ndarray,
    k: int = TRANSFER_NEIGHBOURS,
    *,
    workers: int = 1,
) -> np.ndarray:
    """Crosses at ``dst_points``: the power mean of the ``k`` nearest sources' crosses.

    Each source cross is turned into the destination's tangent plane by the smallest
    rotation that takes the source's normal (or its opposite, whichever is nearer) to the
    destination's; for neighbours this is the projection into the plane up to the square of
    the normals' angle, but exact for all four arms, so that any arm of a source cross gives
    the same result. Its angle ``theta`` in a tangent frame there is taken four times and
    the sources are averaged as ``sum_j w_j exp(4 i theta_j)``
    (:func:`crossgen.runtime.combine_crosses`). ``w_j = |n_j . n_dst|``: a source whose
    plane is tilted far from the destination's (across a sharp edge) counts less; the
    normals' signs do not matter. Where the weighted sum vanishes (the sources cancel) the
    nearest source's cross is used; a source with a zero normal is projected, weight 0.

    Parameters
    ----------
    src_points : (n, 3) float, where the field is known
    src_normals : (n, 3) float, normals there (any length > 0, either sign)
    src_u : (n, 3) float, one direction of each source's cross (tangent or not)
    dst_points : (m, 3) float, where the field is wanted (e.g. face centroids)
    dst_normals : (m, 3) float, normals there (e.g. face normals); a zero row (a
        degenerate face) takes the nearest source's direction, unprojected
    k : nearest sources per destination (at most ``n`` are used)
    workers : threads of the nearest-neighbour query

    Returns
    -------
    u : (m, 3) float64 unit vectors with ``u . dst_normals = 0``; ``v = n x u`` for the
        unit normal ``n``
    """
    from scipy.spatial import cKDTree

    from crossgen.runtime import combine_crosses, tangent_unit

    p = np.asarray(src_points, dtype=np.float64)
    n_src = np.asarray(src_normals, dtype=np.float64)
    u_src = np.asarray(src_u, dtype=np.float64)
    q = np.asarray(dst_points, dtype=np.float64)
    n_dst = np.asarray(dst_normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or n_src.shape != p.shape or u_src.shape != p.shape:
        raise ValueError("src_points, src_normals and src_u must be (n, 3) arrays of one length")
    if q.ndim != 2 or q.shape[1] != 3 or n_dst.shape != q.shape:
        raise ValueError("dst_points and dst_normals must be (m, 3) arrays of one length")
    if len(p) == 0:
        raise ValueError("no source points to carry a cross field from")
    if len(q) == 0:
        return np.zeros((0, 3))
    k = max(1, min(int(k), len(p)))
    size = np.linalg.norm(n_src, axis=1, keepdims=True)
    n_src = np.divide(n_src, size, out=np.zeros_like(n_src), where=size > 0)
    _, nb = cKDTree(p).query(q, k, workers=workers)
    nb = nb.reshape(len(q), k).T  # (k, m): the j-th nearest source of each destination
    size = np.linalg.norm(n_dst, axis=1)
    ok = size > 1e-12
    # rows gathered by np.take: the values of fancy indexing, at a fraction of its time
    u = tangent_unit(np.take(u_src, nb[0], axis=0), n_dst)  # kept where n_dst is 0
    if ok.any():
        if not ok.all():  # degenerate faces (zero normals) keep the nearest source's cross
            nb, n_dst, size = nb[:, ok], n_dst[ok], size[ok]
        n_ok = n_dst / size[:, None]
        a = np.take(n_src, nb, axis=0)  # (k, m, 3)
        cos = np.einsum("kmi,mi->km", a, n_ok)
        a *= np.where(cos < 0.0, -1.0, 1.0)[..., None]
        cos = np.abs(cos)
        # R x = x - ((b . x) / (1 + a . b)) (a + b) turns a to b, for x normal to a
        x = np.take(u_src, nb, axis=0).reshape(-1, 3)
        x = tangent_unit(x, a.reshape(-1, 3)).reshape(a.shape)
        bx = np.einsum("kmi,mi->km", x, n_ok)
        x -= (bx / (1.0 + cos))[..., None] * (a + n_ok[None])
        mean, strength = combine_crosses(x, cos, n_ok)
        strong = strength > 1e-9  # elsewhere the nearest source's projected cross stays
        u[np.flatnonzero(ok)[strong]] = mean[strong]
    return u
