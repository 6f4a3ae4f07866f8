"""Single-frame cosmic-ray rejection: pixels sharper than any star the optics can make.

A cosmic-ray hit deposits charge in one pixel or along a thin track; a star
is the PSF integrated over pixels, so its light always spills into the
neighbours of its brightest pixel. For a pixel-integrated Gaussian of radius
sigma (paper Eq. 4) the two neighbours of any pixel along a row (or a column)
hold together at least ``q(sigma)`` times that pixel, where ``q`` is smallest
for a star centred on the pixel (:func:`neighbour_ratio`; 0.66 at 0.6 px, 0.27
at 0.4 px). The rows of a 2-D Gaussian are scaled copies of the 1-D profile,
so the bound holds on every row and column of the star.

:func:`sharpness_map` tests, on every significant pixel, the statistic

    t = (p - (a + b) / q) / sqrt(var_p + (var_a + var_b) / q^2)

along the row and along the column (p the pixel above background, a and b
its neighbours, variances from the background noise and the shot noise of
the signal), and along both diagonals with the weaker diagonal bound
(:func:`diagonal_ratio`, for tracks that run along the other diagonal), and
calls the pixel a hit where t exceeds ``k`` along any of them: a star gives
t <= 0 up to noise, a hit t of its charge over the noise.
Hits are grown into their significant 8-neighbours (the faint ends and
clipped corners of a track). :func:`lacosmic_map` runs L.A.Cosmic (van Dokkum
2001) through the optional ``astroscrappy`` package instead; it is slower and
on undersampled stars needs a high object limit (``docs/robustness.md``).

Units: frames in ADU, ``gain_e_per_adu`` e- per ADU, noise in ADU, sigma in
px. Coordinates (x, y) = (column, row).
"""

from __future__ import annotations

__all__ = [
    "COSMIC_METHODS",
    "DEFAULT_SIGMA_FLOOR_PX",
    "SHARPNESS_MARGIN",
    "GROW_PASSES",
    "CosmicRays",
    "neighbour_ratio",
    "diagonal_ratio",
    "sharpness_map",
    "lacosmic_map",
    "find_cosmic_rays",
    "fill_from_neighbours",
]

import functools
import importlib
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from startrack.errors import ParameterError, ShapeError

#: the cosmic-ray rejection methods
COSMIC_METHODS = ("sharpness", "lacosmic")
#: PSF radius assumed when the frame's is unknown, px: sharper than the PSF of any defocused star tracker
DEFAULT_SIGMA_FLOOR_PX = 0.4
#: the bound uses this fraction of the PSF radius, a margin for a PSF sharper than its Gaussian sigma
#: (an Airy core) or varying over the field
SHARPNESS_MARGIN = 0.8
#: growth passes of :func:`sharpness_map` (new sharp pixels next to a hit)
GROW_PASSES = 4
#: 8-neighbourhood offsets (dy, dx)
_NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]


@dataclass(frozen=True)
class CosmicRays:
    """The pixels of a frame rejected as cosmic-ray hits.

    Attributes
    ----------
    mask : ndarray (H, W) bool
        True on rejected pixels.
    method : str
        ``"sharpness"`` or ``"lacosmic"``.
    info : dict
        ``n_pixels``, ``n_hits`` (8-connected groups), and the settings used.
    """

    mask: np.ndarray
    method: str
    info: dict = field(default_factory=dict)


def _erf(x):
    return np.vectorize(math.erf, otypes=[float])(x)


