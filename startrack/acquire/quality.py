"""ROI quality flags: SATURATED, HOT_PIXEL, BLENDED, PSF_MISMATCH, LOW_SNR, and the default saturation of a dtype.

Close sources are found by three tests, each vectorised over the ROI batch.
BLENDED (a resolved second source): another ROI centre within the blend reach
(:func:`blend_reach`, :func:`neighbour_flags`), or a second significant local
maximum within the reach, found at the detection level before the search
merges close maxima (:func:`secondary_peak_flags`). PSF_MISMATCH (an
unresolved one): a single PSF that does not fit, with flux it would not put
there or the broadening and elongation of a close pair (:func:`psf_fit`,
:func:`shape_chi2`, :func:`psf_residual_flags`), with the known PSF radius
or, without one, the frame's own (:func:`frame_psf_sigma`). A PSF unlike the
model (real optics off axis) also sets PSF_MISMATCH, which is why it is kept
apart from BLENDED; ``startrack.flags.BLEND_SUSPECT`` is both.
``docs/blending.md`` has the measured separations at which they fire.
"""

from __future__ import annotations

__all__ = ["default_saturation", "saturation_flags", "hot_pixel_flags", "blend_flags", "blend_reach",
           "neighbour_flags", "secondary_peak_flags", "psf_fit", "shape_chi2", "psf_residual_flags", "low_snr_flags",
           "frame_psf_sigma", "REACH_SHIFT_PX", "REACH_SIGMA_PX", "MODEL_ERROR", "FALSE_RATE", "SHAPE_FALSE_RATE"]

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import chdtri

from startrack.flags import Flag
from startrack.psf import gaussian_profiles, pixel_integrated_gaussian


def default_saturation(dtype):
    """Saturation level of a frame of `dtype`: its maximum for integers, None (no flag) for floats."""
    dtype = np.dtype(dtype)
    if np.issubdtype(dtype, np.integer):
        return float(np.iinfo(dtype).max)
    return None


def saturation_flags(rois, saturation, outside=None):
    """SATURATED where any in-frame ROI pixel is at or above `saturation` (frame units; None: never)."""
    rois = np.asarray(rois)
    n = rois.shape[0]
    if saturation is None or n == 0:
        return np.zeros(n, dtype=np.int64)
    sat = rois >= saturation
    if outside is not None:
        sat &= ~outside
    return np.where(sat.reshape(n, -1).any(axis=1), int(Flag.SATURATED), 0).astype(np.int64)


def hot_pixel_flags(rois_e, fraction: float = 0.05):
    """HOT_PIXEL where the ROI centre is a lone spike.

    A maximum is called a hot pixel when every one of its 8 neighbours (above
    background) is below `fraction` times the centre value. A pixel-integrated
    Gaussian puts at least 13% of its centre pixel into its brightest
    neighbour for sigma_psf >= 0.4 px (23% at 0.5 px), so the default 0.05
    only flags PSFs narrower than about 0.33 px, or spikes. At SNR below
    about 10 noise can trip the test on a real star; the flag never removes
    a star.

    Parameters
    ----------
    rois_e : ndarray of shape (n, k, k)
        ROIs above background (masked pixels as NaN or 0), k >= 3.
    fraction : float
        See above.
    """
    r = np.asarray(rois_e, dtype=float)
    n, k = r.shape[0], r.shape[-1]
    if n == 0 or k < 3:
        return np.zeros(n, dtype=np.int64)
    c = k // 2
    centre = r[:, c, c]
    nb = r[:, c - 1 : c + 2, c - 1 : c + 2].reshape(n, 9).copy()
    nb[:, 4] = -np.inf
    nb = np.where(np.isnan(nb), -np.inf, nb)
    with np.errstate(invalid="ignore"):
        hot = (centre > 0) & (nb.max(axis=1) < fraction * centre)
    return np.where(hot, int(Flag.HOT_PIXEL), 0).astype(np.int64)


