"""World coordinates of a solved frame: pixel <-> (RA, Dec), and a FITS WCS (TAN with SIP distortion).

:func:`pixel_to_radec` and :func:`radec_to_pixel` use the solution itself:
the fitted camera (focal length, principal point, radial k1) and attitude,
and, when the solve corrected for stellar aberration
(:mod:`startrack.sky.aberration`), the observer velocity it used. The sky
positions are astrometric ICRS (catalogue) positions at the frame epoch:
those a catalogue star at that pixel has (with aberration corrected they
differ from the boresight's ``ra_deg``, ``dec_deg``, which give the
camera's orientation, by the aberration).

:func:`to_wcs` gives the same mapping as an ``astropy.wcs.WCS``: a gnomonic
(TAN) projection about the principal point with SIP distortion polynomials
("RA---TAN-SIP", "DEC--TAN-SIP"), fitted by linear least squares to the exact
mapping on a grid of pixels over the frame. SIP rather than TPV, because
the camera's distortion is a polynomial in pixel offsets from the principal
point, which is what SIP describes (TPV is a polynomial in intermediate world
coordinates); SIP carries its inverse (AP, BP), so sky to pixel needs no
iteration; and astrometry.net writes and reads SIP, as do astropy, DS9 and
SAOImage tools. Pixel coordinates in astropy with ``origin=0`` are ours
(0-based, integers at pixel centres); the FITS header's CRPIX is 1-based.

astropy is imported inside the functions that need it (the ``[fits]`` extra).
"""

from __future__ import annotations

__all__ = ["pixel_to_radec", "radec_to_pixel", "to_wcs", "wcs_header", "wcs_fits_bytes", "check_solved",
           "DEFAULT_SIP_ORDER"]

import datetime
import io as _io

import numpy as np

from startrack._validate import as_real
from startrack.errors import ParameterError, ShapeError, SolveError
from startrack.sky.aberration import aberrate, unaberrate
from startrack.sky.catalog import radec_to_vectors, vectors_to_radec
from startrack.units import DEG_PER_RAD, RAD_PER_DEG

#: order of the SIP polynomials (forward and inverse); 5 fits the k1 model to about 1e-5 px on 11 deg frames
DEFAULT_SIP_ORDER = 5
#: pixels per side of the grid the WCS is fitted on
_GRID = 33


def check_solved(result, what: str = "a WCS"):
    """SolveError unless `result` is a solved SolveResult (the message says why it is not)."""
    if not getattr(result, "solved", False) or getattr(result, "rotation", None) is None:
        reason = getattr(result, "reason", "no solution")
        raise SolveError(f"{what} needs a solved frame; this one is not solved ({reason})")


def _velocity(result):
    v = getattr(result, "velocity_kms", None)
    return None if v is None else np.asarray(v, dtype=float)


def _pixels(x, y, names=("x", "y")):
    x = as_real(names[0], x)
    y = as_real(names[1], y)
    try:
        x, y = np.broadcast_arrays(x, y)
    except ValueError:
        raise ShapeError(f"`{names[0]}` and `{names[1]}` must broadcast together, got shapes {np.shape(x)} and "
                         f"{np.shape(y)}") from None
    return x, y


def _pixels_to_sky(result, xy):
    """Astrometric ICRS unit vectors (n, 3) of pixel positions (n, 2)."""
    v = result.lens.pixels_to_vectors(xy) @ np.asarray(result.rotation)
    vel = _velocity(result)
    if vel is not None:
        v = unaberrate(v, vel)
    return v


def pixel_to_radec(result, x, y):
    """Sky position (RA, Dec), degrees, of pixel positions under a solution.

    Parameters
    ----------
    result : SolveResult
        A solved frame.
    x, y : array_like
        Pixel positions (column, row; 0-based, integers at pixel centres), broadcast together.

    Returns
    -------
    ra_deg, dec_deg : ndarray
        Astrometric ICRS position at the frame epoch, degrees (RA in [0, 360)); NaN for a NaN pixel.

    Raises
    ------
    SolveError
        `result` is not solved.
    """
    check_solved(result, "`pixel_to_radec`")
    x, y = _pixels(x, y)
    xy = np.column_stack([x.ravel(), y.ravel()])
    ra = np.full(len(xy), np.nan)
    dec = np.full(len(xy), np.nan)
    ok = np.all(np.isfinite(xy), axis=1)
    if ok.any():
        r, d = vectors_to_radec(_pixels_to_sky(result, xy[ok]))
        ra[ok], dec[ok] = r * DEG_PER_RAD, d * DEG_PER_RAD
    return ra.reshape(x.shape), dec.reshape(x.shape)