def neighbour_ratio(sigma_px: float, n_phases: int = 201) -> float:
    """Smallest ``(a + b) / p`` of a 1-D pixel-integrated Gaussian: p a pixel, a and b its two neighbours.

    Parameters
    ----------
    sigma_px : float
        Gaussian radius, px (> 0).
    n_phases : int
        Star positions sampled over a pixel (the minimum is at the centre
        for a log-concave profile; the sampling checks it).

    Returns
    -------
    float
        q(sigma); 2 g1 / g0 with g0, g1 the light of the centre pixel and of
        one neighbour for a star on a pixel centre.
    """
    if not (isinstance(sigma_px, (int, float, np.floating, np.integer)) and np.isfinite(sigma_px) and sigma_px > 0):
        raise ParameterError(f"`sigma_px` must be a finite number > 0 (px), got {sigma_px!r}")
    u = np.linspace(-0.5, 0.5, n_phases)
    s = math.sqrt(2.0) * float(sigma_px)

    def pix(c):  # light of the pixel centred at c for a unit star at 0
        return 0.5 * (_erf((c + 0.5) / s) - _erf((c - 0.5) / s))

    # pixel 0 (the star's own), and pixels at distance 1 and 2 (the wings, for completeness)
    ratios = []
    for i in (0, 1, 2):
        c = i - u
        p = pix(c)
        ok = p > 1e-300
        ratios.append(np.min((pix(c - 1) + pix(c + 1))[ok] / p[ok]))
    return float(min(ratios))


@functools.lru_cache(maxsize=64)
def diagonal_ratio(sigma_px: float, n_phases: int = 41) -> float:
    """Smallest ``(a + b) / p`` of a 2-D pixel-integrated Gaussian along a pixel diagonal.

    p a pixel, a and b its neighbours at (-1, -1) and (+1, +1) (or, by the
    mirror symmetry covered here, (-1, +1) and (+1, -1)), minimised over star
    positions within a pixel (an `n_phases` x `n_phases` grid) and over the
    pixels up to 2 px from the star. About ``q(sigma)^2 / 2`` (the centred
    star), a weaker bound than along rows and columns, but the one that sees
    a track running along the other diagonal.

    Parameters
    ----------
    sigma_px : float
        Gaussian radius, px (> 0).
    n_phases : int
        Grid of star positions per axis.
    """
    neighbour_ratio(sigma_px)  # the same check of sigma_px
    u = np.linspace(-0.5, 0.5, n_phases)
    s = math.sqrt(2.0) * float(sigma_px)

    def pix(c):
        return 0.5 * (_erf((c + 0.5) / s) - _erf((c - 0.5) / s))

    best = np.inf
    for i in (0, 1, 2):
        gx = {d: pix(i + d - u)[:, None] for d in (-1, 0, 1)}
        for j in (-2, -1, 0, 1, 2):
            gy = {d: pix(j + d - u)[None, :] for d in (-1, 0, 1)}
            p = gx[0] * gy[0]
            ok = p > 1e-300
            r = (gx[-1] * gy[-1] + gx[1] * gy[1])[ok] / p[ok]
            best = min(best, float(r.min()))
    return best


def _check_frame(frame):
    arr = np.asarray(frame)
    if arr.ndim != 2:
        raise ShapeError(f"`frame` must be 2-D (H, W), got shape {arr.shape}")
    if arr.dtype.kind not in "iuf":
        raise ParameterError(f"`frame` must hold real numbers, got dtype {arr.dtype}")
    return arr


def _positive(name, value):
    try:
        v = float(value)
        ok = not isinstance(value, (bool, str)) and math.isfinite(v) and v > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError(f"`{name}` must be a finite number > 0, got {value!r}")
    return v


