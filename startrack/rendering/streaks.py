"""Smeared stars: the PSF integrated along each star's image path during the exposure (global or rolling shutter).

A star whose image moves during the exposure deposits, per pixel, the time
average of the static pixel-integrated PSF along its path,

    I_ij = Np * (1/T) * integral_{row window of i} P_ij(p(t)) dt,

the static model (paper Eq. 31 for the pixel-integrated Gaussian) averaged
over time. The integral is the composite Gauss-Legendre rule of
:func:`startrack.psf.smear_nodes` for the star's path length (panels of at
most 0.5 px of motion, 5 nodes each: better than 1e-6 of the peak per pixel
for a Gaussian of sigma >= 0.5 px), evaluated at the exact positions of the
path at the node times (:meth:`startrack.motion.StarPaths.positions`), so a
curved path (a roll about the boresight, lens distortion) is followed, not
approximated by a straight segment. Each node is a k x k stamp of the static
PSF (any :class:`~startrack.psf.PSF`) with the node's weight; together the
node stamps cover the whole streak plus the static stamp's half-width around
it. Stamps are scatter-added with ``np.bincount`` in chunks of about 1e6
stamp pixels (no per-star loop).

Rolling shutter: row r collects light during its own window
``[start + r L, start + r L + T]`` (L the line time, see
:mod:`startrack.motion.timing`). Each node's stamp is then evaluated row by
row: stamp row j (frame row R) uses the star's position at the node's
fraction of row R's window, so every row sees the scene at its own time (k
times the PSF evaluations of a global shutter).

Flags (:class:`~startrack.flags.Flag`): ``OUTSIDE_FRAME`` when the
mid-exposure position is off the frame area [-0.5, W - 0.5] x [-0.5, H - 0.5];
``PARTLY_OUTSIDE`` when it is on the frame but some node's stamp is cut by the
edge; ``STREAK_CUT`` when the path itself (some node position) leaves the
frame area or lies behind the camera. A cut streak keeps its full length in
the truth (``dx``, ``dy``); only the light that lands on the frame is rendered.
"""

from __future__ import annotations

__all__ = ["streak_nodes", "streak_signal", "streak_memory", "STREAK_CHUNK_PIXELS"]

import numpy as np

from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.limits import array_bytes, check_memory
from startrack.motion import StarPaths
from startrack.psf import PixelGaussian, pixel_integrated_gaussian, smear_nodes
from startrack.psf.smear import DEFAULT_ORDER, DEFAULT_PANEL_PX

#: stamp pixels evaluated and scattered per chunk (bounds the peak memory of a smeared render)
STREAK_CHUNK_PIXELS = 1 << 20
#: bytes per quadrature node outside the stamps: owner, fraction, weight, times, positions, centre pixels
_BYTES_PER_NODE = 160
#: bytes per stamp pixel of a chunk (as the static renderer's stamps: values, indices, mask, weights)
_BYTES_PER_STAMP_PIXEL = 56
#: bytes per frame pixel beyond the static render: the accumulated image and one chunk's bincount
_BYTES_PER_PIXEL = 16


def _panels(length):
    return np.where(length > 0, np.maximum(1, np.ceil(length / DEFAULT_PANEL_PX)), 0).astype(np.int64)


def streak_memory(n_nodes: int, shape, k: int, *, rolling: bool = False) -> int:
    """Estimated extra peak bytes of smearing beyond a static render: nodes, one chunk of stamps, two frames.

    Parameters
    ----------
    n_nodes : int
        Quadrature nodes of all stars (see :func:`streak_nodes`).
    shape : (int, int)
        Frame shape (H, W).
    k : int
        Static stamp size, px.
    rolling : bool
        Rolling shutter: k stamp evaluations per node (one per stamp row).
    """
    h, w = shape
    per_node_pixels = k * k * (k if rolling else 1)
    chunk = min(max(int(n_nodes), 0) * per_node_pixels, max(STREAK_CHUNK_PIXELS, per_node_pixels))
    return (array_bytes(max(int(n_nodes), 0), itemsize=_BYTES_PER_NODE)
            + array_bytes(chunk, itemsize=_BYTES_PER_STAMP_PIXEL) + array_bytes(h, w, itemsize=_BYTES_PER_PIXEL))


