"""A fast moment-based centroid for streaked stars, and the ROI size a streak needs.

A star that moves by the streak vector d = (dx, dy) px during the exposure
leaves a streak whose light, to second order, has the covariance

    S = (|d|^2 / 12) e e^T + (sigma_psf^2 + 1/12) I

about its mid-exposure position (e = d / |d|; a uniform motion adds the
variance |d|^2 / 12 of a uniform distribution along the streak, the pixel
adds 1/12 per axis). The plain centre of gravity (paper Eq. 32) of such a
streak is unbiased in the middle of a large ROI but collects the read noise
of every ROI pixel, and a streak needs a large ROI. :class:`StreakCog`
works in two steps, each a few vectorised passes over the batch:

1. The streak's shape. With the streak vector and the PSF radius given, S
   is the expression above. Otherwise it is measured by adaptive second
   moments (as used for galaxy shapes by Bernstein & Jarvis 2002): the
   pixels are weighted by an elliptical Gaussian of covariance W = S centred
   on the current estimate, the weighted second moments M give
   S = (M^-1 - W^-1)^-1, and the centre moves by G (m - c) (m the weighted
   mean; G = 1 + a along the streak, a -> 1 the streak's share of the
   variance there, and 1 across it, where pixel sampling makes the plain
   step the one that never overshoots). S gives the streak's length
   sqrt(12 (l1 - l2)) and direction (l1 >= l2 its eigenvalues).
2. The centroid. The CoG of the pixels inside a capsule-shaped window
   around the streak: weight 1 within ``CORE_SIGMA`` widths of the streak's
   axis segment and a Gaussian taper beyond, re-centred a few times. Where
   the light is, the weight is flat, so the pixel-sampling bias is that of
   the plain CoG (a Gaussian weight as narrow as the spot would multiply
   it), while most of the read noise of the far ROI pixels is left out.

:func:`streak_roi_size` is the smallest odd ROI that holds a streak with a
margin, for callers that cut ROIs around streaked stars.
"""

from __future__ import annotations

__all__ = ["StreakCog", "streak_roi_size", "streak_moments", "matched_filter_peak", "STREAK_MARGIN_SIGMA"]

import numpy as np

from startrack._validate import check_count, check_positive, check_sigma_psf
from startrack.centroid._batch import EstimatorBase, pixel_coords, prepare, run_chunked
from startrack.centroid.centre_of_gravity import weighted_cog
from startrack.errors import ShapeError
from startrack.flags import Flag
from startrack.theory import check_smear_px, smeared_spot

#: margin beyond each end of the streak that :func:`streak_roi_size` leaves, in units of sigma_psf
STREAK_MARGIN_SIGMA = 3.0
#: flat core of the capsule window around the streak's axis, in units of the spot's width across it
CORE_SIGMA = 2.0
#: iterations of the capsule-window CoG (it moves little: its weight is flat where the light is)
WINDOW_ITER = 3
#: limits of the eigenvalues of the measured spot covariance, px^2 (keeps the adaptive weight sane on noise)
_VAR_MIN = 0.2


def streak_roi_size(smear_px, sigma_psf, *, n_sigma: float = STREAK_MARGIN_SIGMA, minimum: int = 3):
    """Smallest odd ROI size k that holds a streak and `n_sigma` PSF radii beyond each end.

    The ROI is centred on the pixel nearest to the mid-exposure position, so
    that position is within 1/2 px of its centre; the streak then reaches
    |dx| / 2 (|dy| / 2) px beyond it, and k = 2 ceil(max(|dx|, |dy|) / 2 +
    n_sigma sigma_psf) + 1 keeps `n_sigma` sigma_psf of margin on each side.

    Parameters
    ----------
    smear_px : array_like (2,) or (n, 2)
        Streak vectors (dx, dy), px.
    sigma_psf : float
        PSF radius, px.
    n_sigma : float
        Margin beyond the streak's ends, in PSF radii (default 3: 0.1 % of
        the light of each end falls outside).
    minimum : int
        Smallest size returned (odd).

    Returns
    -------
    int or ndarray of int (n,)
        One size for a single pair, one per streak otherwise.

    Examples
    --------
    >>> streak_roi_size((0.0, 0.0), 0.6), streak_roi_size((20.0, 5.0), 0.6), streak_roi_size((-30.0, 0.0), 1.0)
    (5, 25, 37)
    """
    single = np.ndim(smear_px) == 1
    d = check_smear_px("smear_px", smear_px)
    check_positive("sigma_psf", sigma_psf)
    check_positive("n_sigma", n_sigma)
    minimum = check_count("minimum", minimum)
    half = np.ceil(np.maximum(np.abs(d[:, 0]), np.abs(d[:, 1])) / 2.0 + float(n_sigma) * float(sigma_psf) - 1e-9)
    k = np.maximum(2 * half.astype(np.int64) + 1, minimum | 1)
    return int(k[0]) if single else k