def _t_stat(d, noise2, ys, xs, q, qd):
    """Largest sharpness statistic at pixels (ys, xs) along a row, a column and both diagonals.

    `q` is the bound along rows and columns, `qd` along diagonals; NaN
    neighbours never fire. The variance of a pixel is `noise2` plus its
    signal (shot noise), e-^2.
    """
    h, w = d.shape
    best = np.full(ys.shape, -np.inf)
    p = d[ys, xs].astype(np.float64)
    vp = noise2 + np.maximum(p, 0)
    for dy, dx, bound in ((0, 1, q), (1, 0, q), (1, 1, qd), (1, -1, qd)):
        y0, x0, y1, x1 = ys - dy, xs - dx, ys + dy, xs + dx
        ok = (np.minimum(y0, y1) >= 0) & (np.minimum(x0, x1) >= 0) & (np.maximum(y0, y1) < h) & (np.maximum(x0, x1) < w)
        y0c, x0c = np.clip(y0, 0, h - 1), np.clip(x0, 0, w - 1)
        y1c, x1c = np.clip(y1, 0, h - 1), np.clip(x1, 0, w - 1)
        a, b = d[y0c, x0c].astype(np.float64), d[y1c, x1c].astype(np.float64)
        s = p - (a + b) / bound
        with np.errstate(invalid="ignore"):
            sd = np.sqrt(vp + (2 * noise2 + np.maximum(a, 0) + np.maximum(b, 0)) / bound**2)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(ok, s / sd, -np.inf)
        t = np.where(np.isnan(t), -np.inf, t)
        best = np.maximum(best, t)
    return best


def sharpness_map(frame, background, noise_adu: float, *, gain_e_per_adu: float = 1.0, sigma_psf=None,
                  k: float = 5.0, grow_k: float = 2.5, margin: float = SHARPNESS_MARGIN, mask=None) -> CosmicRays:
    """Cosmic-ray hits as pixels sharper than any star of PSF radius ``margin x sigma_psf``.

    Parameters
    ----------
    frame : ndarray (H, W)
        Frame, ADU (dark-subtracted and flat-fielded if it is calibrated).
    background : float or ndarray (H, W)
        Background level, ADU.
    noise_adu : float
        Background noise (read noise and sky together), ADU RMS.
    gain_e_per_adu : float
        Electrons per ADU, for the shot noise of the signal.
    sigma_psf : float, (float, float) or None
        The frame's PSF radius, px (the smaller of a pair); None: the floor
        :data:`DEFAULT_SIGMA_FLOOR_PX`.
    k : float
        Limit of the statistic for a hit, sigmas (default 5: about 3e-7 of
        the pixels of a star of exactly the bound's radius, fewer for any
        wider one).
    grow_k : float
        Growth limit, sigmas (default 2.5). The 8-neighbours of sharp
        pixels above it join the hit (the corners a track clips); up to
        :data:`GROW_PASSES` times, neighbours of the hit whose statistic
        exceeds it along an axis free of hit pixels become sharp pixels
        too. Only the 8-neighbours of sharp pixels join on significance
        alone, so a star touched by a hit loses at most those (and is
        flagged). A star touched by a hit loses those pixels
        too (and is flagged).
    margin : float
        Fraction of `sigma_psf` used for the bound (default 0.8).
    mask : ndarray (H, W) bool, optional
        Pixels to ignore (never hits, never used as a neighbour).

    Returns
    -------
    CosmicRays
    """
    arr = _check_frame(frame)
    noise_adu = _positive("noise_adu", noise_adu)
    gain = _positive("gain_e_per_adu", gain_e_per_adu)
    k = _positive("k", k)
    grow_k = _positive("grow_k", grow_k)
    margin = _positive("margin", margin)
    if sigma_psf is None:
        sig = DEFAULT_SIGMA_FLOOR_PX
    else:
        sig = float(np.min(np.atleast_1d(np.asarray(sigma_psf, dtype=float)))) * margin
    sig = max(sig, 0.05)
    q, qd = neighbour_ratio(sig), diagonal_ratio(round(sig, 4))
    d = arr.astype(np.float32)
    d -= np.asarray(background, np.float32)
    if gain != 1.0:
        d *= np.float32(gain)
    noise_e = noise_adu * gain
    noise2 = noise_e**2
    if mask is not None:
        mask = np.asarray(mask, bool)
        if mask.shape != arr.shape:
            raise ShapeError(f"`mask` must have the frame's shape {arr.shape}, got {mask.shape}")
        d[mask] = np.nan
    with np.errstate(invalid="ignore"):
        ys, xs = _where(d > k * noise_e)
    hit = np.zeros(arr.shape, bool)
    t = _t_stat(d, noise2, ys, xs, q, qd)
    cy, cx = ys[t > k], xs[t > k]  # the sharp cores
    hit[cy, cx] = True
    sig_limit = grow_k * noise_e
    for step in range(GROW_PASSES + 1):  # grow into the faint ends, edges and clipped corners of tracks
        # every significant 8-neighbour of a sharp pixel joins (the corners a track clips; a star's pixels
        # beside a hit too, which the flag reports) ...
        ny, nx = _neighbours(cy, cx, hit)
        with np.errstate(invalid="ignore"):
            sig_ok = d[ny, nx] > sig_limit
        hit[ny[sig_ok], nx[sig_ok]] = True
        if step == GROW_PASSES:
            break
        # ... then the neighbours of the hit that are sharp along an axis free of hit pixels become cores too
        d[hit] = np.nan  # d is this function's own array
        ny, nx = _neighbours(*_where(hit), hit)
        with np.errstate(invalid="ignore"):
            ok = d[ny, nx] > sig_limit
        ny, nx = ny[ok], nx[ok]
        core = _t_stat(d, noise2, ny, nx, q, qd) > grow_k
        cy, cx = ny[core], nx[core]
        if cy.size == 0:
            break
        hit[cy, cx] = True
    if mask is not None:
        hit &= ~mask
    return CosmicRays(hit, "sharpness", {"n_pixels": int(hit.sum()), "n_hits": _n_groups(hit), "k": k,
                                         "grow_k": grow_k, "sigma_bound_px": sig, "neighbour_ratio": q,
                                         "diagonal_ratio": qd})


