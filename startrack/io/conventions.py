"""Pixel conventions of other tools: tetra3 / cedar-solve centroids, FITS 1-based pixels."""

from __future__ import annotations

__all__ = ['to_tetra3_centroids', 'from_tetra3_centroids', 'to_fits_pixels', 'from_fits_pixels']

import numpy as np

from startrack._validate import check_points


def to_tetra3_centroids(xy) -> np.ndarray:
    """Our (x, y) positions (n, 2) -> tetra3 / cedar-solve centroids (n, 2) = (y, x), first pixel centre at (0.5, 0.5).

    Examples
    --------
    >>> to_tetra3_centroids([[0.0, 0.0], [10.0, 2.0]])
    array([[ 0.5,  0.5],
           [ 2.5, 10.5]])
    """
    a = check_points("xy", xy, 2)
    return a[:, ::-1] + 0.5


def from_tetra3_centroids(yx) -> np.ndarray:
    """tetra3 centroids (n, 2) = (y, x), (0.5, 0.5) at the first pixel centre -> our (x, y) (n, 2)."""
    a = check_points("yx", yx, 2)
    return a[:, ::-1] - 0.5


def to_fits_pixels(xy) -> np.ndarray:
    """Our (x, y) -> FITS / DS9 1-based (x, y): the first pixel centre is (1, 1)."""
    return check_points("xy", xy, 2) + 1.0


def from_fits_pixels(xy) -> np.ndarray:
    """FITS / DS9 1-based (x, y) -> our 0-based (x, y)."""
    return check_points("xy", xy, 2) - 1.0
