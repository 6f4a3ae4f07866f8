"""Streak-aware detection: a matched filter along the expected streak before the maximum search.

A star whose image moves by (dx, dy) px during the exposure spreads its
electrons over a streak of length ``L = hypot(dx, dy)``; its brightest pixel
holds only about ``1 / L`` of what a static spot's holds, so the static
maximum search (a pixel above background + k sigma) loses faint streaks. The
matched filter of white noise correlates the background-subtracted frame
with the expected streak profile T (the pixel-integrated PSF averaged along
the path, :func:`streak_stamp`), normalised to unit L2 norm:

    y(p) = sum_q K(q) r(p + q),   K = T / ||T||_2,

so that the filtered noise has the pixel noise sigma and a streak of Np
electrons centred on p reaches ``Np ||T||_2 / sigma``, the largest SNR any
linear detector achieves. The maximum of y lies at the mid-exposure
position (T is centred there). The detection threshold is set on the
measured noise of y (robust sigma of a subsample), so the filtered frame
keeps the static search's rule "k sigma above background".

With the rate unknown, a bank of kernels over a few lengths and directions
(:func:`streak_bank`) is applied and the largest SNR per pixel is searched;
the threshold is raised for the bank's trials (:func:`bank_threshold`: per
pixel, the chance that any of M filters exceeds the threshold is at most M
times the chance for one), so false detections per frame do not grow.

Coordinates are (x, y) = (column, row), 0-based, integer values at pixel
centres; frame values in frame units (ADU) unless a name says ``_e``.
"""

from __future__ import annotations

__all__ = [
    "Streaks",
    "DEFAULT_BANK_LENGTHS_PX",
    "DEFAULT_FILTER_SIGMA_PX",
    "BANK_END_OFFSET",
    "check_smear",
    "streak_stamp",
    "matched_kernel",
    "streak_bank",
    "bank_threshold",
    "filtered_noise",
    "find_streaks",
    "roi_matched_snr",
]

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_nonnegative, check_positive
from startrack.acquire.checks import check_frame
from startrack.acquire.peaks import find_maxima
from startrack.errors import ParameterError, ShapeError
from startrack.limits import check_memory
from startrack.psf import pixel_integrated_gaussian, smear_nodes

#: streak lengths of the default bank for an unknown rate, px: a factor 2 apart, so a streak between two
#: of them keeps at least about 2^(-1/4) = 84 % of its matched SNR (the static PSF kernel is added as length 0)
DEFAULT_BANK_LENGTHS_PX = (3.0, 6.0, 12.0, 24.0)
#: largest offset of a streak's ends from the nearest kernel of the bank, in units of the spot width
#: s = sqrt(sigma^2 + 1/12) (sets the number of directions per length; about 6 % of the SNR at worst)
BANK_END_OFFSET = 1.5
#: PSF radius the filter assumes when none is known, px (over sigma_psf 0.5-1.5 px the width mismatch costs
#: at most 10 % of the filtered SNR of a 10 px streak, 18 % of a static spot's)
DEFAULT_FILTER_SIGMA_PX = 1.0
#: light of the PSF left outside the kernel, per side: the kernel extends this many sigma beyond the path
_KERNEL_SIGMAS = 4.0
#: pixels the robust noise estimate of a filtered frame samples
_NOISE_SAMPLES = 65536


@dataclass(frozen=True)
class Streaks:
    """Detections of the streak search: integer mid-exposure pixels, filtered SNR and streak vectors.

    Attributes
    ----------
    x, y : ndarray of int64, shape (n,)
        Column and row of the maximum of the filtered frame (the pixel that
        holds the mid-exposure position).
    snr : ndarray of float64, shape (n,)
        Filtered SNR at the maximum: filtered value over the filtered noise.
    smear : ndarray of float64, shape (n, 2)
        Streak vector (dx, dy) of the kernel that found each detection, px
        (the image motion during the exposure; its sign is arbitrary, a
        streak looks the same both ways).
    threshold : float
        Detection threshold used on the SNR map (noise units; raised for
        the trials of a bank).
    n_filters : int
        Number of kernels searched.
    """

    x: np.ndarray
    y: np.ndarray
    snr: np.ndarray
    smear: np.ndarray
    threshold: float
    n_filters: int

    def __len__(self):
        return len(self.x)