def _neighbours(ys, xs, exclude):
    """The distinct 8-neighbours (rows, columns) of pixels (ys, xs) inside the frame and not in `exclude`."""
    h, w = exclude.shape
    ny = (ys[None, :] + np.array([dy for dy, _ in _NEIGHBOURS])[:, None]).ravel()
    nx = (xs[None, :] + np.array([dx for _, dx in _NEIGHBOURS])[:, None]).ravel()
    ok = (ny >= 0) & (nx >= 0) & (ny < h) & (nx < w)
    idx = np.unique(ny[ok] * w + nx[ok])
    idx = idx[~exclude.ravel()[idx]]
    return idx // w, idx % w


def _where(cond):
    """Rows and columns of the True pixels of a 2-D bool map (flatnonzero: much faster than nonzero in 2-D)."""
    idx = np.flatnonzero(cond)
    return idx // cond.shape[1], idx % cond.shape[1]


def _n_groups(mask) -> int:
    if not mask.any():
        return 0
    n, _ = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    return int(n - 1)


def lacosmic_map(frame, noise_adu: float, *, gain_e_per_adu: float = 1.0, sigma_psf=None, sigclip: float = 5.0,
                 objlim: float = 5.0, niter: int = 2, mask=None, saturation=None) -> CosmicRays:
    """Cosmic-ray hits by L.A.Cosmic (Laplacian edge detection, van Dokkum 2001) through ``astroscrappy``.

    Needs the optional package ``astroscrappy`` (``pip install startrack[cosmics]``).
    The fine-structure image is the original's (median filters); a PSF
    convolution (astroscrappy's ``fsmode="convolve"``) lets no hit through
    on undersampled frames. `objlim` protects stars: on stars of 1 to 2 px
    FWHM it must stay high (``docs/robustness.md`` has the measurements).

    Parameters
    ----------
    frame : ndarray (H, W)
        Frame, ADU (background included).
    noise_adu : float
        Background noise, ADU RMS (read noise and sky together).
    gain_e_per_adu : float
    sigma_psf : float, (float, float) or None
        Accepted for a common signature with :func:`sharpness_map`; unused.
    sigclip, objlim, niter :
        astroscrappy's Laplacian limit (sigmas), contrast limit against the
        fine structure, and iterations.
    mask : ndarray (H, W) bool, optional
    saturation : float, optional
        Saturation level, ADU.

    Raises
    ------
    ParameterError
        ``astroscrappy`` is not installed.
    """
    try:  # an optional extra: imported only when asked for
        astroscrappy = importlib.import_module("astroscrappy")
    except ImportError:
        raise ParameterError("cosmic-ray method 'lacosmic' needs the optional package astroscrappy "
                             "(pip install astroscrappy); method 'sharpness' needs nothing") from None
    arr = _check_frame(frame)
    noise_adu = _positive("noise_adu", noise_adu)
    gain = _positive("gain_e_per_adu", gain_e_per_adu)
    inmask = None if mask is None else np.asarray(mask, bool)
    data = arr.astype(np.float32)
    if inmask is not None:
        data = np.where(inmask, np.float32(np.nanmedian(data[::7, ::7])), data)
    sat = float(saturation) if saturation is not None and np.isfinite(saturation) else float(np.finfo(np.float32).max)
    hit, _ = astroscrappy.detect_cosmics(
        data, inmask=inmask, sigclip=sigclip, objlim=objlim, niter=int(niter), gain=gain,
        readnoise=noise_adu * gain, satlevel=sat, sepmed=True, cleantype="meanmask", verbose=False)
    hit = np.asarray(hit, bool)
    if inmask is not None:
        hit &= ~inmask
    return CosmicRays(hit, "lacosmic", {"n_pixels": int(hit.sum()), "n_hits": _n_groups(hit), "sigclip": sigclip,
                                        "objlim": objlim, "niter": int(niter)})


