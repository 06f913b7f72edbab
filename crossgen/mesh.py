"""mesh.py: per-face and topological quantities of triangle meshes.

``V, F`` is the standard argument pair: ``V (n, 3) float`` vertex positions,
``F (f, 3) int`` triangle indices into ``V``.
"""

from __future__ import annotations

import numpy as np


def face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unit normals per face.

    Returns ``(f, 3) float64``; a degenerate face gets the zero vector.
    """
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n, dtype=np.float64), where=length > 0)


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area per face, ``(f,) float64``."""
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return 0.5 * np.linalg.norm(n, axis=1)