def check_smear(smear_px, shape=None) -> tuple:
    """A streak vector (dx, dy) as a pair of finite floats, px; shorter than the frame when `shape` is given.

    Raises
    ------
    ParameterError
        Not a pair of real numbers, NaN or inf, or (with `shape`) a streak
        that does not fit on a frame of `shape` (H, W): ``|dx| >= W`` or
        ``|dy| >= H``.
    """
    try:
        arr = np.asarray(smear_px, dtype=float)
        ok = arr.shape == (2,) and not isinstance(smear_px, (str, bytes))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError(f"`smear_px` must be a pair (dx, dy) of numbers (px), got {smear_px!r}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"`smear_px` must be finite (no NaN or inf), got {smear_px!r}")
    dx, dy = float(arr[0]), float(arr[1])
    if shape is not None:
        h, w = int(shape[0]), int(shape[1])
        if abs(dx) >= w or abs(dy) >= h:
            raise ParameterError(
                f"`smear_px`={(dx, dy)} is a streak longer than the frame of shape (H, W) = {(h, w)}: "
                f"need |dx| < {w} and |dy| < {h} px (a lower rate or a shorter exposure)"
            )
    return dx, dy


def _sigma_pair(sigma_psf):
    if sigma_psf is None:
        return DEFAULT_FILTER_SIGMA_PX, DEFAULT_FILTER_SIGMA_PX
    if np.ndim(sigma_psf) == 1 and np.size(sigma_psf) == 2:
        sx, sy = (float(s) for s in sigma_psf)
    else:
        sx = sy = float(sigma_psf)
    for s in (sx, sy):
        if not (math.isfinite(s) and s > 0):
            raise ParameterError(f"`sigma_psf` must be a finite number > 0 (px) or a pair of them, got {sigma_psf!r}")
    return sx, sy


def streak_stamp(smear_px, sigma_psf=None, *, size=None) -> np.ndarray:
    """The expected image of a unit-flux streak centred on the stamp's centre pixel (mid-exposure there).

    The time average of the pixel-integrated Gaussian along the path
    (:func:`startrack.psf.smear_nodes` quadrature):
    ``T_ij = sum_k w_k f(x_i - u_k dx; sx) f(y_j - u_k dy; sy)`` (paper
    Eq. 4 per axis).

    Parameters
    ----------
    smear_px : (float, float)
        Streak vector (dx, dy), px; (0, 0) gives the static PSF.
    sigma_psf : float or (float, float), optional
        PSF radius (sigma_x, sigma_y), px; default
        :data:`DEFAULT_FILTER_SIGMA_PX`.
    size : int, optional
        Odd stamp side; default just large enough to hold the path plus 4
        sigma on each side.

    Returns
    -------
    ndarray of float64, shape (size, size)
        Fractions of the star's electrons per pixel (summing to about 1).
    """
    dx, dy = check_smear(smear_px)
    sx, sy = _sigma_pair(sigma_psf)
    if size is None:
        half = math.ceil(max(abs(dx) / 2 + _KERNEL_SIGMAS * sx, abs(dy) / 2 + _KERNEL_SIGMAS * sy))
        size = 2 * half + 1
    size = int(size)
    if size < 1 or size % 2 == 0:
        raise ParameterError(f"`size` must be an odd integer >= 1, got {size!r}")
    check_memory(f"a streak kernel of side {size}", 8 * size * size, hint="a shorter `smear_px`")
    u, w = smear_nodes(math.hypot(dx, dy))
    c = np.arange(size, dtype=float) - size // 2
    fx = pixel_integrated_gaussian(c[None, :], (u * dx)[:, None], sx)  # (m, size)
    fy = pixel_integrated_gaussian(c[None, :], (u * dy)[:, None], sy)
    return (fy * w[:, None]).T @ fx  # sum_k w_k fy[k, j] fx[k, i], one matrix product


def matched_kernel(smear_px, sigma_psf=None) -> np.ndarray:
    """The matched filter of white noise for a streak: :func:`streak_stamp` scaled to unit L2 norm (float32).

    Correlated with a background-subtracted frame (``cv2.filter2D``), it
    gives ``Np ||T||_2`` for a centred streak of Np electrons while the
    filtered white noise keeps the pixel noise sigma. Kernels are cached
    (a bank is rebuilt for every frame); the returned array is read-only.
    """
    dx, dy = check_smear(smear_px)
    sx, sy = _sigma_pair(sigma_psf)
    key = (dx, dy, sx, sy)
    kern = _KERNEL_CACHE.get(key)
    if kern is None:
        t = streak_stamp((dx, dy), (sx, sy))
        kern = (t / math.sqrt(float(np.sum(t * t)))).astype(np.float32)
        kern.flags.writeable = False
        if len(_KERNEL_CACHE) >= _KERNEL_CACHE_SIZE:
            _KERNEL_CACHE.pop(next(iter(_KERNEL_CACHE)))
        _KERNEL_CACHE[key] = kern
    return kern


_KERNEL_CACHE: dict = {}
_KERNEL_CACHE_SIZE = 512


def streak_bank(sigma_psf=None, lengths=DEFAULT_BANK_LENGTHS_PX, *, static: bool = True) -> np.ndarray:
    """Streak vectors of a bank of kernels for an unknown rate: a few lengths, directions in [0, 180) deg.

    A length L gets ``ceil(pi L / (4 b s))`` directions, s = sqrt(sigma^2 +
    1/12) the width of the pixel-integrated spot (the larger of a pair) and
    b = :data:`BANK_END_OFFSET`, so that a streak between two directions of
    the bank leaves the kernel by at most b s at its ends.

    Parameters
    ----------
    sigma_psf : float or (float, float), optional
        PSF radius, px (default :data:`DEFAULT_FILTER_SIGMA_PX`).
    lengths : sequence of float
        Streak lengths, px, > 0.
    static : bool
        Also include the static kernel (0, 0) (default True), so that spots
        that do not move are found at full SNR.

    Returns
    -------
    ndarray of float64, shape (M, 2)
        The (dx, dy) of each kernel, px.
    """
    sx, sy = _sigma_pair(sigma_psf)
    s = math.sqrt(max(sx, sy) ** 2 + 1.0 / 12.0)
    vecs = [(0.0, 0.0)] if static else []
    for length in lengths:
        length = float(check_positive("lengths", length))
        n_dir = max(1, math.ceil(math.pi * length / (4.0 * BANK_END_OFFSET * s)))
        theta = np.arange(n_dir) * (math.pi / n_dir)
        vecs.extend(zip(length * np.cos(theta), length * np.sin(theta)))
    if not vecs:
        raise ParameterError("`lengths` must hold at least one length when `static` is False")
    return np.asarray(vecs, dtype=float)


def bank_threshold(threshold: float, n_filters: int) -> float:
    """Threshold, noise units, at which the largest of `n_filters` Gaussian SNRs exceeds it no more often than one.

    ``Q(t_M) = Q(t) / M`` (Q the upper Gaussian tail): by the union bound,
    the chance that any of the M filters exceeds t_M at a pixel is at most
    the chance that a single one exceeds t; correlated kernels make the real
    chance smaller. ``bank_threshold(5, 1) == 5``.
    """
    from scipy.special import ndtr, ndtri

    threshold = float(check_nonnegative("threshold", threshold))
    n = int(n_filters)
    if n < 1:
        raise ParameterError(f"`n_filters` must be an integer >= 1, got {n_filters!r}")
    if n == 1:
        return threshold
    return float(-ndtri(ndtr(-threshold) / n))


def filtered_noise(filtered) -> float:
    """Robust sigma of a filtered frame: (Q75 - Q25) / 1.349 of a strided subsample (stars barely move it)."""
    h, w = filtered.shape
    step = max(1, int(math.sqrt(h * w / _NOISE_SAMPLES)))
    a = filtered[step // 2::step, step // 2::step].ravel()
    q25, q75 = np.percentile(a, [25.0, 75.0])
    return float((q75 - q25) / (2.0 * 0.6744897501960817))


def _residual(frame, level, bad):
    """Frame minus background as float32 (bad pixels at 0, the background)."""
    r = frame.astype(np.float32)
    if np.ndim(level) == 0:
        r -= np.float32(level)
    else:
        level = np.asarray(level)
        if level.shape != frame.shape:
            raise ShapeError(f"the background `level` map must have the frame's shape {frame.shape}, got {level.shape}")
        r -= level.astype(np.float32, copy=False)
    if bad is not None:
        r[np.asarray(bad, dtype=bool)] = 0.0
    return r


def _snr_map(residual, kernel):
    """Filtered frame over its measured noise; outside the frame counts as background (0)."""
    y = cv2.filter2D(residual, cv2.CV_32F, kernel, borderType=cv2.BORDER_CONSTANT)
    sigma = filtered_noise(y)
    if not (math.isfinite(sigma) and sigma > 0):
        return None
    y *= np.float32(1.0 / sigma)
    return y


def _point_segment(p, a, b):
    """Distance from points p (m, 2) to segments a-b (m, 2 each)."""
    ab = b - a
    den = np.einsum("ij,ij->i", ab, ab)
    t = np.where(den > 0, np.einsum("ij,ij->i", p - a, ab) / np.where(den > 0, den, 1.0), 0.0)
    q = a + np.clip(t, 0.0, 1.0)[:, None] * ab
    return np.hypot(*(p - q).T)


def _segment_distance(a0, a1, b0, b1):
    """Smallest distance between segments a0-a1 and b0-b1 (each (m, 2)); 0 where they cross."""
    def cross(o, p, q):
        return (p[:, 0] - o[:, 0]) * (q[:, 1] - o[:, 1]) - (p[:, 1] - o[:, 1]) * (q[:, 0] - o[:, 0])

    crossing = (cross(a0, a1, b0) * cross(a0, a1, b1) < 0) & (cross(b0, b1, a0) * cross(b0, b1, a1) < 0)
    d = np.minimum.reduce([_point_segment(a0, b0, b1), _point_segment(a1, b0, b1),
                           _point_segment(b0, a0, a1), _point_segment(b1, a0, a1)])
    return np.where(crossing, 0.0, d)


def _suppress_overlapping(x, y, snr, smear, radius):
    """Keep the stronger of two detections whose kernel paths come within ``radius + 1`` px of each other.

    A streak answers every kernel that overlaps it (along its ridge, and
    long kernels of other directions that cross it): those answers are the
    same streak, not other stars. Two stars whose paths come this close are
    blended anyway.
    """
    n = len(x)
    keep = np.ones(n, bool)
    if n < 2:
        return keep
    reach = float(np.hypot(smear[:, 0], smear[:, 1]).max()) + radius + 1.0
    xy = np.stack([x, y], axis=1).astype(float)
    pairs = cKDTree(xy).query_pairs(reach, output_type="ndarray")
    if len(pairs) == 0:
        return keep
    i, j = pairs[:, 0], pairs[:, 1]
    swap = (snr[j] > snr[i]) | ((snr[j] == snr[i]) & (j < i))
    strong = np.where(swap, j, i)
    weak = np.where(swap, i, j)
    hs, hw = 0.5 * smear[strong], 0.5 * smear[weak]
    dist = _segment_distance(xy[strong] - hs, xy[strong] + hs, xy[weak] - hw, xy[weak] + hw)
    keep[weak[dist <= radius + 1.0]] = False
    return keep


def find_streaks(frame, level, threshold: float = 5.0, *, smear_px="auto", sigma_psf=None, bad=None,
                 noise_map=None, lengths=DEFAULT_BANK_LENGTHS_PX, radius: int = 2, edge_margin: int = 0) -> Streaks:
    """Streaks of a frame: matched filter(s) along the expected streak, then the maximum search.

    Parameters
    ----------
    frame : ndarray of shape (H, W)
        Frame values, any real dtype (NaN/inf pixels must be in `bad`).
    level : float or ndarray of shape (H, W)
        Background level per pixel, frame units.
    threshold : float
        Detection threshold on the filtered frame, in units of its measured
        noise (default 5, the static search's); raised by
        :func:`bank_threshold` for a bank.
    smear_px : (float, float) or "auto"
        The expected streak vector (dx, dy), px (one kernel), or "auto" for
        the bank :func:`streak_bank` of `lengths`.
    sigma_psf : float or (float, float), optional
        PSF radius, px (default :data:`DEFAULT_FILTER_SIGMA_PX`).
    bad : ndarray of bool of shape (H, W), optional
        Pixels to leave out (they count as background).
    noise_map : ndarray of shape (H, W), optional
        Local pixel noise (frame units): the threshold follows its shape,
        ``t * noise_map / median(noise_map)``.
    lengths : sequence of float
        Streak lengths of the bank, px (with "auto").
    radius : int
        Half-size of the maximum filter on the SNR map, px (>= 1).
    edge_margin : int
        Drop maxima closer than this to the border, px.

    Returns
    -------
    Streaks
        Detections in no particular order. Of two maxima whose kernel paths
        (mid-exposure pixel +- half the streak vector) come within
        ``radius + 1`` px of each other, the weaker is the same streak seen
        by an overlapping kernel and is dropped.

    Raises
    ------
    ParameterError
        A `smear_px` that is not "auto" or a finite pair, or a streak longer
        than the frame.
    """
    frame = check_frame(frame)
    threshold = float(check_nonnegative("threshold", threshold))
    radius = int(check_positive("radius", radius))
    if isinstance(smear_px, str):
        if smear_px != "auto":
            raise ParameterError(f"`smear_px` must be a pair (dx, dy) of numbers (px) or 'auto', got {smear_px!r}")
        vectors = streak_bank(sigma_psf, lengths)
        h, w = frame.shape
        vectors = vectors[(np.abs(vectors[:, 0]) < w) & (np.abs(vectors[:, 1]) < h)]
    else:
        vectors = np.asarray([check_smear(smear_px, frame.shape)], dtype=float)
    t_eff = bank_threshold(threshold, len(vectors))
    empty = Streaks(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 2)), t_eff, len(vectors))
    if frame.size == 0:
        return empty
    check_memory("the filtered frames of the streak search", 12 * frame.size, hint="a smaller frame")
    resid = _residual(frame, level, bad)
    best = None
    which = None
    for m, vec in enumerate(vectors):
        snr = _snr_map(resid, matched_kernel(vec, sigma_psf))
        if snr is None:
            continue
        if best is None:
            best, which = snr, np.zeros(frame.shape, np.int16)
        else:
            better = snr > best
            which[better] = m
            np.maximum(best, snr, out=best)
    if best is None:
        return empty
    level_map = t_eff
    if noise_map is not None:
        nm = np.asarray(noise_map, dtype=np.float32)
        ref = float(np.median(nm[::16, ::16]))
        if ref > 0:
            level_map = (np.float32(t_eff / ref) * nm).astype(np.float32)
    peaks = find_maxima(best, level_map, radius=radius, edge_margin=edge_margin)
    x, y = peaks.x, peaks.y
    snr = best[y, x].astype(np.float64)
    smear = vectors[which[y, x]]
    keep = _suppress_overlapping(x, y, snr, smear, radius)
    return Streaks(x[keep], y[keep], snr[keep], smear[keep], t_eff, len(vectors))