def blend_flags(x, y, size: int):
    """BLENDED for centres with another centre inside their ``size x size`` ROI (Chebyshev <= k // 2).

    The ROI-sized case of :func:`neighbour_flags`.
    """
    return neighbour_flags(x, y, size // 2 if size >= 3 else 0)


# -- blends: a second source in or near the ROI ---------------------------------------------------
#: largest CoG shift, px, that a neighbour's light outside the reach may cause (see :func:`blend_reach`)
REACH_SHIFT_PX = 0.05
#: PSF radius, px, assumed by :func:`blend_reach` when none is known
REACH_SIGMA_PX = 1.0
#: smallest fractional model error per pixel of :func:`psf_residual_flags`
MODEL_ERROR = 0.02
#: false-alarm probability of the chi-square test of :func:`psf_residual_flags` on an isolated star of the model PSF
FALSE_RATE = 1e-3
#: false-alarm probability of the shape test of :func:`psf_residual_flags` (more sensitive: a 1 px pair is
#: nearly a single broadened star, and an unflagged one is 0.5 px off)
SHAPE_FALSE_RATE = 1e-2


def _largest_sigma(sigma_psf):
    if sigma_psf is None:
        return REACH_SIGMA_PX
    return float(np.max(np.atleast_1d(np.asarray(sigma_psf, dtype=float))))


def blend_reach(roi: int, sigma_psf=None, *, shift_px: float = REACH_SHIFT_PX) -> int:
    """How far from an ROI centre another source still spoils the ROI: Chebyshev distance, px.

    A source whose centre pixel is more than ``roi // 2`` away from the ROI
    centre lies outside the ROI but still puts its wing on the ROI's outer
    pixels. The reach is ``roi // 2 + r`` with r the smallest integer >= 1
    for which an equal star r px beyond the ROI edge shifts a centre of
    gravity by at most `shift_px`: ``(roi // 2) f(r) / F <= shift_px``, with
    f(r) the fraction of a pixel-integrated Gaussian of the largest
    sigma_psf in the pixel r px from its centre (one axis) and F the fraction
    of a centred star inside the ROI (one axis).

    Parameters
    ----------
    roi : int
        ROI side k, odd >= 3.
    sigma_psf : float, (float, float) or None
        PSF radius, px; the larger of a pair; None: :data:`REACH_SIGMA_PX`.
    shift_px : float
        Tolerated shift, px (default :data:`REACH_SHIFT_PX`).

    Returns
    -------
    int
        The reach, px (>= roi // 2 + 1).

    Examples
    --------
    >>> blend_reach(3, 0.85), blend_reach(7, 0.85), blend_reach(7, 0.6)
    (3, 6, 5)
    """
    h = int(roi) // 2
    s = _largest_sigma(sigma_psf)
    inside = float(gaussian_profiles(np.zeros(1), int(roi), s, deriv=False).sum())
    wing = pixel_integrated_gaussian(np.arange(1.0, 51.0), np.zeros(50), s)
    far = np.nonzero(max(h, 1) * wing <= shift_px * inside)[0]
    return h + (int(far[0]) + 1 if len(far) else 50)


def neighbour_flags(x, y, reach: int):
    """BLENDED for centres with another centre within Chebyshev distance `reach` (px)."""
    x = np.asarray(x)
    y = np.asarray(y)
    out = np.zeros(len(x), dtype=np.int64)
    if len(x) < 2 or reach < 1:
        return out
    pairs = cKDTree(np.stack([x, y], axis=1)).query_pairs(int(reach), p=np.inf, output_type="ndarray")
    if len(pairs):
        out[np.unique(pairs.ravel())] = int(Flag.BLENDED)
    return out


def secondary_peak_flags(windows_e, usable, level_e: float, noise_e: float, *, prominence: float = 1.5):
    """BLENDED where a window around an ROI centre holds a second significant local maximum.

    The windows are ``(n, 2 r + 3, 2 r + 3)`` cut-outs (electrons above
    background) centred on the ROI centres, r the reach
    (:func:`blend_reach`). A second source is a pixel at Chebyshev distance
    1..r from the centre that is above `level_e` (the detection level, the
    one the maximum search uses, before its maxima are merged), at least as
    bright as its 8 neighbours, and rises above the faintest pixel on the
    straight line to the centre by more than `prominence` standard
    deviations of that difference (read and background noise `noise_e` per
    pixel plus shot noise). Plateaus (a saturated core, equal integer
    values) and noise in a bright star's wing therefore do not count.

    Parameters
    ----------
    windows_e : ndarray of shape (n, m, m), m odd >= 5
        Windows in electrons above background.
    usable : ndarray of bool of shape (n, m, m)
        Pixels inside the frame and not masked (the others can not be a
        second source; give them 0 in `windows_e`).
    level_e : float
        Detection level above background, e-.
    noise_e : float
        Background noise per pixel, e- RMS.
    prominence : float
        Required rise over the path's faintest pixel, in standard deviations.

    Returns
    -------
    ndarray of int64 of shape (n,)
        BLENDED bits.
    """
    w = np.asarray(windows_e, dtype=np.float64)
    n, m = w.shape[0], w.shape[-1]
    out = np.zeros(n, dtype=np.int64)
    if n == 0 or m < 5:
        return out
    c = m // 2
    inner = w[:, 1:-1, 1:-1]
    nb = np.max(np.stack([w[:, 1 + dj : m - 1 + dj, 1 + di : m - 1 + di]
                          for dj in (-1, 0, 1) for di in (-1, 0, 1) if dj or di]), axis=0)
    cand = usable[:, 1:-1, 1:-1] & (inner > level_e) & (inner >= nb)
    cand[:, c - 1, c - 1] = False  # the centre itself
    if not cand.any():
        return out
    s, j, i = np.nonzero(cand)
    j = j + 1
    i = i + 1
    # faintest pixel on the straight line from the candidate to the centre (end points included)
    t = np.linspace(0.0, 1.0, c + 1)
    pj = np.rint(j[:, None] + (c - j)[:, None] * t).astype(np.int64)
    pi = np.rint(i[:, None] + (c - i)[:, None] * t).astype(np.int64)
    path = w[s[:, None], pj, pi]
    low = path.min(axis=1)
    peak = w[s, j, i]
    var = 2.0 * float(noise_e) ** 2 + np.maximum(peak, 0.0) + np.maximum(low, 0.0)
    sig = (peak - low) > prominence * np.sqrt(var)
    if sig.any():
        out[np.unique(s[sig])] = int(Flag.BLENDED)
    return out


def _solve3(a, b):
    """Solve the (n, 3, 3) systems a x = b by cofactors; (x, ok), x = 0 where a is singular."""
    c00 = a[:, 1, 1] * a[:, 2, 2] - a[:, 1, 2] * a[:, 2, 1]
    c01 = a[:, 1, 2] * a[:, 2, 0] - a[:, 1, 0] * a[:, 2, 2]
    c02 = a[:, 1, 0] * a[:, 2, 1] - a[:, 1, 1] * a[:, 2, 0]
    det = a[:, 0, 0] * c00 + a[:, 0, 1] * c01 + a[:, 0, 2] * c02
    scale = np.abs(a).reshape(len(a), -1).max(axis=1) ** 3
    ok = np.isfinite(det) & (np.abs(det) > 1e-12 * scale)
    inv = np.empty_like(a)
    inv[:, 0, 0] = c00
    inv[:, 1, 0] = c01
    inv[:, 2, 0] = c02
    inv[:, 0, 1] = a[:, 0, 2] * a[:, 2, 1] - a[:, 0, 1] * a[:, 2, 2]
    inv[:, 1, 1] = a[:, 0, 0] * a[:, 2, 2] - a[:, 0, 2] * a[:, 2, 0]
    inv[:, 2, 1] = a[:, 0, 1] * a[:, 2, 0] - a[:, 0, 0] * a[:, 2, 1]
    inv[:, 0, 2] = a[:, 0, 1] * a[:, 1, 2] - a[:, 0, 2] * a[:, 1, 1]
    inv[:, 1, 2] = a[:, 0, 2] * a[:, 1, 0] - a[:, 0, 0] * a[:, 1, 2]
    inv[:, 2, 2] = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        x = (inv @ b[:, :, None])[:, :, 0] / det[:, None]
    return np.where(ok[:, None], x, 0.0), ok


def psf_fit(rois_e, kept, sigma_psf, noise_e: float, *, iterations: int = 3):
    """A single pixel-integrated Gaussian fitted to each ROI (flux and position free, radius fixed).

    Gauss-Newton on (flux, x0, y0), all ROIs at once, from the 3 x 3 centre
    of gravity; weights from the noise model ``noise_e**2 + model`` (read
    and background noise, shot noise).

    Parameters
    ----------
    rois_e : ndarray of shape (n, k, k)
        ROIs in electrons above background.
    kept : ndarray of bool of shape (n, k, k)
        The pixels that count.
    sigma_psf : float or (float, float)
        PSF radius, px (or a pair of arrays of shape (n,): one radius per
        ROI).
    noise_e : float
        Background noise per pixel, e- RMS.
    iterations : int
        Gauss-Newton steps (default 3).

    Returns
    -------
    model : ndarray of shape (n, k, k)
        The fitted star, e- per pixel.
    ok : ndarray of bool of shape (n,)
        The fit's normal equations could be solved at every step.
    """
    d = np.where(kept, np.asarray(rois_e, dtype=np.float64), 0.0)
    n, k = d.shape[0], d.shape[-1]
    sx, sy = (sigma_psf, sigma_psf) if np.ndim(sigma_psf) == 0 else tuple(sigma_psf)
    h = k // 2
    wk = kept.astype(np.float64)
    core = d[:, h - 1 : h + 2, h - 1 : h + 2]
    tot = core.sum(axis=(1, 2))
    arm = np.array([-1.0, 0.0, 1.0])
    with np.errstate(invalid="ignore", divide="ignore"):
        x0 = np.where(tot > 0, (core.sum(axis=1) @ arm) / tot, 0.0)
        y0 = np.where(tot > 0, (core.sum(axis=2) @ arm) / tot, 0.0)
    x0 = np.clip(np.nan_to_num(x0), -0.5, 0.5)
    y0 = np.clip(np.nan_to_num(y0), -0.5, 0.5)
    amp = np.maximum(d.sum(axis=(1, 2)), 1e-9)
    var0 = float(noise_e) ** 2 + 1e-12
    ok = np.ones(n, bool)
    kk = k * k
    dflat = d.reshape(n, kk)
    wflat = wk.reshape(n, kk)
    for _ in range(iterations):
        fx, dfx = gaussian_profiles(x0, k, sx)
        fy, dfy = gaussian_profiles(y0, k, sy)
        g = (fy[:, :, None] * fx[:, None, :]).reshape(n, kk)
        m = amp[:, None] * g
        jac = np.stack([g, amp[:, None] * (fy[:, :, None] * dfx[:, None, :]).reshape(n, kk),
                        amp[:, None] * (dfy[:, :, None] * fx[:, None, :]).reshape(n, kk)], axis=1)  # (n, 3, k k)
        jw = jac * (wflat / (var0 + np.maximum(m, 0.0)))[:, None, :]
        step, good = _solve3(jw @ jac.transpose(0, 2, 1), (jw @ (dflat - m)[:, :, None])[:, :, 0])
        ok &= good
        amp = np.maximum(amp + step[:, 0], 1e-9)
        x0 = np.clip(x0 + step[:, 1], -h - 0.5, h + 0.5)
        y0 = np.clip(y0 + step[:, 2], -h - 0.5, h + 0.5)
    fx = gaussian_profiles(x0, k, sx, deriv=False)
    fy = gaussian_profiles(y0, k, sy, deriv=False)
    return amp[:, None, None] * fy[:, :, None] * fx[:, None, :], ok, np.stack([amp, x0, y0], axis=1)


def shape_chi2(rois_e, kept, sigma_psf, params, weights):
    """A change of PSF shape (width in x, in y, diagonal elongation) in each ROI, and its chi-square(3) statistic.

    The residual of the single-PSF fit `params` is projected onto the three
    second-moment templates (the derivatives of the pixel-integrated star
    with respect to sigma_x and sigma_y, and ``model (x - x0)(y - y0) /
    sigma**4`` for a diagonal stretch), made orthogonal to the fitted flux
    and position; the statistic ``t' F^-1 t = c' F c`` (c the shape change)
    follows chi-square with 3 degrees of freedom for a single star of the
    PSF, and grows with the broadening and elongation a second star close by
    produces.

    Parameters
    ----------
    rois_e : ndarray of shape (n, k, k)
        ROIs in electrons above background (0 where not kept).
    kept : ndarray of bool of shape (n, k, k)
    sigma_psf : float or (float, float)
        PSF radius, px.
    params : ndarray of shape (n, 3)
        Fitted (flux, x0, y0) from :func:`psf_fit`, e- and px.
    weights : ndarray of shape (n, k, k)
        Inverse variance per pixel (0 where not kept), 1/e-^2.

    Returns
    -------
    coef : ndarray of shape (n, 3)
        The least-squares shape change (d sigma_x px, d sigma_y px, diagonal
        stretch), NaN where the normal matrix is singular.
    fisher : ndarray of shape (n, 3, 3)
        Its inverse covariance; ``coef' fisher coef`` is the statistic.
    """
    d = np.where(kept, np.asarray(rois_e, dtype=np.float64), 0.0)
    n, k = d.shape[0], d.shape[-1]
    sx, sy = (sigma_psf, sigma_psf) if np.ndim(sigma_psf) == 0 else tuple(sigma_psf)
    amp, x0, y0 = params[:, 0], params[:, 1], params[:, 2]
    a3 = amp[:, None, None]
    fx, dfx = gaussian_profiles(x0, k, sx)
    fy, dfy = gaussian_profiles(y0, k, sy)
    hx, hy = 1e-3 * sx, 1e-3 * sy
    dsx = (gaussian_profiles(x0, k, sx + hx, deriv=False) - gaussian_profiles(x0, k, sx - hx, deriv=False)) / (2 * hx)
    dsy = (gaussian_profiles(y0, k, sy + hy, deriv=False) - gaussian_profiles(y0, k, sy - hy, deriv=False)) / (2 * hy)
    g = fy[:, :, None] * fx[:, None, :]
    r = d - a3 * g
    c = np.arange(k, dtype=np.float64) - k // 2
    ux = c[None, None, :] - x0[:, None, None]
    uy = c[None, :, None] - y0[:, None, None]
    jac = np.stack([g, a3 * fy[:, :, None] * dfx[:, None, :], a3 * dfy[:, :, None] * fx[:, None, :]], axis=1)
    tpl = np.stack([a3 * fy[:, :, None] * dsx[:, None, :], a3 * dsy[:, :, None] * fx[:, None, :],
                    a3 * g * ux * uy / (sx * sy) ** 2], axis=1)
    w = weights[:, None]
    jj = np.einsum("npjk,nqjk->npq", jac * w, jac)
    jt = np.einsum("npjk,nqjk->npq", jac * w, tpl)
    tt = np.einsum("npjk,nqjk->npq", tpl * w, tpl)
    t = np.einsum("npjk,njk->np", tpl * w, r)
    tj = np.einsum("npjk,njk->np", jac * w, r)
    out = np.full(n, np.nan)
    det = np.linalg.det(jj)
    good = np.isfinite(det) & (np.abs(det) > 0)
    if not good.any():
        return out
    sol = np.linalg.solve(jj[good], np.concatenate([jt[good], tj[good][:, :, None]], axis=2))
    f = tt[good] - np.einsum("npq,nqr->npr", np.transpose(jt[good], (0, 2, 1)), sol[:, :, :3])
    tp = t[good] - np.einsum("npq,nq->np", np.transpose(jt[good], (0, 2, 1)), sol[:, :, 3])
    detf = np.linalg.det(f)
    g2 = np.isfinite(detf) & (np.abs(detf) > 0)
    idx = np.nonzero(good)[0][g2]
    coef = np.full((n, 3), np.nan)
    fisher = np.full((n, 3, 3), np.nan)
    if len(idx):
        coef[idx] = np.linalg.solve(f[g2], tp[g2][:, :, None])[:, :, 0]
        fisher[idx] = f[g2]
    return coef, fisher


def _quadratic(coef, fisher):
    """c' F c per row (NaN propagates)."""
    return np.einsum("np,npq,nq->n", coef, fisher, coef)


def _one_sided_shape(coef, fisher):
    """The shape statistic c' F c with the negative part of the width change dropped (narrower is not a blend)."""
    width = 0.5 * (coef[:, 0] + coef[:, 1])
    return _quadratic(coef - np.minimum(width, 0.0)[:, None] * np.array([1.0, 1.0, 0.0]), fisher)


def _chi2(r2, var, m2, eps):
    """Chi-square of each ROI with fractional model error `eps` (scalar or (n,))."""
    e2 = np.asarray(eps, dtype=np.float64).reshape(-1, 1, 1) ** 2
    return (r2 / (var + e2 * m2)).sum(axis=(1, 2))


def psf_residual_flags(rois_e, kept, sigma_psf, noise_e: float, *, false_rate: float = FALSE_RATE,
                       shape_false_rate: float = SHAPE_FALSE_RATE, model_error: float = MODEL_ERROR, calibrate=None,
                       min_snr_calibration: float = 20.0, min_calibrators: int = 5, chi2_size=None):
    """PSF_MISMATCH where a single PSF of the known radius does not fit the ROI (:func:`psf_fit`).

    Two tests: the chi-square of the fit, with the per-pixel variance
    ``noise_e**2 + model + (eps model)**2``, against its quantile at
    `false_rate` for the degrees of freedom (kept pixels - 3), which marks
    flux that one star of radius `sigma_psf` would not put there (a second
    star inside the ROI, or the wing of one beside it); and the shape
    statistic of :func:`shape_chi2` against its chi-square(3) quantile at
    `shape_false_rate`, which marks the broadening and elongation of an
    unresolved pair. Both false-alarm rates are for an isolated star of
    exactly this PSF; the shape statistic is weighed by each star's own
    noise, so that its threshold follows the star's SNR. It is measured from
    the frame's reference shape (a real PSF that is a little wider or
    elongated shifts every star alike): first the calibrating ROIs' median
    elongation and the lower quartile of their width (blends only widen),
    then the median shape of the calibrating ROIs that pass the shape test
    against that (the blends among them removed; a low quantile alone would
    make a bright single star look wider than the reference by many of its
    own sigmas). A star narrower than the reference is not tested for width
    (one-sided). The fractional model error eps is calibrated on the frame,
    so that a real PSF that is not quite Gaussian does not flag every bright
    star: for each ROI of `calibrate` (meant to be the isolated stars) with
    SNR >= `min_snr_calibration`, the eps that brings the chi-square of its
    3 x 3 core down to its degrees of freedom; eps is twice the lowest decile
    of these, and at least `model_error`; with fewer than `min_calibrators`
    such ROIs, eps is `model_error`. Unresolved blends among the calibrating
    ROIs raise eps: a frame in which most of them are blends flags fewer of
    its blends. Nothing is flagged without `sigma_psf` (give the frame's,
    :func:`frame_psf_sigma`).

    Parameters
    ----------
    rois_e, kept, sigma_psf, noise_e :
        As for :func:`psf_fit`.
    false_rate : float
        False-alarm probability of the chi-square test for an isolated star
        of exactly this PSF (default :data:`FALSE_RATE`).
    shape_false_rate : float
        False-alarm probability of the shape test (default
        :data:`SHAPE_FALSE_RATE`).
    model_error : float
        Smallest fractional model error eps per pixel (default
        :data:`MODEL_ERROR`).
    calibrate : ndarray of bool of shape (n,), optional
        The ROIs that may calibrate eps (e.g. isolated ones with no other
        flag); default all.
    min_snr_calibration : float
        SNR (paper Eq. 29, over the 3 x 3 core) an ROI needs to calibrate.
    min_calibrators : int
        Fewest calibrating ROIs for a calibrated eps (default 5).
    chi2_size : int, optional
        The chi-square test uses the central ``chi2_size x chi2_size``
        pixels only (e.g. the ROI inside a larger fit window); the fit and
        the shape test (:func:`shape_chi2`) use all. Default: all.

    Returns
    -------
    flags : ndarray of int64 of shape (n,)
        PSF_MISMATCH bits.
    eps : float
        The model error used.
    """
    n = len(rois_e)
    if sigma_psf is None or n == 0:
        return np.zeros(n, dtype=np.int64), float(model_error)
    kept = np.asarray(kept, dtype=bool)
    d = np.where(kept, np.asarray(rois_e, dtype=np.float64), 0.0)
    m, ok, params = psf_fit(d, kept, sigma_psf, noise_e)
    wk = kept.astype(np.float64)
    r2 = wk * (d - m) ** 2
    var = float(noise_e) ** 2 + np.maximum(m, 0.0) + 1e-12
    m2 = m * m
    dof = kept.reshape(n, -1).sum(axis=1) - 3
    hc = d.shape[-1] // 2
    total = d[:, hc - 1 : hc + 2, hc - 1 : hc + 2].reshape(n, -1).sum(axis=1)
    n_core = kept[:, hc - 1 : hc + 2, hc - 1 : hc + 2].reshape(n, -1).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        snr = total / np.sqrt(n_core * float(noise_e) ** 2 + np.maximum(total, 0.0))
    use = ok & (dof >= 1) & (snr >= min_snr_calibration)
    if calibrate is not None:
        use &= np.asarray(calibrate, dtype=bool)
    eps = float(model_error)
    if use.sum() >= min_calibrators:
        # per ROI, the eps with chi2(eps) = dof (bisection in log eps; 0 when chi2(0) <= dof), on the
        # 3 x 3 core only, where the star dominates and faint neighbours add little
        h = d.shape[-1] // 2
        core = (slice(None), slice(h - 1, h + 2), slice(h - 1, h + 2))
        r2u, varu, m2u = r2[use][core], var[use][core], m2[use][core]
        dofu = kept[use][core].reshape(-1, 9).sum(axis=1) - 3
        lo = np.full(len(dofu), -4.0)
        hi = np.full(len(dofu), 1.0)
        for _ in range(14):
            mid = 0.5 * (lo + hi)
            big = _chi2(r2u, varu, m2u, 10.0**mid) > dofu
            lo = np.where(big, mid, lo)
            hi = np.where(big, hi, mid)
        e_i = np.where(_chi2(r2u, varu, m2u, 0.0) > dofu, 10.0**hi, 0.0)
        eps = max(eps, 2.0 * float(np.quantile(e_i, 0.1)))
    k = d.shape[-1]
    c = k // 2
    q = c if chi2_size is None else min(int(chi2_size) // 2, c)
    inner = (slice(None), slice(c - q, c + q + 1), slice(c - q, c + q + 1))
    chi2 = _chi2(r2[inner], var[inner], m2[inner], eps)
    dof_in = kept[inner].reshape(n, -1).sum(axis=1) - 3
    vals, inv = np.unique(np.maximum(dof_in, 1), return_inverse=True)
    lim = chdtri(vals, false_rate)[inv]
    coef, fisher = shape_chi2(d, kept, sigma_psf, params, kept / (var + eps**2 * m2))
    shape_lim = chdtri(3, shape_false_rate)
    good_c = use & np.all(np.isfinite(coef), axis=1)
    if good_c.sum() >= min_calibrators:  # the frame's PSF differs from the model the same way for every star
        cc = coef[good_c]
        w_ref = np.quantile(0.5 * (cc[:, 0] + cc[:, 1]), 0.25)  # blends only widen: a low quantile
        e1_ref = np.median(0.5 * (cc[:, 0] - cc[:, 1]))  # blends elongate in random directions: the median
        ref = np.array([w_ref + e1_ref, w_ref - e1_ref, np.median(cc[:, 2])])
        # the low quantile makes a single star look wider than the reference by a fraction of the
        # calibrators' spread, many of its own sigmas for a bright one: the final reference is the median
        # shape of the calibrators that pass the test against this first one (the blends among them removed)
        passing = _one_sided_shape(cc - ref, fisher[good_c]) <= shape_lim
        if passing.sum() >= min_calibrators:
            ref = np.median(cc[passing], axis=0)
        coef = coef - ref
    shape = _one_sided_shape(coef, fisher)
    with np.errstate(invalid="ignore"):
        bad = ok & (dof >= 1) & (((dof_in >= 1) & (chi2 > lim)) | ((dof >= 4) & (shape > shape_lim)))
    return np.where(bad, int(Flag.PSF_MISMATCH), 0).astype(np.int64), eps


def frame_psf_sigma(rois_e, kept, noise_e: float, calibrate=None, *, min_snr: float = 20.0, min_stars: int = 5,
                    max_stars: int = 32, grid=(0.35, 3.0, 12), quantile: float = 0.25):
    """The frame's typical PSF radius, px, from its bright isolated ROIs; None when too few.

    For the ROIs of `calibrate` with a 3 x 3 SNR (paper Eq. 29) of at least
    `min_snr` (at most `max_stars`, evenly spread over them: not the
    brightest, which are the merged pairs), a single pixel-integrated Gaussian
    (:func:`psf_fit`, radius fixed, flux and position free) is fitted for
    each radius of a geometric grid (`grid`: first, last, count, px); each
    ROI's chi-square curve is refined to its minimum by a parabola through
    the three grid points around it, and the frame's radius is the median of
    these per-ROI radii (robust to the few blends among them). It lets the
    shape test of :func:`psf_residual_flags` run on a frame whose
    ``sigma_psf`` is not given.

    Parameters
    ----------
    rois_e : ndarray of shape (n, k, k), k >= 5
        Windows in electrons above background (0 where not kept).
    kept : ndarray of bool of shape (n, k, k)
    noise_e : float
        Background noise per pixel, e- RMS.
    calibrate : ndarray of bool of shape (n,), optional
        The ROIs that may be used (e.g. isolated ones with no other flag).
    min_snr : float
        Smallest 3 x 3 SNR of a used ROI.
    min_stars : int
        Fewest used ROIs for an answer (else None).
    max_stars : int
        Most used ROIs (the brightest).
    grid : (float, float, int)
        The trial radii, px.

    Returns
    -------
    float or None
        The radius, px, or None.
    """
    d = np.where(kept, np.asarray(rois_e, dtype=np.float64), 0.0)
    n = len(d)
    if n == 0 or d.shape[-1] < 5:
        return None
    h = d.shape[-1] // 2
    core = d[:, h - 1 : h + 2, h - 1 : h + 2].reshape(n, -1).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        snr = core / np.sqrt(9.0 * float(noise_e) ** 2 + np.maximum(core, 0.0))
    use = np.isfinite(snr) & (snr >= min_snr) & np.asarray(kept).reshape(n, -1).all(axis=1)
    if calibrate is not None:
        use &= np.asarray(calibrate, dtype=bool)
    idx = np.nonzero(use)[0]
    if len(idx) < min_stars:
        return None
    idx = idx[:: -(-len(idx) // max_stars)]  # evenly spread, not the brightest (merged pairs are the brightest)
    du, ku = d[idx], np.asarray(kept, dtype=bool)[idx]
    sig = np.geomspace(float(grid[0]), float(grid[1]), int(grid[2]))
    # every (ROI, radius) at once: psf_fit takes one radius per row
    dt = np.tile(du, (len(sig), 1, 1))
    st = np.repeat(sig, len(idx))
    m = psf_fit(dt, np.tile(ku, (len(sig), 1, 1)), (st, st), noise_e, iterations=2)[0]
    chi = ((dt - m) ** 2 / (float(noise_e) ** 2 + np.maximum(m, 0.0))).sum(axis=(1, 2)).reshape(len(sig), -1).T
    j = np.clip(np.argmin(chi, axis=1), 1, len(sig) - 2)
    r = np.arange(len(idx))
    lx = np.log(sig)
    y0, y1, y2 = chi[r, j - 1], chi[r, j], chi[r, j + 1]
    den = y0 - 2.0 * y1 + y2
    step = lx[1] - lx[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        off = np.where(den > 0, 0.5 * (y0 - y2) / den, 0.0)
    best = np.exp(lx[j] + np.clip(off, -1.0, 1.0) * step)
    return float(np.quantile(best, quantile))


def low_snr_flags(snr, min_snr: float):
    """LOW_SNR where `snr` is below `min_snr` (a NaN SNR too, unless `min_snr` is 0: then nothing is flagged)."""
    snr = np.asarray(snr, dtype=np.float64)
    if not min_snr > 0:
        return np.zeros(snr.shape, dtype=np.int64)
    with np.errstate(invalid="ignore"):
        low = ~(snr >= min_snr)
    return np.where(low, int(Flag.LOW_SNR), 0).astype(np.int64)
