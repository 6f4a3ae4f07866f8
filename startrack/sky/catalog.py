"""Star catalogues: the Yale Bright Star Catalogue, proper motion, magnitudes to electrons.

The package ships a byte copy of the Yale Bright Star Catalogue, 5th revised
edition, in the Harvard binary format (``startrack/data/bsc5``; credit in
``startrack/data/CREDITS.md``). :func:`read_bsc5` reads it (or any file of the
same format) into a :class:`~startrack.table.Table` with one row per star:

=========  =====================================================================
column     meaning
=========  =====================================================================
``id``     Harvard Revised (HR) number, int
``ra``     right ascension, J2000 (equinox and epoch 2000.0), radians in [0, 2 pi)
``dec``    declination, J2000, radians
``mag``    visual magnitude V
``pm_ra``  proper motion in right ascension, mu_alpha* = d(ra)/dt cos(dec), rad/yr
``pm_dec`` proper motion in declination, d(dec)/dt, rad/yr
=========  =====================================================================

The 14 records the catalogue keeps for deleted entries (novae, clusters and
galaxies of the original HR list; all zero position) are dropped.
"""

from __future__ import annotations

__all__ = [
    "read_bsc5",
    "default_bsc5_path",
    "apply_proper_motion",
    "radec_to_vectors",
    "vectors_to_radec",
    "angular_separation",
    "stars_in_cone",
    "mag_to_electrons",
    "V_ZERO_POINT_PHOTONS",
]

from pathlib import Path

import numpy as np

from startrack._validate import check_finite, check_nonnegative, check_positive
from startrack.errors import CatalogError, ParameterError
from startrack.table import Table

#: Photon flux of a V = 0 star above the atmosphere over the Johnson-Cousins V
#: band, photons / s / m^2. From the Bessell, Castelli & Plez (1998, A&A 333,
#: 231) zero point f_lambda = 3.63e-9 erg / s / cm^2 / A at lambda_eff = 545 nm
#: (photon energy 3.645e-12 erg: 996 photons / s / cm^2 / A) times an effective
#: V bandwidth of 88 nm: 8.8e5 photons / s / cm^2. A star tracker's unfiltered
#: silicon band collects more (roughly 2 to 3 times for solar-type stars); pass
#: your own `zero_point_photons` for it.
V_ZERO_POINT_PHOTONS = 8.8e9

_HEADER = np.dtype([("star0", "<i4"), ("star1", "<i4"), ("starn", "<i4"), ("stnum", "<i4"),
                    ("mprop", "<i4"), ("nmag", "<i4"), ("nbent", "<i4")])
_RECORD = np.dtype([("xno", "<f4"), ("sra0", "<f8"), ("sdec0", "<f8"), ("is", "S2"),
                    ("mag", "<i2"), ("xrpm", "<f4"), ("xdpm", "<f4")])
assert _HEADER.itemsize == 28 and _RECORD.itemsize == 32


def default_bsc5_path() -> Path:
    """Path of the packaged copy of the Yale Bright Star Catalogue (``startrack/data/bsc5``)."""
    return Path(__file__).resolve().parents[1] / "data" / "bsc5"