def roi_matched_snr(rois_e, kept, smear_px, sigma_psf, noise_e: float) -> np.ndarray:
    """Matched-filter SNR of streaks centred on their ROIs: ``sum(K r) / sigma`` over the kept pixels.

    Parameters
    ----------
    rois_e : ndarray of shape (n, k, k)
        ROIs in electrons above background.
    kept : ndarray of bool of shape (n, k, k)
        Pixels that count.
    smear_px : (float, float)
        Streak vector (dx, dy) of every ROI, px.
    sigma_psf : float or (float, float) or None
        PSF radius, px.
    noise_e : float
        Pixel noise, e- RMS.

    Returns
    -------
    ndarray of float64 of shape (n,)
        The SNR the streak search would see at each ROI centre (kernel cut to
        the ROI; NaN when the noise is not positive).
    """
    rois_e = np.asarray(rois_e, dtype=float)
    k = rois_e.shape[-1]
    kern = matched_kernel(smear_px, sigma_psf).astype(np.float64)
    s = kern.shape[0]
    if s >= k:
        c = (s - k) // 2
        kern = kern[c:c + k, c:c + k]
    else:
        p = (k - s) // 2
        kern = np.pad(kern, p)
    if not (math.isfinite(noise_e) and noise_e > 0):
        return np.full(len(rois_e), np.nan)
    return np.einsum("nji,ji->n", np.where(kept, rois_e, 0.0), kern) / noise_e
