"""Reference stars: the catalogue stars brighter than a limit, moved to the frame epoch, as ICRS unit vectors.

The default catalogue is the packaged Yale Bright Star Catalogue
(:func:`startrack.sky.read_bsc5`) to V 6.5 (about 8400 stars, where it is
complete), moved by proper motion to the frame epoch
(:func:`startrack.sky.apply_proper_motion`).
"""

from __future__ import annotations

__all__ = ["ReferenceStars", "reference_stars"]

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_finite
from startrack.errors import ParameterError
from startrack.sky.catalog import apply_proper_motion, radec_to_vectors, read_bsc5


@dataclasses.dataclass(frozen=True, eq=False)
class ReferenceStars:
    """Catalogue stars prepared for identification.

    Attributes
    ----------
    ids : ndarray of int64 (m,)
        Catalogue ids (HR numbers for the BSC).
    vectors : ndarray (m, 3)
        ICRS unit vectors at `epoch`.
    mag : ndarray (m,)
        Magnitudes (V).
    epoch : float
        Epoch of the positions, years.
    mag_limit : float
        Faintest magnitude kept.
    """

    ids: np.ndarray
    vectors: np.ndarray
    mag: np.ndarray
    epoch: float
    mag_limit: float

    @property
    def tree(self) -> cKDTree:
        """k-d tree on the unit vectors (built once)."""
        t = self.__dict__.get("_tree")
        if t is None:
            t = cKDTree(self.vectors)
            object.__setattr__(self, "_tree", t)
        return t

    def __len__(self) -> int:
        return len(self.ids)


_REF_CACHE: dict = {}


def reference_stars(catalog=None, *, mag_limit: float = 6.5, epoch=None) -> ReferenceStars:
    """Catalogue stars brighter than `mag_limit`, moved to `epoch`, as unit vectors.

    Parameters
    ----------
    catalog : Table, optional
        Columns ``id``, ``ra``, ``dec`` (rad), ``mag`` and, for a change of
        epoch, ``pm_ra`` (mu_alpha*), ``pm_dec`` (rad/yr). Default the packaged
        Yale Bright Star Catalogue (:func:`startrack.sky.read_bsc5`); that
        one is cached per (mag_limit, epoch).
    mag_limit : float, optional
        Faintest magnitude kept; default 6.5 (where the BSC is complete).
    epoch : float, optional
        Epoch of the frame, decimal years (e.g. 2019.57); default the
        catalogue's own (2000.0 for the BSC: no proper motion applied).

    Returns
    -------
    ReferenceStars
    """
    check_finite("mag_limit", mag_limit)
    if epoch is not None:
        check_finite("epoch", epoch)
    key = (float(mag_limit), None if epoch is None else float(epoch))
    if catalog is None and key in _REF_CACHE:
        return _REF_CACHE[key]
    cat = read_bsc5() if catalog is None else catalog
    for col in ("id", "ra", "dec", "mag"):
        if col not in cat:
            raise ParameterError(f"`catalog` needs a column {col!r}; it has {cat.colnames}")
    cat = cat[np.flatnonzero(np.asarray(cat["mag"], dtype=float) <= mag_limit)]
    cat_epoch = float(cat.meta.get("epoch", 2000.0))
    if epoch is not None and float(epoch) != cat_epoch:
        if "pm_ra" not in cat or "pm_dec" not in cat:
            raise ParameterError(f"`catalog` needs pm_ra and pm_dec columns to move it to `epoch`={epoch!r}")
        cat = apply_proper_motion(cat, float(epoch))
        cat_epoch = float(epoch)
    ref = ReferenceStars(
        ids=np.asarray(cat["id"]).astype(np.int64),
        vectors=radec_to_vectors(cat["ra"], cat["dec"]),
        mag=np.asarray(cat["mag"], dtype=float),
        epoch=cat_epoch,
        mag_limit=float(mag_limit),
    )
    if catalog is None:
        if len(_REF_CACHE) >= 8:
            _REF_CACHE.pop(next(iter(_REF_CACHE)))
        _REF_CACHE[key] = ref
    return ref