def read_bsc5(path=None, *, keep_deleted: bool = False) -> Table:
    """Read the Yale Bright Star Catalogue in the Harvard binary format.

    Parameters
    ----------
    path : str or Path, optional
        The catalogue file; default the packaged copy (:func:`default_bsc5_path`).
    keep_deleted : bool, optional
        Keep the records of deleted entries (zero position and magnitude).
        Default False: they are dropped.

    Returns
    -------
    Table
        Columns ``id`` (HR number, int64), ``ra``, ``dec`` (J2000, rad), ``mag``
        (V), ``pm_ra`` (mu_alpha* = d ra/dt cos dec, rad/yr), ``pm_dec``
        (rad/yr), in catalogue (HR) order. ``meta`` holds the path, epoch
        2000.0 and the header.

    Raises
    ------
    CatalogError
        The file is missing, shorter than its header says, has a header that
        is not the BSC5 J2000 binary format (7 int32 ``0, 1, -N, 1, 1, 1, 32``;
        a negative count means J2000), or holds non-finite or out-of-range
        positions.

    Notes
    -----
    Format (``startrack/data/CREDITS.md`` and the Harvard/SAO "BSC5" binary description): a
    28-byte header of 7 little-endian int32, then N records of 32 bytes:
    XNO f4 (HR number), SRA0 f8 (rad), SDEC0 f8 (rad), IS char[2] (spectral
    type), MAG i2 (V x 100), XRPM f4 and XDPM f4 (rad/yr). The RA proper
    motion is the ASCII catalogue's (already times cos dec): for 61 Cyg A it
    gives 4.136 arcsec/yr, Hipparcos mu_alpha* 4.17.

    Examples
    --------
    >>> cat = read_bsc5()
    >>> len(cat), int(cat["id"][cat["mag"].argmin()])   # Sirius is HR 2491
    (9096, 2491)
    """
    path = default_bsc5_path() if path is None else Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CatalogError(f"cannot read catalogue file `path`={str(path)!r}: {exc}") from exc
    if len(data) < _HEADER.itemsize:
        raise CatalogError(
            f"catalogue file {str(path)!r} is truncated: {len(data)} bytes, shorter than the 28-byte BSC5 header"
        )
    hdr = np.frombuffer(data[: _HEADER.itemsize], _HEADER)[0]
    nstars = int(hdr["starn"])
    if not (hdr["nbent"] == _RECORD.itemsize and hdr["stnum"] == 1 and hdr["mprop"] == 1
            and hdr["nmag"] == 1 and nstars != 0):
        raise CatalogError(
            f"catalogue file {str(path)!r} is not a BSC5 binary with J2000 positions: header "
            f"{[int(v) for v in hdr.tolist()]}, expected [0, 1, -N, 1, 1, 1, 32]"
        )
    if nstars > 0:
        raise CatalogError(
            f"catalogue file {str(path)!r} holds B1950 positions (positive star count {nstars}); "
            "only J2000 is supported"
        )
    nstars = -nstars
    need = _HEADER.itemsize + nstars * _RECORD.itemsize
    if len(data) != need:
        raise CatalogError(
            f"catalogue file {str(path)!r} has {len(data)} bytes; its header announces {nstars} stars, "
            f"which need exactly {need} bytes (truncated or corrupt)"
        )
    rec = np.frombuffer(data, _RECORD, count=nstars, offset=_HEADER.itemsize)
    ra = rec["sra0"].astype(float)
    dec = rec["sdec0"].astype(float)
    pm_ra = rec["xrpm"].astype(float)
    pm_dec = rec["xdpm"].astype(float)
    mag = rec["mag"].astype(float) / 100.0
    hr = rec["xno"].astype(float)
    fields = {"SRA0": ra, "SDEC0": dec, "XRPM": pm_ra, "XDPM": pm_dec, "XNO": hr}
    for name, v in fields.items():
        if not np.all(np.isfinite(v)):
            raise CatalogError(f"catalogue file {str(path)!r} is corrupt: non-finite {name} values")
    bad = (ra < 0) | (ra > 2 * np.pi + 1e-9) | (np.abs(dec) > np.pi / 2 + 1e-9) | (hr != np.round(hr)) | (hr < 0)
    bad |= (np.abs(pm_ra) > 1e-3) | (np.abs(pm_dec) > 1e-3) | (np.abs(mag) > 30)  # 1e-3 rad/yr = 206"/yr
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise CatalogError(
            f"catalogue file {str(path)!r} is corrupt: record {i} has out-of-range values "
            f"(XNO={hr[i]}, SRA0={ra[i]}, SDEC0={dec[i]}, MAG={mag[i]}, XRPM={pm_ra[i]}, XDPM={pm_dec[i]})"
        )
    keep = np.ones(nstars, bool) if keep_deleted else ~((ra == 0) & (dec == 0) & (mag == 0))
    meta = {"source": str(path), "epoch": 2000.0, "equinox": "J2000", "catalogue": "BSC5",
            "header": [int(v) for v in hdr.tolist()]}
    return Table(
        {
            "id": hr[keep].astype(np.int64),
            "ra": np.mod(ra[keep], 2 * np.pi),
            "dec": dec[keep],
            "mag": mag[keep],
            "pm_ra": pm_ra[keep],
            "pm_dec": pm_dec[keep],
        },
        meta,
    )


def radec_to_vectors(ra, dec) -> np.ndarray:
    """Unit vectors (n, 3) in the ICRS/J2000 frame from right ascension and declination, radians."""
    ra = np.atleast_1d(np.asarray(ra, dtype=float))
    dec = np.atleast_1d(np.asarray(dec, dtype=float))
    cd = np.cos(dec)
    return np.stack([cd * np.cos(ra), cd * np.sin(ra), np.sin(dec)], axis=-1)


def vectors_to_radec(v):
    """Right ascension in [0, 2 pi) and declination (radians) of vectors (n, 3) (need not be unit)."""
    v = np.atleast_2d(np.asarray(v, dtype=float))
    ra = np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi)
    dec = np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1]))
    return ra, dec


def angular_separation(u, v) -> np.ndarray:
    """Angle (radians) between unit vectors `u` and `v` (..., 3), accurate at small angles (chord formula)."""
    d = np.asarray(u, dtype=float) - np.asarray(v, dtype=float)
    return 2.0 * np.arcsin(np.minimum(np.sqrt(np.einsum("...i,...i->...", d, d)) / 2.0, 1.0))


