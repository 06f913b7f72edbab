"""normalize.py: the similarity transform into the unit cube and back.

The centre of the bounding box goes to the origin and the longest side becomes
:data:`TARGET_SIZE` (0.9), so the shape fits in ``[-0.45, 0.45]^3`` with a margin
inside ``[-0.5, 0.5]^3``. The transform is kept so every output can be mapped back
to the input's coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crossgen.validate import validate_points

#: Longest bounding-box side after normalisation.
TARGET_SIZE = 0.9


@dataclass(frozen=True)
class Normalization:
    """``p_unit = (p - center) * scale`` and its inverse.

    Attributes
    ----------
    center : (3,) float64
        Bounding-box centre in input coordinates.
    scale : float
        Positive factor applied after centring.
    """

    center: np.ndarray
    scale: float

    @classmethod
    def fit(cls, points: np.ndarray) -> Normalization:
        """Fit to ``points (n, 3)``: bbox centre to the origin, longest side to 0.9.

        A single point (or all points equal) gets scale 1.
        """
        p = validate_points(points, "normalize")
        lo, hi = p.min(axis=0), p.max(axis=0)
        extent = float((hi - lo).max())
        scale = TARGET_SIZE / extent if extent > 0 else 1.0
        return cls(center=(lo + hi) / 2.0, scale=scale)

    def apply(self, p: np.ndarray) -> np.ndarray:
        """Input coordinates -> unit cube; ``p (..., 3)`` -> same shape, float64."""
        return (np.asarray(p, dtype=np.float64) - self.center) * self.scale

    def invert(self, p: np.ndarray) -> np.ndarray:
        """Unit cube -> input coordinates; ``p (..., 3)`` -> same shape, float64."""
        return np.asarray(p, dtype=np.float64) / self.scale + self.center

    def to_dict(self) -> dict:
        """JSON-ready ``{"center": [x, y, z], "scale": s}``."""
        return {"center": [float(c) for c in self.center], "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, d: dict) -> Normalization:
        """Inverse of :meth:`to_dict`; raises ``ValueError`` on a malformed dict."""
        try:
            center = np.asarray(d["center"], dtype=np.float64).reshape(3)
            scale = float(d["scale"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(
                "normalization must be a dict with 'center' (3 numbers) and 'scale'"
            ) from None
        if not np.isfinite(center).all() or not np.isfinite(scale) or scale <= 0:
            raise ValueError("normalization needs a finite center and a positive finite scale")
        return cls(center=center, scale=scale)