def radec_to_pixel(result, ra_deg, dec_deg):
    """Pixel position (x, y) of sky positions under a solution (the inverse of :func:`pixel_to_radec`).

    Parameters
    ----------
    result : SolveResult
        A solved frame.
    ra_deg, dec_deg : array_like
        Astrometric ICRS position at the frame epoch, degrees, broadcast together.

    Returns
    -------
    x, y : ndarray
        Pixels (0-based, integers at pixel centres); NaN for directions
        behind the camera and for NaN input. Positions off the frame are
        returned as they fall.

    Raises
    ------
    SolveError
        `result` is not solved.
    """
    check_solved(result, "`radec_to_pixel`")
    ra, dec = _pixels(ra_deg, dec_deg, ("ra_deg", "dec_deg"))
    flat = np.column_stack([ra.ravel(), dec.ravel()])
    out = np.full(flat.shape, np.nan)
    ok = np.all(np.isfinite(flat), axis=1)
    if ok.any():
        v = radec_to_vectors(flat[ok, 0] * RAD_PER_DEG, flat[ok, 1] * RAD_PER_DEG)
        vel = _velocity(result)
        if vel is not None:
            v = aberrate(v, vel)
        out[ok] = result.lens.vectors_to_pixels(v @ np.asarray(result.rotation).T)
    return out[:, 0].reshape(ra.shape), out[:, 1].reshape(ra.shape)


def _monomials(u, v, order, lowest):
    """Columns u^p v^q for lowest <= p + q <= order, and their (p, q)."""
    terms = [(p, d - p) for d in range(lowest, order + 1) for p in range(d, -1, -1)]
    return np.column_stack([u**p * v**q for p, q in terms]), terms