def apply_proper_motion(catalog: Table, epoch: float, *, from_epoch: float | None = None) -> Table:
    """Move catalogue stars by their proper motion to `epoch` (decimal Julian year).

    Parameters
    ----------
    catalog : Table
        Columns ``ra``, ``dec``, ``pm_ra`` (mu_alpha*, rad/yr), ``pm_dec`` (rad/yr).
    epoch : float
        Target epoch, years (e.g. 2019.57).
    from_epoch : float, optional
        Epoch of the positions; default ``catalog.meta["epoch"]`` or 2000.0.

    Returns
    -------
    Table
        A copy with ``ra``, ``dec`` moved and ``meta["epoch"] = epoch``.

    Notes
    -----
    Linear motion on the sphere: the unit vector moves by ``dt (pm_ra e_ra +
    pm_dec e_dec)`` (local east and north unit vectors) and is renormalised,
    which stays well defined at the poles. Parallax and radial velocity are
    ignored (below 1 mas/yr^2 for BSC stars over decades).
    """
    check_finite("epoch", epoch)
    if from_epoch is None:
        from_epoch = float(catalog.meta.get("epoch", 2000.0))
    check_finite("from_epoch", from_epoch)
    dt = float(epoch) - float(from_epoch)
    ra, dec = catalog["ra"].astype(float), catalog["dec"].astype(float)
    v = radec_to_vectors(ra, dec)
    east = np.stack([-np.sin(ra), np.cos(ra), np.zeros_like(ra)], axis=-1)
    north = np.stack([-np.sin(dec) * np.cos(ra), -np.sin(dec) * np.sin(ra), np.cos(dec)], axis=-1)
    v = v + dt * (catalog["pm_ra"][:, None] * east + catalog["pm_dec"][:, None] * north)
    ra2, dec2 = vectors_to_radec(v)
    out = catalog.copy()
    out["ra"] = ra2
    out["dec"] = dec2
    out.meta["epoch"] = float(epoch)
    return out


def stars_in_cone(catalog: Table, ra, dec, radius, *, mag_limit=None) -> Table:
    """Rows of `catalog` within `radius` (rad) of the direction (`ra`, `dec`) (rad), optionally V <= mag_limit."""
    check_positive("radius", radius)
    centre = radec_to_vectors(ra, dec)[0]
    cosang = radec_to_vectors(catalog["ra"], catalog["dec"]) @ centre
    keep = cosang >= np.cos(min(float(radius), np.pi))
    if mag_limit is not None:
        keep &= catalog["mag"] <= mag_limit
    return catalog[np.flatnonzero(keep)]


def mag_to_electrons(
    mag,
    *,
    aperture_mm: float,
    exposure_s: float,
    qe: float = 1.0,
    throughput: float = 1.0,
    obstruction: float = 0.0,
    zero_point_photons: float = V_ZERO_POINT_PHOTONS,
) -> np.ndarray:
    """Photoelectrons collected from stars of magnitude `mag`.

    Parameters
    ----------
    mag : array_like
        Magnitudes (V band unless your zero point says otherwise).
    aperture_mm : float
        Entrance pupil diameter D, mm (focal length / f-number), > 0.
    exposure_s : float
        Exposure time, s, > 0.
    qe : float, optional
        Quantum efficiency of the detector, in (0, 1]; default 1.
    throughput : float, optional
        Optics transmission, in (0, 1]; default 1.
    obstruction : float, optional
        Linear central obstruction (diameter ratio), in [0, 1); default 0.
    zero_point_photons : float, optional
        Photon flux of a magnitude-0 star over the band, photons / s / m^2;
        default :data:`V_ZERO_POINT_PHOTONS` (8.8e9, V band, see its note).

    Returns
    -------
    ndarray
        N_e = Z 10^(-0.4 mag) * pi (D/2)^2 (1 - obstruction^2) * t * qe * throughput.

    Examples
    --------
    >>> round(float(mag_to_electrons(0.0, aperture_mm=1000 * 2 / np.sqrt(np.pi), exposure_s=1.0)))  # 1 m^2
    8800000000
    >>> round(float(mag_to_electrons(6.0, aperture_mm=18.4, exposure_s=0.2, qe=0.6)))  # V 6, f/1.9 35 mm lens
    1118
    """
    mag = np.asarray(mag, dtype=float)
    check_finite("mag", mag)
    check_positive("aperture_mm", aperture_mm)
    check_positive("exposure_s", exposure_s)
    check_positive("zero_point_photons", zero_point_photons)
    for name, v in (("qe", qe), ("throughput", throughput)):
        check_positive(name, v)
        if v > 1:
            raise ParameterError(f"`{name}` must be in (0, 1], got {v!r}")
    check_nonnegative("obstruction", obstruction)
    if obstruction >= 1:
        raise ParameterError(f"`obstruction` must be in [0, 1), got {obstruction!r}")
    area_m2 = np.pi * (aperture_mm * 1e-3 / 2.0) ** 2 * (1.0 - obstruction**2)
    return zero_point_photons * 10.0 ** (-0.4 * mag) * area_m2 * exposure_s * qe * throughput
