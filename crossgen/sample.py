"""sample.py: area-uniform random points on a triangle mesh, with face normals."""

from __future__ import annotations

import numpy as np

from crossgen.mesh import face_areas, face_normals
from crossgen.validate import validate_faces, validate_points


def sample_surface(
    V: np.ndarray, F: np.ndarray, count: int, seed: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw ``count`` points uniformly by area on the mesh ``V, F``.

    Faces are chosen with probability proportional to their area, then a point is
    drawn uniformly in the triangle with the square-root barycentric map
    ``(1 - sqrt(r1), sqrt(r1) (1 - r2), sqrt(r1) r2)``.

    Parameters
    ----------
    V : (n, 3) float
    F : (f, 3) int
    count : int
        Number of points, >= 0.
    seed : int or None
        Seed of ``np.random.default_rng``; the same seed gives the same points.

    Returns
    -------
    points : (count, 3) float64
    normals : (count, 3) float64
        Unit normal of the face each point lies on.
    face_index : (count,) int64
    """
    V = validate_points(V, "sample")
    F = validate_faces(F, len(V), "sample")
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 0:
        raise ValueError(f"sample: count must be a non-negative integer, not {count!r}")
    areas = face_areas(V, F)
    total = areas.sum()
    if len(F) == 0 or not total > 0:
        raise ValueError("sample: mesh has no faces with positive area")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(areas)
    face = np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right")
    face = np.minimum(face, len(F) - 1).astype(np.int64)
    r1 = np.sqrt(rng.random((count, 1)))
    r2 = rng.random((count, 1))
    a, b, c = V[F[face, 0]], V[F[face, 1]], V[F[face, 2]]
    points = (1.0 - r1) * a + r1 * (1.0 - r2) * b + r1 * r2 * c
    normals = face_normals(V, F)[face]
    return points, normals, face
