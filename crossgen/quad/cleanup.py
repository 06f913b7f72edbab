"""cleanup.py: from the extracted polygons to a pure-quad mesh.

1. On open inputs, the face cycles that run around an input boundary loop are holes of the
   surface, not faces: they are dropped, which keeps each boundary loop closed and open.
2. Polygons with six or more sides are cut into quads while the cut edge is new: the cut that
   adds the fewest singular vertices first, then the 4-run whose corner angles are closest to
   90 degrees; below eight sides only where the cut adds none.
3. One Catmull-Clark-style split without smoothing: a quad gives 4 quads, an n-gon n quads around
   its centroid. Every face of the result is a quad; edges keep two faces (or one on a boundary).
"""

from __future__ import annotations

import numpy as np

from crossgen.mesh import undirected_edges


def drop_hole_faces(
    faces: list[np.ndarray], P: np.ndarray, PN: np.ndarray, boundary: np.ndarray
) -> list[np.ndarray]:
    """Faces that are not holes around the input's boundary loops.

    A hole is a polygon of five or more sides with at least 80 % of its vertices on the input
    boundary, or any polygon made only of boundary vertices that faces inwards (its vector area
    points against its vertex normals).
    """
    if not boundary.any():
        return faces
    kept = []
    for f in faces:
        share = boundary[f].mean()
        if len(f) >= 5 and share >= 0.8:
            continue
        if share == 1.0 and _vector_area(P[f]) @ PN[f].sum(axis=0) < 0:
            continue
        kept.append(f)
    return kept


def _vector_area(pts: np.ndarray) -> np.ndarray:
    return 0.5 * np.cross(pts, np.roll(pts, -1, axis=0)).sum(axis=0)


def _corner_ring(
    faces: list[np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The polygons' corners in one array, each with its neighbours in its polygon.

    Returns
    -------
    flat : (c,) int64
        Vertex of each corner, polygon after polygon.
    succ, pred : (c,) int64
        Index into ``flat`` of the next and the previous corner of the same polygon.
    face_id : (c,) int64
        Polygon of each corner.
    """
    sizes = np.array([len(f) for f in faces], dtype=np.int64)
    flat = np.concatenate(faces).astype(np.int64)
    start = np.repeat(np.cumsum(sizes) - sizes, sizes)
    ring = np.repeat(sizes, sizes)
    pos = np.arange(len(flat)) - start
    face_id = np.repeat(np.arange(len(faces)), sizes)
    return flat, start + (pos + 1) % ring, start + (pos - 1) % ring, face_id


def _corner_cost(pts: np.ndarray, normal: np.ndarray) -> float:
    """|corner angle - 90 deg| summed over the 4 corners of a candidate quad ``(4, 3)``; a corner
    that turns against ``normal`` (the polygon's vector area) counts as reflex, 360 - angle."""
    cost = 0.0
    for k in range(4):
        a = pts[k - 1] - pts[k]
        b = pts[(k + 1) % 4] - pts[k]
        c = a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-30)
        theta = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
        if np.cross(b, a) @ normal < 0.0:
            theta = 360.0 - theta
        cost += abs(theta - 90.0)
    return cost


_ALWAYS_CUT = 8  # polygons of this many sides are cut even where a cut adds singular vertices
_CHANGE_COST = 1000.0  # degrees of corner cost per singular vertex a cut adds


def cut_large_polygons(faces: list[np.ndarray], P: np.ndarray) -> list[np.ndarray]:
    """Cut 4-runs off polygons of 6+ sides while the new diagonal edge does not exist yet.

    Among the runs, the cut that adds the fewest singular vertices to the split mesh (its two
    ends gain an edge: a valence-3 end becomes regular, a valence-4 one irregular; the
    polygon's centre loses two sides) comes first, then the one whose corners are closest to
    90 degrees (a reflex corner counted as such). A polygon of fewer than ``_ALWAYS_CUT`` sides
    is only cut where that does not add singular vertices: a 6-gon left whole is one valence-6
    centre, cut between two regular corners it would be two valence-5 corners.
    """
    if not any(len(f) >= 6 for f in faces):
        return [np.asarray(f, dtype=np.int64) for f in faces]
    flat, succ, _, _ = _corner_ring(faces)
    lo, hi = np.minimum(flat, flat[succ]), np.maximum(flat, flat[succ])
    edges = set(zip(lo.tolist(), hi.tolist(), strict=True))
    valence = np.bincount(flat, minlength=len(P))  # closed and manifold: faces = edges
    out = []
    for f in faces:
        if len(f) < 6:
            out.append(np.asarray(f, dtype=np.int64))
            continue
        f = list(f)
        while len(f) >= 6:
            best, best_cost = -1, np.inf
            normal = _vector_area(P[f])
            for k in range(len(f)):
                run = [f[(k + r) % len(f)] for r in range(4)]
                key = (min(run[0], run[3]), max(run[0], run[3]))
                if len(set(run)) < 4 or key in edges:
                    continue
                # singular vertices the cut adds after the split: its two ends gain an edge,
                # the polygon (its centre) loses two sides
                ends = valence[[run[0], run[3]]]
                change = int(np.sum(ends + 1 != 4) - np.sum(ends != 4))
                change += int(len(f) - 2 != 4) - 1
                if change > 0 and len(f) < _ALWAYS_CUT:
                    continue
                cost = _CHANGE_COST * change + _corner_cost(P[run], normal)
                if cost < best_cost:
                    best, best_cost = k, cost
            if best < 0:
                break
            run = [f[(best + r) % len(f)] for r in range(4)]
            edges.add((min(run[0], run[3]), max(run[0], run[3])))
            valence[[run[0], run[3]]] += 1
            out.append(np.array(run, dtype=np.int64))
            rest = [f[(best + r) % len(f)] for r in range(3, len(f) + 1)]
            f = rest
        out.append(np.array(f, dtype=np.int64))
    return out


def split_to_quads(
    faces: list[np.ndarray], P: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One Catmull-Clark topology step: every polygon of n sides -> n quads.

    Parameters
    ----------
    faces : list of (k,) int64
        Polygons over ``P``, counter-clockwise seen from outside.
    P : (m, 3) float64

    Returns
    -------
    QV : (m + e + p, 3) float64
        Old vertices, then edge midpoints, then face centroids.
    Q : (sum k, 4) int64
        Quads ``(corner, next midpoint, centroid, previous midpoint)``, same orientation.
    edge_ends : (e, 2) int64
        The edge each midpoint splits.
    n_old : (1,) int64
        Number of old vertices (``m``), as an array for symmetry.
    """
    flat, succ, pred, face_id = _corner_ring(faces)
    edge_ends, mid, _ = undirected_edges(flat, flat[succ])
    m, ne = len(P), len(edge_ends)
    prev_mid = mid[pred]
    centroid = np.zeros((len(faces), 3))
    np.add.at(centroid, face_id, P[flat])
    centroid /= np.bincount(face_id, minlength=len(faces))[:, None]
    QV = np.vstack([P, 0.5 * (P[edge_ends[:, 0]] + P[edge_ends[:, 1]]), centroid])
    Q = np.stack([flat, m + mid, m + ne + face_id, m + prev_mid], axis=1)
    return QV, Q.astype(np.int64), edge_ends, np.array([m])