def streak_nodes(length_px):
    """Quadrature nodes of stars with path lengths `length_px` (n,): owner (N,), u (N,), weight (N,).

    Star i gets the nodes of ``smear_nodes(length_px[i])`` (its fractions u of
    the exposure from mid-exposure, weights summing to 1). Stars with the same
    number of panels share one call.
    """
    length = np.asarray(length_px, dtype=float).ravel()
    panels = _panels(length)
    owners, us, ws = [np.zeros(0, np.int64)], [np.zeros(0)], [np.zeros(0)]
    for p in np.unique(panels):
        sel = np.flatnonzero(panels == p)
        u, w = smear_nodes(float(length[sel[0]]))  # same panel count: the same rule for the whole group
        owners.append(np.repeat(sel, len(u)))
        us.append(np.tile(u, len(sel)))
        ws.append(np.tile(w, len(sel)))
    owner = np.concatenate(owners)
    order = np.argsort(owner, kind="stable")  # star by star, as the stars are listed
    return owner[order], np.concatenate(us)[order], np.concatenate(ws)[order]


def _check_streaks(streaks, shape):
    h, w = shape
    dx = np.asarray(streaks["dx"], float)
    dy = np.asarray(streaks["dy"], float)
    fin = np.isfinite(dx) & np.isfinite(dy)
    too_long = fin & ((np.abs(dx) >= w) | (np.abs(dy) >= h))
    if too_long.any():
        i = int(np.flatnonzero(too_long)[0])
        raise ParameterError(
            f"star {i}'s streak ({dx[i]:.6g}, {dy[i]:.6g}) px is longer than the frame {(h, w)} (|dx| < W and "
            f"|dy| < H are needed): lower the rate or the exposure")
    return fin