def find_cosmic_rays(frame, background, noise_adu: float, *, method: str = "sharpness", **options) -> CosmicRays:
    """Cosmic-ray hits by `method`: :func:`sharpness_map` (default) or :func:`lacosmic_map`.

    `background` is used by the sharpness test only; `options` go to the
    method's function.
    """
    if not isinstance(method, str) or method not in COSMIC_METHODS:
        raise ParameterError(f"`method` must be one of {list(COSMIC_METHODS)}, got {method!r}")
    if method == "sharpness":
        return sharpness_map(frame, background, noise_adu, **options)
    options.pop("margin", None)
    return lacosmic_map(frame, noise_adu, **options)


def fill_from_neighbours(frame, mask, *, passes: int = 3):
    """A float copy of `frame` with masked pixels replaced by the mean of their unmasked 8-neighbours.

    Used for the maximum search only: a star whose brightest pixel is a
    known defect or a hit keeps a maximum next to it, a defect on the sky
    takes the sky's level. Pixels with no unmasked neighbour are filled in
    a later pass (up to `passes`); any left keep NaN.
    """
    out = np.array(frame, dtype=np.float32 if np.asarray(frame).dtype.itemsize <= 4 else np.float64)
    todo = np.asarray(mask, bool).copy()
    out[todo] = np.nan
    h, w = out.shape
    for _ in range(passes):
        ys, xs = _where(todo)
        if ys.size == 0:
            break
        acc = np.zeros(ys.size)
        cnt = np.zeros(ys.size)
        for dy, dx in _NEIGHBOURS:
            yy, xx = ys + dy, xs + dx
            ok = (yy >= 0) & (xx >= 0) & (yy < h) & (xx < w)
            v = np.where(ok, out[np.clip(yy, 0, h - 1), np.clip(xx, 0, w - 1)], np.nan)
            good = np.isfinite(v)
            acc += np.where(good, v, 0.0)
            cnt += good
        done = cnt > 0
        out[ys[done], xs[done]] = acc[done] / cnt[done]
        todo[ys[done], xs[done]] = False
    return out