def matched_filter_peak(data, smear, sigma, *, reach=None):
    """Integer offsets (x, y), px, where each ROI best matches its streak's template (the matched filter).

    The ROIs are correlated (by FFT, zero-padded) with the unit smeared spot
    of :func:`startrack.theory.smeared_spot` centred on the ROI centre, and
    the largest correlation within `reach` px of the centre (default
    max(2, k // 4)) is taken: the start a fit or a windowed centroid needs
    when the plain CoG of a long, faint streak is off by pixels.

    Parameters
    ----------
    data : ndarray (n, k, k)
        ROIs, e- (masked pixels 0).
    smear : array_like (1, 2) or (n, 2)
        Streak vectors (dx, dy), px.
    sigma : float or (float, float)
        PSF radius of the template, px.

    Returns
    -------
    x, y : ndarray (n,)
        Offsets of the peak from the ROI centre pixel, px (integers as floats).
    """
    n, k, _ = data.shape
    d = np.broadcast_to(np.asarray(smear, dtype=np.float64), (n, 2))
    uniq, inv = np.unique(d, axis=0, return_inverse=True)
    inv = np.asarray(inv).ravel()
    size = (2 * k, 2 * k)
    fd = np.fft.rfft2(data, s=size)
    reach = max(2, k // 4) if reach is None else int(reach)
    sh = np.arange(-reach, reach + 1)
    out_x = np.empty(n)
    out_y = np.empty(n)
    for j in range(uniq.shape[0]):  # one template per distinct streak (usually one for the whole batch)
        rows = np.flatnonzero(inv == j)
        t = smeared_spot([0.0], [0.0], uniq[j], k, sigma, deriv=False)[0]
        corr = np.fft.irfft2(fd[rows] * np.conj(np.fft.rfft2(t, s=size)), s=size)
        win = corr[:, sh[:, None] % size[0], sh[None, :] % size[1]].reshape(rows.size, -1)
        best = np.argmax(win, axis=1)
        out_y[rows] = sh[best // sh.size]
        out_x[rows] = sh[best % sh.size]
    return out_x, out_y


def _inv2(a, b, c):
    """Inverse of symmetric 2x2 matrices [[a, b], [b, c]] as (a, b, c)."""
    det = a * c - b * b
    return c / det, -b / det, a / det


def _clamp2(a, b, c, lo, hi):
    """Symmetric 2x2 matrices with their eigenvalues clipped to [lo, hi] (NaN stays NaN)."""
    tr = 0.5 * (a + c)
    r = np.sqrt(0.25 * (a - c) ** 2 + b * b)
    l1, l2 = tr + r, tr - r
    with np.errstate(invalid="ignore", divide="ignore"):
        # eigenvector of l1: (b, l1 - a) or (l1 - c, b), whichever is better conditioned
        vx = np.where(np.abs(a - c) + np.abs(b) > 0, np.where(a >= c, l1 - c, b), 1.0)
        vy = np.where(np.abs(a - c) + np.abs(b) > 0, np.where(a >= c, b, l1 - a), 0.0)
        nv = np.hypot(vx, vy)
        vx, vy = vx / nv, vy / nv
    l1 = np.clip(l1, lo, hi)
    l2 = np.clip(l2, lo, hi)
    # M = l1 v v^T + l2 (I - v v^T)
    return l2 + (l1 - l2) * vx * vx, (l1 - l2) * vx * vy, l2 + (l1 - l2) * vy * vy


def _streak_axis(a, b, c, vmin=None):
    """Unit vector (ex, ey) of the larger eigenvalue of S and the streak's share a of the variance along it.

    a = (l1 - v) / l1 with v the PSF-and-pixel variance (`vmin`, or the
    smaller eigenvalue l2 when not known): 0 for a round spot, -> 1 for a
    long streak. For a Gaussian light distribution the weighted mean then
    moves the share 1 / (1 + a) of the way to the centre along the streak.
    Across it, and along short streaks, pixel sampling makes the weighted
    mean move less than the continuous theory says, and a gain of 1 (the
    plain iteration) is the one that never overshoots.
    """
    tr = 0.5 * (a + c)
    r = np.sqrt(0.25 * (a - c) ** 2 + b * b)
    l1, l2 = tr + r, tr - r
    ang = 0.5 * np.arctan2(2.0 * b, a - c)
    v = l2 if vmin is None else np.minimum(vmin, l1)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.clip((l1 - v) / l1, 0.0, 1.0)
    return np.cos(ang), np.sin(ang), np.where(np.isfinite(share), share, 0.0)


def streak_moments(data, flags, *, smear=None, sigma=None, n_iter: int = 8):
    """Adaptive-moment centroid and streak of prepared ROIs (see the module docstring).

    Parameters
    ----------
    data : ndarray (n, k, k)
        ROIs from :func:`startrack.centroid._batch.prepare` (masked pixels 0), e-.
    flags : ndarray of int64 (n,)
        Flags so far; NONPOSITIVE_SUM is added where the weighted light is not positive.
    smear : ndarray (1, 2) or (n, 2), optional
        Known streak vectors (dx, dy), px.
    sigma : float or (float, float), optional
        Known PSF radius, px. With both `smear` and `sigma` the weight is fixed
        (S of the module docstring); otherwise S is measured per ROI.
    n_iter : int
        Iterations.

    Returns
    -------
    xy : ndarray (n, 2)
        Mid-exposure offsets, px (NaN where the light is not positive).
    smear_est : ndarray (n, 2)
        Streak vectors from the spot covariance (the given one when known),
        px, canonical sign (dx > 0, or dx == 0 and dy >= 0).
    flags : ndarray of int64 (n,)
    """
    n, k, _ = data.shape
    c = pixel_coords(k)
    D = data.astype(np.float64, copy=False)
    xy, flags = weighted_cog(D, flags)
    cx, cy = xy[:, 0].astype(np.float64), xy[:, 1].astype(np.float64)
    if smear is not None and n:  # a known streak: start from the matched-filter peak, not the noisy CoG
        fin = np.isfinite(cx) & np.isfinite(cy)
        mx, my = matched_filter_peak(D, smear, 1.0 if sigma is None else sigma)
        cx, cy = np.where(fin, mx, cx), np.where(fin, my, cy)
    var_hi = (k * k) / 4.0
    fixed = smear is not None and sigma is not None
    if sigma is not None:
        sx, sy = (sigma, sigma) if np.ndim(sigma) == 0 else sigma
        vx0, vy0 = sx * sx + 1.0 / 12.0, sy * sy + 1.0 / 12.0
    if smear is not None:
        d = np.broadcast_to(np.asarray(smear, dtype=np.float64), (n, 2))
        dxx, dxy, dyy = d[:, 0] ** 2 / 12.0, d[:, 0] * d[:, 1] / 12.0, d[:, 1] ** 2 / 12.0
    if fixed:
        Sa, Sb, Sc = dxx + vx0, dxy + np.zeros(n), dyy + vy0
    else:  # start: the unweighted moments of the positive part of each ROI
        P = np.maximum(D, 0.0)
        tot = P.sum(axis=(1, 2))
        with np.errstate(invalid="ignore", divide="ignore"):
            ux = c[None, None, :] - cx[:, None, None]
            uy = c[None, :, None] - cy[:, None, None]
            Sa = (P * ux * ux).sum(axis=(1, 2)) / tot
            Sb = (P * ux * uy).sum(axis=(1, 2)) / tot
            Sc = (P * uy * uy).sum(axis=(1, 2)) / tot
        if smear is not None:  # the streak is known: start from it (and a PSF of ~0.7 px)
            Sa, Sb, Sc = dxx + 0.5, np.array(dxy), dyy + 0.5
        elif sigma is not None:
            Sa, Sb, Sc = np.maximum(Sa, vx0), Sb, np.maximum(Sc, vy0)
        Sa, Sb, Sc = _clamp2(Sa, Sb, Sc, _VAR_MIN, var_hi)
    vmin = min(vx0, vy0) if sigma is not None else None
    ok = np.isfinite(cx) & np.isfinite(cy)
    X = c[None, None, :]
    Y = c[None, :, None]
    for _ in range(int(n_iter)):
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            ia, ib, ic = _inv2(Sa, Sb, Sc)  # the weight's covariance W = S: its inverse
            ux = X - cx[:, None, None]
            uy = Y - cy[:, None, None]
            q = ia[:, None, None] * ux * ux + 2 * ib[:, None, None] * ux * uy + ic[:, None, None] * uy * uy
            Iw = D * np.exp(-0.5 * q)
            s0 = Iw.sum(axis=(1, 2))
            mx = (Iw * ux).sum(axis=(1, 2)) / s0  # weighted mean, relative to the current estimate
            my = (Iw * uy).sum(axis=(1, 2)) / s0
            if not fixed:
                Ma = (Iw * ux * ux).sum(axis=(1, 2)) / s0 - mx * mx
                Mb = (Iw * ux * uy).sum(axis=(1, 2)) / s0 - mx * my
                Mc = (Iw * uy * uy).sum(axis=(1, 2)) / s0 - my * my
                ma, mb, mc = _inv2(*_clamp2(Ma, Mb, Mc, _VAR_MIN / 2.0, var_hi))
                Pa, Pb, Pc = _clamp2(ma - ia, mb - ib, mc - ic, 1.0 / var_hi, 1.0 / _VAR_MIN)  # S^-1 = M^-1 - W^-1
                Na, Nb, Nc = _inv2(Pa, Pb, Pc)
            # c <- c + G (m - c): G = 1 + a along the streak, 1 across it (see the module docstring)
            ex, ey, a = _streak_axis(Sa, Sb, Sc, vmin)
            along = (1.0 + a) * (mx * ex + my * ey)
            across = -mx * ey + my * ex
            step_x, step_y = along * ex - across * ey, along * ey + across * ex
        good = ok & (s0 > 0) & np.isfinite(step_x) & np.isfinite(step_y)
        lim = np.maximum(np.abs(step_x), np.abs(step_y))
        scale = np.where(lim > 1.0, 1.0 / np.where(lim > 1.0, lim, 1.0), 1.0)  # at most 1 px per step
        cx = np.where(good, np.clip(cx + scale * step_x, -k / 2, k / 2), np.nan)
        cy = np.where(good, np.clip(cy + scale * step_y, -k / 2, k / 2), np.nan)
        ok = good
        if not fixed:
            keep = np.isfinite(Na) & np.isfinite(Nb) & np.isfinite(Nc)
            Sa, Sb, Sc = np.where(keep, Na, Sa), np.where(keep, Nb, Sb), np.where(keep, Nc, Sc)
    # the streak's axis, half length and width from S, then the CoG inside a capsule-shaped window
    ex, ey, _ = _streak_axis(Sa, Sb, Sc)
    tr = 0.5 * (Sa + Sc)
    r = np.sqrt(0.25 * (Sa - Sc) ** 2 + Sb * Sb)
    if smear is not None:
        half = 0.5 * np.hypot(d[:, 0], d[:, 1])
        ex, ey = np.where(half > 0, d[:, 0] / np.where(half > 0, 2 * half, 1.0), ex), np.where(
            half > 0, d[:, 1] / np.where(half > 0, 2 * half, 1.0), ey)
    else:
        half = 0.5 * np.sqrt(12.0 * 2.0 * r)
    width = np.sqrt(np.maximum(np.broadcast_to(vmin if vmin is not None else tr - r, (n,)), _VAR_MIN))
    half = np.broadcast_to(half, (n,))
    r0 = CORE_SIGMA * width
    for _ in range(WINDOW_ITER):
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            ux = X - cx[:, None, None]
            uy = Y - cy[:, None, None]
            t = np.clip(ux * ex[:, None, None] + uy * ey[:, None, None], -half[:, None, None], half[:, None, None])
            dist = np.hypot(ux - t * ex[:, None, None], uy - t * ey[:, None, None])
            over = np.maximum(dist - r0[:, None, None], 0.0) / width[:, None, None]
            Iw = D * np.exp(-0.5 * over * over)
            s0 = Iw.sum(axis=(1, 2))
            mx = (Iw * ux).sum(axis=(1, 2)) / s0
            my = (Iw * uy).sum(axis=(1, 2)) / s0
        good = ok & (s0 > 0) & np.isfinite(mx) & np.isfinite(my)
        cx = np.where(good, np.clip(cx + mx, -k / 2, k / 2), np.nan)
        cy = np.where(good, np.clip(cy + my, -k / 2, k / 2), np.nan)
        ok = good
    nonpos = ~ok & ((flags & int(Flag.ALL_MASKED)) == 0) & ((flags & int(Flag.NONPOSITIVE_SUM)) == 0)
    flags[nonpos] |= int(Flag.NONPOSITIVE_SUM)
    xy = np.stack([cx, cy], axis=1)
    xy[~ok] = np.nan
    if smear is not None:
        sm = np.array(d, dtype=np.float64)
    else:  # length and direction from S: |d|^2 / 12 = l1 - l2
        r = np.sqrt(0.25 * (Sa - Sc) ** 2 + Sb * Sb)
        ex, ey, _ = _streak_axis(Sa, Sb, Sc)
        length = np.sqrt(12.0 * 2.0 * r)
        sm = np.stack([length * ex, length * ey], axis=1)
    flip = (sm[:, 0] < 0) | ((sm[:, 0] == 0) & (sm[:, 1] < 0))
    sm[flip] *= -1.0
    sm[~ok] = np.nan
    return xy, sm, flags


class StreakCog(EstimatorBase):
    """Moment-based centroid of a streaked star (the cheap path; see the module docstring).

    Parameters
    ----------
    smear_px : (float, float) or array_like (n, 2), optional
        The streak vector (dx, dy), px (the image motion during the
        exposure), for all ROIs or one per ROI; default: measured from each
        ROI's second moments.
    sigma_psf : float or (float, float), optional
        PSF radius, px; default: measured with the streak. Giving both
        `smear_px` and `sigma_psf` fixes the weight (fastest, most stable at
        low signal).
    n_iter : int
        Iterations (default 8; each is one pass over the ROI).

    Notes
    -----
    Returns the mid-exposure position (the streak's centre). A symmetric
    streak in the middle of its ROI gives its exact centre; the residual
    biases are those of a weighted CoG (pixel sampling, ROI truncation).
    Rows whose weighted light is not positive are NaN and flagged
    NONPOSITIVE_SUM. :meth:`fit` also returns the streak vector.

    Examples
    --------
    >>> from startrack.theory import smeared_spot
    >>> rois = 1e4 * smeared_spot([0.3], [-0.2], (8.0, 3.0), 21, 0.6, deriv=False)
    >>> StreakCog(smear_px=(8.0, 3.0), sigma_psf=0.6)(rois).round(3)
    array([[ 0.3, -0.2]])
    """

    name = "streak_cog"
    accepts_sigma_pair = True

    def __init__(self, *, smear_px=None, sigma_psf=None, n_iter=8):
        self.smear_px = None if smear_px is None else check_smear_px("smear_px", smear_px)
        self.sigma_psf = None if sigma_psf is None else check_sigma_psf("sigma_psf", sigma_psf)
        self.n_iter = check_count("n_iter", n_iter)
        shown = None if self.smear_px is None else (
            tuple(float(v) for v in self.smear_px[0]) if self.smear_px.shape[0] == 1 else f"<{len(self.smear_px)} x 2>")
        self._settings = {"smear_px": shown, "sigma_psf": self.sigma_psf, "n_iter": self.n_iter}

    def fit(self, rois, mask=None):
        """Dict with ``xy`` (n, 2) px, ``smear_px`` (n, 2) px (measured or the given one) and ``flags``."""
        smear = self.smear_px
        arr = np.asarray(rois)
        if smear is not None and smear.shape[0] > 1:
            n = arr.shape[0] if arr.ndim == 3 else -1
            if smear.shape[0] != n:
                raise ShapeError(f"`smear_px` has {smear.shape[0]} rows but `rois` holds {n} ROIs; give one streak "
                                 "vector (dx, dy) px per ROI, or one pair for all")
            data, good, flags = prepare(rois, mask)
            xy, sm, flags = streak_moments(data, flags, smear=smear, sigma=self.sigma_psf, n_iter=self.n_iter)
        else:
            def run(r, m):
                data, good, flags = prepare(r, m)
                return streak_moments(data, flags, smear=smear, sigma=self.sigma_psf, n_iter=self.n_iter)
            xy, sm, flags = run_chunked(run, rois, mask)
        dtype = np.float32 if np.asarray(rois).dtype == np.float32 else np.float64
        return {"xy": xy.astype(dtype, copy=False), "smear_px": sm, "flags": flags}

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``."""
        r = self.fit(rois, mask)
        return r["xy"], r["flags"]
