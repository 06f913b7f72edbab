"""formats: one reader module per file format, used by :mod:`crossgen.io`.

Every reader has the signature ``read(data: bytes, max_elements: int) -> Raw`` and
returns unvalidated arrays; :func:`crossgen.io.load_bytes` validates them with
:mod:`crossgen.validate`. Readers check header counts against ``max_elements``
and against the size of the file before they allocate anything.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Raw:
    """What a reader found, before validation.

    Attributes
    ----------
    vertices : (n, 3) float
    faces : (f, 3) int or None
        Triangles (polygons are fan-triangulated by the reader); None for a point cloud.
    normals : (n, 3) float or None
        Per-vertex normals when the file has them.
    """

    vertices: np.ndarray
    faces: np.ndarray | None = None
    normals: np.ndarray | None = None