def streak_signal(paths: StarPaths, flux_e, psf, shape, k: int, *, base_bytes: float = 0.0):
    """Mean star electrons (H, W) of smeared stars, with per-star truth and flags.

    Parameters
    ----------
    paths : StarPaths
        The stars' image paths and their exposure.
    flux_e : (n,) float
        Total electrons of each star during the exposure.
    psf : PSF
        Static pixel-integrated PSF.
    shape : (int, int)
        Frame shape (H, W).
    k : int
        Odd static stamp size, px.
    base_bytes : float
        Bytes the caller holds besides (the static render's estimate), added
        to :func:`streak_memory` for the memory guard.

    Returns
    -------
    image : ndarray (H, W)
    flux_frame_e : ndarray (n,)
        Electrons that landed on the frame.
    flags : ndarray of int64 (n,)
    streaks : Table
        :meth:`StarPaths.streaks` (``x``, ``y``, ``t_mid_s``, ``dx``, ``dy``, ...).
    probe : (owner, ix, iy)
        Centre pixels of one node per panel (for the saturation check along the streak).
    """
    h, w = shape
    flux = np.asarray(flux_e, dtype=float)
    n = paths.n
    streaks = paths.streaks(h)
    finite = _check_streaks(streaks, shape)
    owner, u, wt = streak_nodes(np.where(finite, streaks["length_px"], 0.0))
    exposure = paths.exposure
    rolling = exposure.rolling
    check_memory(f"smearing {n} star(s) over {len(owner)} quadrature nodes with {k}x{k} stamps",
                 base_bytes + streak_memory(len(owner), shape, k, rolling=rolling),
                 hint="use shorter streaks (lower rate or exposure), fewer stars or a smaller `stamp_size`")
    t_mid = np.asarray(streaks["t_mid_s"], float)
    pos = paths.positions(owner, t_mid[owner] + u * exposure.length_s)
    flags = np.zeros(n, np.int64)
    x_mid, y_mid = np.asarray(streaks["x"], float), np.asarray(streaks["y"], float)
    centre_in = (x_mid >= -0.5) & (x_mid < w - 0.5) & (y_mid >= -0.5) & (y_mid < h - 0.5)
    flags[~centre_in] |= int(Flag.OUTSIDE_FRAME)
    ok_node = np.all(np.isfinite(pos), axis=1)
    on = ok_node & (pos[:, 0] >= -0.5) & (pos[:, 0] < w - 0.5) & (pos[:, 1] >= -0.5) & (pos[:, 1] < h - 0.5)
    cut = (np.bincount(owner[~on], minlength=n) > 0) & (np.asarray(streaks["length_px"], float) > 0)
    flags[cut | ~finite] |= int(Flag.STREAK_CUT)
    keep = ok_node & (flux[owner] > 0)
    owner, u, wt, pos = owner[keep], u[keep], wt[keep], pos[keep]
    ix = np.floor(pos[:, 0] + 0.5).astype(np.int64)
    iy = np.floor(pos[:, 1] + 0.5).astype(np.int64)
    r = k // 2
    touches = (ix + r >= 0) & (ix - r < w) & (iy + r >= 0) & (iy - r < h)
    stamp_cut = np.bincount(owner[~((ix - r >= 0) & (ix + r < w) & (iy - r >= 0) & (iy + r < h))], minlength=n) > 0
    flags[centre_in & stamp_cut] |= int(Flag.PARTLY_OUTSIDE)
    owner, u, wt, pos, ix, iy = owner[touches], u[touches], wt[touches], pos[touches], ix[touches], iy[touches]
    probe_sel = np.flatnonzero(_probe_mask(owner, u))
    probe = (owner[probe_sel], ix[probe_sel], iy[probe_sel])
    # stars in frame-row order (each chunk then covers a band of rows, and its bincount only that band),
    # each star's nodes along its streak (consecutive nodes that share a centre pixel are summed first)
    rank = np.argsort(np.argsort(np.where(np.isfinite(y_mid), y_mid, np.inf), kind="stable"), kind="stable")
    order = np.argsort(rank[owner], kind="stable")
    owner, u, wt, pos, ix, iy = owner[order], u[order], wt[order], pos[order], ix[order], iy[order]
    img = np.zeros(h * w)
    flux_frame = np.zeros(n)
    off = np.arange(k) - r
    per_node = k * k * (k if rolling and not isinstance(psf, PixelGaussian) else 1)
    step = max(1, STREAK_CHUNK_PIXELS // per_node)
    line = exposure.line_time_s(h) if rolling else 0.0
    for lo in range(0, len(owner), step):
        sl = slice(lo, lo + step)
        o, cx, cy = owner[sl], ix[sl], iy[sl]
        if rolling:
            rows_frame = cy[:, None] + off[None, :]  # (m, k) frame row of each stamp row
            t_row = (exposure.start_s + rows_frame * line + (u[sl, None] + 0.5) * exposure.length_s)
            p_row = paths.positions(np.repeat(o, k), t_row.ravel())  # (m k, 2)
            bad = ~np.all(np.isfinite(p_row), axis=1)
            p_row[bad] = 0.0  # a position behind the camera contributes nothing (weight 0 below)
            stamps = _row_stamps(psf, p_row[:, 0] - np.repeat(cx, k), p_row[:, 1] - np.repeat(cy, k), k)
            stamps *= np.where(bad.reshape(len(o), k), 0.0, 1.0)[:, :, None]
        else:
            stamps = psf.stamp(pos[sl, 0] - cx, pos[sl, 1] - cy, k)
        stamps *= (flux[o] * wt[sl])[:, None, None]
        if len(o) > 1:  # one stamp per run of nodes of a star on the same centre pixel
            starts = np.flatnonzero(np.r_[True, (o[1:] != o[:-1]) | (cx[1:] != cx[:-1]) | (cy[1:] != cy[:-1])])
            stamps = np.add.reduceat(stamps, starts, axis=0)
            o, cx, cy = o[starts], cx[starts], cy[starts]
        rows = cy[:, None] + off[None, :]
        cols = cx[:, None] + off[None, :]
        flat = rows[:, :, None] * w + cols[:, None, :]
        if (cx - r >= 0).all() and (cx + r < w).all() and (cy - r >= 0).all() and (cy + r < h).all():
            idx, val, per_stamp = flat.ravel(), stamps.ravel(), stamps.sum(axis=(1, 2))
        else:
            inside = ((rows >= 0) & (rows < h))[:, :, None] & ((cols >= 0) & (cols < w))[:, None, :]
            idx, val = flat[inside], stamps[inside]
            per_stamp = np.where(inside, stamps, 0.0).sum(axis=(1, 2))
        if idx.size:
            first, last = int(idx.min()), int(idx.max())
            img[first:last + 1] += np.bincount(idx - first, weights=val, minlength=last - first + 1)
        flux_frame += np.bincount(o, weights=per_stamp, minlength=n)
    return img.reshape(h, w), flux_frame, flags, streaks, probe


def _row_stamps(psf, dx, dy, k):
    """(m, k, k) stamps whose row j is row j of the stamp at offset (dx, dy)[m k + j] (rolling shutter).

    A PixelGaussian is separable: row j is ``f(j - k//2; y) * f(x)``, one
    1-D profile and one value per (node, row) instead of a whole k x k stamp
    (the same values, paper Eq. 31).
    """
    m = len(dx) // k
    jj = np.arange(k)
    if isinstance(psf, PixelGaussian):
        fx = psf.profile_1d(dx, k).reshape(m, k, k)
        fy = pixel_integrated_gaussian((jj - k // 2)[None, :], np.reshape(dy, (m, k)), psf.sigma)
        return fy[:, :, None] * fx
    return psf.stamp(dx, dy, k).reshape(m, k, k, k)[:, jj, jj, :]  # (node, for row j, row, col) -> row j


def _probe_mask(owner, u):
    """One node per panel (about every 0.5 px of streak) plus each star's first and last node."""
    if len(owner) == 0:
        return np.zeros(0, bool)
    first = np.r_[True, owner[1:] != owner[:-1]]
    last = np.r_[owner[1:] != owner[:-1], True]
    idx = np.arange(len(owner))
    return first | last | (idx % DEFAULT_ORDER == DEFAULT_ORDER // 2)

