"""Reference stars: the catalogue stars brighter than a limit, moved to the frame epoch, as ICRS unit vectors.

The default catalogue is the packaged Yale Bright Star Catalogue
(:func:`startrack.sky.read_bsc5`) to V 6.5 (about 8400 stars, where it is
complete), moved by proper motion to the frame epoch
(:func:`startrack.sky.apply_proper_motion`).

Each :class:`ReferenceStars` also knows its catalogue independently of the
epoch (:attr:`ReferenceStars.catalog_key`, :attr:`ReferenceStars.base_vectors`):
the pattern database (:mod:`startrack.attitude.patterns`) is keyed by it, so
frames of any epoch share one database. :meth:`ReferenceStars.blend` merges
stars closer than a camera resolves (a close double is one detection) into
one entry at their flux-weighted position.
"""

from __future__ import annotations

__all__ = ["ReferenceStars", "reference_stars"]

import dataclasses
import hashlib

import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_finite
from startrack.errors import ParameterError
from startrack.sky.aberration import aberrate, check_velocity_kms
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
    catalog_id : str or None
        Identifier of the catalogue and selection, the same at every epoch
        (set by :func:`reference_stars`); default None (:attr:`catalog_key`
        is then a checksum of the stars).
    catalog_vectors : ndarray (m, 3) or None
        Unit vectors at the catalogue's own epoch; default None (`vectors`).
    velocity_kms : tuple of 3 floats or None
        Observer's barycentric velocity (km/s, ICRS) for which `vectors` are
        apparent directions (stellar aberration, :meth:`aberrated`); default
        None (astrometric directions).
    """

    ids: np.ndarray
    vectors: np.ndarray
    mag: np.ndarray
    epoch: float
    mag_limit: float
    catalog_id: str | None = None
    catalog_vectors: np.ndarray | None = None
    velocity_kms: tuple | None = None

    @property
    def catalog_key(self) -> str:
        """Identifier of the catalogue independent of the epoch (`catalog_id`, else a checksum of the stars)."""
        if self.catalog_id is not None:
            return self.catalog_id
        k = self.__dict__.get("_key")
        if k is None:
            h = hashlib.sha256(np.ascontiguousarray(self.ids, dtype="<i8").tobytes())
            h.update(np.ascontiguousarray(self.base_vectors, dtype="<f8").tobytes())
            h.update(np.ascontiguousarray(self.mag, dtype="<f8").tobytes())
            k = "stars-" + h.hexdigest()[:20]
            object.__setattr__(self, "_key", k)
        return k

    @property
    def base_vectors(self) -> np.ndarray:
        """Unit vectors at the catalogue epoch (what the pattern database is built from)."""
        return self.vectors if self.catalog_vectors is None else self.catalog_vectors

    def aberrated(self, velocity_kms):
        """The stars at their apparent directions for an observer moving at `velocity_kms` (km/s, ICRS, barycentric).

        The catalogue key and base vectors stay (one pattern database serves
        both); :func:`startrack.sky.aberration.aberrate` moves `vectors`. The
        stars must be astrometric (`velocity_kms` None).
        """
        if self.velocity_kms is not None:
            raise ParameterError("these reference stars are already corrected for aberration "
                                 f"(velocity {list(self.velocity_kms)} km/s)")
        v = check_velocity_kms("velocity_kms", velocity_kms)
        return dataclasses.replace(self, vectors=aberrate(self.vectors, v), catalog_vectors=self.base_vectors,
                                   velocity_kms=tuple(float(c) for c in v))

    def blend(self, radius_rad: float):
        """Stars closer than `radius_rad` merged into one entry each (a close double seen as one star).

        A merged entry has the flux-weighted mean direction of its members, their
        summed flux as magnitude and the id of the brightest; the other stars are
        unchanged, in their order.

        Parameters
        ----------
        radius_rad : float
            Largest separation merged, radians (e.g. one pixel's angle); rounded
            to a geometric grid of steps 2**(1/4), so that nearby focal lengths
            share one result (cached).

        Returns
        -------
        stars : ReferenceStars
            Itself when nothing is merged.
        rows : ndarray of int64 (len(self),)
            Row of `stars` that each row of `self` went into.
        """
        cache = self.__dict__.setdefault("_blends", {})
        step = np.log(2.0) / 4.0
        key = float(np.exp(np.round(np.log(float(radius_rad)) / step) * step)) if radius_rad > 0 else 0.0
        if key in cache:
            return cache[key]
        n = len(self)
        pairs = self.tree.query_pairs(2.0 * np.sin(key / 2.0), output_type="ndarray") if key > 0 else []
        if len(pairs) == 0:
            out = (self, np.arange(n))
        else:
            # connected groups (union-find by repeated relabelling: the groups are tiny)
            root = np.arange(n)
            for _ in range(n):
                a, b = root[pairs[:, 0]], root[pairs[:, 1]]
                if np.all(a == b):
                    break
                lo = np.minimum(a, b)
                np.minimum.at(root, pairs[:, 0], lo)
                np.minimum.at(root, pairs[:, 1], lo)
                root = root[root]
            flux = 10.0 ** (-0.4 * self.mag)
            # representative: the brightest member of each group
            order = np.lexsort((self.mag, root))
            first = order[np.r_[True, root[order][1:] != root[order][:-1]]]
            rep_of_root = np.empty(n, dtype=np.int64)
            rep_of_root[root[first]] = first
            rep = rep_of_root[root]
            keep = np.flatnonzero(rep == np.arange(n))
            new_row = np.full(n, -1, dtype=np.int64)
            new_row[keep] = np.arange(len(keep))
            rows = new_row[rep]
            def merged(vec):
                s = np.zeros((len(keep), 3))
                np.add.at(s, rows, vec * flux[:, None])
                return s / np.linalg.norm(s, axis=1, keepdims=True)
            fsum = np.bincount(rows, weights=flux, minlength=len(keep))
            stars = ReferenceStars(ids=self.ids[keep], vectors=merged(self.vectors), mag=-2.5 * np.log10(fsum),
                                   epoch=self.epoch, mag_limit=self.mag_limit,
                                   catalog_id=f"{self.catalog_key}-blend{key:.6g}",
                                   catalog_vectors=merged(self.base_vectors), velocity_kms=self.velocity_kms)
            out = (stars, rows)
        cache[key] = out
        return out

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
    base_vectors = radec_to_vectors(cat["ra"], cat["dec"])
    h = hashlib.sha256(np.ascontiguousarray(cat["id"], dtype="<i8").tobytes())
    for col in ("ra", "dec", "mag"):
        h.update(np.ascontiguousarray(cat[col], dtype="<f8").tobytes())
    catalog_id = f"{'bsc5' if catalog is None else 'catalog'}-V{float(mag_limit):g}-{h.hexdigest()[:20]}"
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
        catalog_id=catalog_id,
        catalog_vectors=base_vectors,
    )
    if catalog is None:
        if len(_REF_CACHE) >= 8:
            _REF_CACHE.pop(next(iter(_REF_CACHE)))
        _REF_CACHE[key] = ref
    return ref