def _fit_sip(result, order):
    """CRPIX (0-based), CRVAL (deg), CD (deg/px), SIP A, B, AP, BP ((order+1)^2 arrays), the worst fit error (px)."""
    h, w = result.shape
    cx, cy = (float(c) for c in result.principal_point)
    gx, gy = np.meshgrid(np.linspace(-0.5, w - 0.5, _GRID), np.linspace(-0.5, h - 0.5, _GRID))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    s = _pixels_to_sky(result, xy)
    good = np.all(np.isfinite(s), axis=1)  # a strongly negative k1 folds the frame's corners: no sky direction
    if np.count_nonzero(good) < 0.9 * len(good):
        raise SolveError(f"the solution's camera (k1 = {result.k1:.4g}) maps only {np.count_nonzero(good)} of "
                         f"{len(good)} grid points of the frame to the sky: no WCS for it")
    xy, s = xy[good], s[good]
    c0 = _pixels_to_sky(result, np.array([[cx, cy]]))[0]
    ra0, dec0 = (float(np.ravel(a)[0]) for a in vectors_to_radec(c0[None, :]))
    ra0, dec0 = ra0 % (2 * np.pi), dec0
    east = np.array([-np.sin(ra0), np.cos(ra0), 0.0])
    north = np.array([-np.sin(dec0) * np.cos(ra0), -np.sin(dec0) * np.sin(ra0), np.cos(dec0)])
    den = s @ c0
    xi = (s @ east) / den * DEG_PER_RAD
    eta = (s @ north) / den * DEG_PER_RAD
    u, v = xy[:, 0] - cx, xy[:, 1] - cy
    scale = max(w, h) / 2.0  # conditioning: monomials of u / scale
    M, terms = _monomials(u / scale, v / scale, order, 1)
    coef, *_ = np.linalg.lstsq(M, np.column_stack([xi, eta]), rcond=None)
    pq = np.array(terms)
    coef = coef / (scale ** pq.sum(axis=1))[:, None]  # back to monomials of u, v in px
    cd = np.array([[coef[0, 0], coef[1, 0]], [coef[0, 1], coef[1, 1]]])  # terms[0] = (1, 0), terms[1] = (0, 1)
    cdi = np.linalg.inv(cd)
    A = np.zeros((order + 1, order + 1))
    B = np.zeros((order + 1, order + 1))
    for k, (p, q) in enumerate(terms):
        if p + q >= 2:
            a, b = cdi @ coef[k]
            A[p, q], B[p, q] = a, b
    # inverse: (U, V) = CD^-1 (xi, eta); pixel offsets u - U, v - V as polynomials of U, V
    UV = np.column_stack([xi, eta]) @ cdi.T
    Mi, terms_i = _monomials(UV[:, 0] / scale, UV[:, 1] / scale, order, 1)
    ci, *_ = np.linalg.lstsq(Mi, np.column_stack([u - UV[:, 0], v - UV[:, 1]]), rcond=None)
    ci = ci / (scale ** np.array(terms_i).sum(axis=1))[:, None]
    AP = np.zeros((order + 1, order + 1))
    BP = np.zeros((order + 1, order + 1))
    for k, (p, q) in enumerate(terms_i):
        AP[p, q], BP[p, q] = ci[k]
    # coefficients of least-squares noise (below 1e-10 px anywhere on the frame) are zero
    r_max = float(np.max(np.abs(np.column_stack([u, v]))))
    pp, qq = np.indices(A.shape)
    tiny = 1e-10 / np.maximum(r_max, 1.0) ** (pp + qq)
    for C in (A, B, AP, BP):
        C[np.abs(C) < tiny] = 0.0
    # worst errors of the forward and inverse fits on the grid, px
    fwd = np.column_stack([u, v]) + np.column_stack([_poly(A, u, v), _poly(B, u, v)])
    err_f = np.max(np.hypot(*(fwd - UV).T))
    back = UV + np.column_stack([_poly(AP, UV[:, 0], UV[:, 1]), _poly(BP, UV[:, 0], UV[:, 1])])
    err_i = np.max(np.hypot(back[:, 0] - u, back[:, 1] - v))
    return (cx, cy), (ra0 * DEG_PER_RAD, dec0 * DEG_PER_RAD), cd, A, B, AP, BP, max(err_f, err_i)


def _poly(C, u, v):
    n = C.shape[0]
    out = np.zeros_like(u)
    for p in range(n):
        for q in range(n - p):
            if C[p, q]:
                out = out + C[p, q] * u**p * v**q
    return out


def _astropy_wcs():
    try:
        from astropy import wcs
    except ImportError as exc:  # pragma: no cover - astropy is in the test extra
        raise SolveError("a WCS needs astropy: pip install 'startrack[fits]'") from exc
    return wcs


def to_wcs(result, *, sip_order: int = DEFAULT_SIP_ORDER):
    """The solution as an ``astropy.wcs.WCS``: TAN about the principal point with SIP distortion.

    Parameters
    ----------
    result : SolveResult
        A solved frame.
    sip_order : int, optional
        Order of the SIP polynomials A, B (forward) and AP, BP (inverse), 2-9; default 5.

    Returns
    -------
    astropy.wcs.WCS
        ``all_pix2world(x, y, 0)`` gives (RA, Dec) in degrees, astrometric
        ICRS at the frame epoch, for our pixel positions (origin 0), as
        :func:`pixel_to_radec` (to the fit's accuracy, about 1e-5 px for an
        11 deg frame; ``wcs.sip_fit_error_px`` holds it);
        ``all_world2pix(ra, dec, 0)`` the inverse.

    Raises
    ------
    SolveError
        `result` is not solved, or astropy is not installed.
    ParameterError
        `sip_order` is not an integer in 2-9.
    """
    check_solved(result)
    if isinstance(sip_order, bool) or int(sip_order) != sip_order or not 2 <= sip_order <= 9:
        raise ParameterError(f"`sip_order` must be an integer in 2-9, got {sip_order!r}")
    sip_order = int(sip_order)
    awcs = _astropy_wcs()
    (cx, cy), (ra0, dec0), cd, A, B, AP, BP, err = _fit_sip(result, sip_order)
    w = awcs.WCS(naxis=2)
    w.wcs.ctype = ["RA---TAN-SIP", "DEC--TAN-SIP"]
    w.wcs.crpix = [cx + 1.0, cy + 1.0]  # FITS pixels are 1-based
    w.wcs.crval = [ra0, dec0]
    w.wcs.cd = cd
    w.wcs.cunit = ["deg", "deg"]
    w.wcs.radesys = "ICRS"
    epoch = float(getattr(result, "epoch", 2000.0))
    w.wcs.mjdobs = 51544.5 + (epoch - 2000.0) * 365.25
    w.wcs.dateobs = _isot_from_mjd(w.wcs.mjdobs)
    w.sip = awcs.Sip(A, B, AP, BP, [cx + 1.0, cy + 1.0])
    h, wd = result.shape
    w.pixel_shape = (int(wd), int(h))
    w.wcs.set()
    w.sip_fit_error_px = float(err)
    return w


def _isot_from_mjd(mjd: float) -> str:
    """ISO date-time (UTC taken equal to TT) of a modified Julian date, for DATE-OBS."""
    t = datetime.datetime(1858, 11, 17) + datetime.timedelta(days=float(mjd))
    return t.strftime("%Y-%m-%dT%H:%M:%S")


def wcs_header(result, *, sip_order: int = DEFAULT_SIP_ORDER):
    """The FITS header (``astropy.io.fits.Header``) of :func:`to_wcs`, with the solution's summary keywords."""
    w = to_wcs(result, sip_order=sip_order)
    hdr = w.to_header(relax=True)
    h, w_px = result.shape
    hdr["IMAGEW"] = (int(w_px), "[px] frame width")
    hdr["IMAGEH"] = (int(h), "[px] frame height")
    hdr["WCSFITPX"] = (round(w.sip_fit_error_px, 9), "[px] worst SIP fit error over the frame")
    hdr["SOLVRA"] = (float(result.ra_deg), "[deg] boresight RA of the attitude")
    hdr["SOLVDEC"] = (float(result.dec_deg), "[deg] boresight Dec of the attitude")
    hdr["SOLVROLL"] = (float(result.roll_deg), "[deg] roll (tetra3 convention)")
    hdr["SOLVRMS"] = (float(result.rms_arcsec), "[arcsec] RMS residual of the fitted stars")
    hdr["SOLVNFIT"] = (int(result.n_fit), "stars in the attitude fit")
    hdr["SOLVK1"] = (float(result.k1), "radial distortion k1 (OpenCV) of the fit")
    hdr["SOLVFPX"] = (float(result.focal_length_px), "[px] focal length of the fit")
    hdr["EPOCHYR"] = (float(result.epoch), "[yr] epoch of the catalogue positions")
    vel = _velocity(result)
    hdr["ABERRCOR"] = (vel is not None, "stellar aberration corrected in the solve")
    if vel is not None:
        for k, c in zip(("ABERVX", "ABERVY", "ABERVZ"), vel):
            hdr[k] = (float(c), "[km/s] observer barycentric velocity, ICRS")
    return hdr


def wcs_fits_bytes(result, frame=None, *, sip_order: int = DEFAULT_SIP_ORDER) -> bytes:
    """A FITS file (bytes) with the WCS header of a solved frame: header only, or with `frame` as its data.

    Parameters
    ----------
    result : SolveResult
        A solved frame.
    frame : ndarray (H, W), optional
        The frame's pixels (its shape must be the solution's).

    Raises
    ------
    SolveError
        `result` is not solved (nothing is written by callers).
    ShapeError
        `frame` is not 2-D of the solution's shape.
    """
    check_solved(result)
    if frame is not None:
        frame = np.asarray(frame)
        if frame.ndim != 2 or tuple(frame.shape) != tuple(result.shape):
            raise ShapeError(f"`frame` must have the solution's shape {tuple(result.shape)}, got {frame.shape}")
        if frame.dtype.kind not in "iuf":
            raise ParameterError(f"`frame` must hold real numbers, got dtype {frame.dtype}")
    from astropy.io import fits

    hdu = fits.PrimaryHDU(data=frame, header=wcs_header(result, sip_order=sip_order))
    bio = _io.BytesIO()
    hdu.writeto(bio)
    return bio.getvalue()
