"""Pixel response: inter-pixel crosstalk, intra-pixel sensitivity and charge diffusion.

Three effects change how a pixel turns the light that falls on it into
charge (electrons):

* **Charge diffusion** (before collection): a photo-electron wanders a
  Gaussian distance of standard deviation ``diffusion_px`` (px, per axis)
  before it is collected. For a Gaussian optical PSF of width sigma it widens
  the PSF exactly to sqrt(sigma^2 + diffusion_px^2).
* **Intra-pixel sensitivity** (during collection): the sensitivity varies
  across a pixel. It is an ``N x N`` map ``S`` of sub-pixel sensitivities
  (mean 1, so a uniformly lit pixel collects what a flat pixel collects);
  the parametric profile is ``s(u) = 1 - depth (2u)^2`` per axis (u in
  [-1/2, 1/2], px from the pixel centre, low at the edges), averaged on each
  of N sub-strips, normalised to mean 1, and ``S = s(v) s(u)``. A pixel then
  collects ``sum_mn S_nm X_m Y_n``, with X_m, Y_n the Gaussian's integrals
  over the sub-strips (exact for that piecewise-constant response: the
  sub-strip integrals are differences of the normal CDF). The difference to
  the continuous profile is O(depth / N^2) of the pixel value.
* **Inter-pixel crosstalk** (after collection): a fraction of each pixel's
  charge moves to its neighbours, a 3 x 3 kernel K convolved with the
  collected-charge image (``K[1 + dy, 1 + dx]`` is the fraction that goes to
  the pixel at (dx, dy)). Nearest-neighbour coupling alpha (or a pair
  (alpha_x, alpha_y)) gives ``K = [[0, a_y, 0], [a_x, 1 - 2 a_x - 2 a_y,
  a_x], [0, a_y, 0]]``. A kernel must sum to 1 (charge is conserved) unless
  ``allow_charge_loss`` is set; charge that moves beyond the frame edge is
  lost.

:class:`PixelResponse` holds the three; :class:`ResponseGaussian` renders
stamps of a Gaussian optical PSF through it (the renderer and the model LUT
use it).
"""

from __future__ import annotations

__all__ = ["PixelResponse", "ResponseGaussian", "crosstalk_kernel", "intrapixel_profile", "CHARGE_TOLERANCE"]

from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtr

from startrack._validate import as_real, check_count, check_nonnegative, check_odd_roi, check_positive
from startrack.errors import ParameterError

#: a kernel conserves charge when its sum is 1 within this
CHARGE_TOLERANCE = 1e-9


def _pair(name, value, *, upper=None):
    """A non-negative number or a pair (x, y) of them, as a float tuple (x, y)."""
    arr = as_real(name, value)
    if arr.ndim == 0:
        check_nonnegative(name, arr)
        arr = np.array([arr, arr])
    if arr.shape != (2,):
        raise ParameterError(f"`{name}` must be a number or a pair (x, y), got {value!r}")
    check_nonnegative(name, arr)
    if upper is not None and np.any(arr >= upper):
        raise ParameterError(f"`{name}` must be below {upper}, got {value!r}")
    return float(arr[0]), float(arr[1])


def crosstalk_kernel(alpha=0.0, kernel=None, *, allow_charge_loss: bool = False) -> np.ndarray:
    """The 3 x 3 crosstalk kernel of nearest-neighbour coupling `alpha` or an explicit `kernel`.

    Parameters
    ----------
    alpha : float or (float, float)
        Fraction of a pixel's charge that goes to each horizontal (alpha_x)
        and vertical (alpha_y) neighbour; 2 alpha_x + 2 alpha_y < 1.
    kernel : array (3, 3), optional
        An explicit kernel (then `alpha` must be 0): finite, >= 0, summing to
        1 within :data:`CHARGE_TOLERANCE`, or to at most 1 with
        `allow_charge_loss`.
    allow_charge_loss : bool
        Accept a kernel that sums to less than 1 (charge lost, e.g. to a
        guard ring).

    Returns
    -------
    ndarray (3, 3), float64
        ``K[1 + dy, 1 + dx]``: the fraction of a pixel's charge collected by
        the pixel at offset (dx, dy).

    Raises
    ------
    ParameterError
        Negative or too large alpha, a kernel of another shape, negative or
        non-finite entries, or a kernel that does not conserve charge.
    """
    ax, ay = _pair("crosstalk", alpha)
    if kernel is None:
        if 2 * ax + 2 * ay >= 1:
            raise ParameterError(f"`crosstalk` (alpha_x, alpha_y) = ({ax}, {ay}) must have 2 alpha_x + 2 alpha_y "
                                 "< 1 (the pixel keeps some of its charge)")
        return np.array([[0.0, ay, 0.0], [ax, 1.0 - 2 * ax - 2 * ay, ax], [0.0, ay, 0.0]])
    if ax or ay:
        raise ParameterError("give `crosstalk` (alpha) or `crosstalk_kernel`, not both")
    k = as_real("crosstalk_kernel", kernel, copy=True)
    if k.shape != (3, 3):
        raise ParameterError(f"`crosstalk_kernel` must be a 3 x 3 array, got shape {k.shape}")
    check_nonnegative("crosstalk_kernel", k)
    total = float(k.sum())
    if allow_charge_loss:
        if total > 1 + CHARGE_TOLERANCE or total <= 0:
            raise ParameterError(f"`crosstalk_kernel` must sum to a value in (0, 1] with allow_charge_loss, "
                                 f"got {total!r}")
    elif abs(total - 1.0) > CHARGE_TOLERANCE:
        raise ParameterError(f"`crosstalk_kernel` must sum to 1 (charge conserved), got {total!r}; normalise it or "
                             "pass allow_charge_loss=True (`--allow-charge-loss`) to accept the loss")
    return k


def intrapixel_profile(depth: float, n_sub: int = 8) -> np.ndarray:
    """Sub-strip sensitivities of ``s(u) = 1 - depth (2u)^2`` on `n_sub` equal strips, normalised to mean 1.

    Each value is the exact mean of s over its strip; depth in [0, 1).
    """
    n = check_count("intrapixel_subpixels", n_sub, minimum=1)
    edges = np.linspace(-0.5, 0.5, n + 1)
    # mean of 1 - 4 d u^2 over [a, b]: 1 - 4 d (b^3 - a^3) / (3 (b - a))
    a, b = edges[:-1], edges[1:]
    s = 1.0 - 4.0 * depth * (b**3 - a**3) / (3.0 * (b - a))
    return s / s.mean()


@dataclass(frozen=True, eq=False)
class PixelResponse:
    """Crosstalk, intra-pixel sensitivity and charge diffusion of a pixel (see the module docstring).

    Parameters
    ----------
    crosstalk : float or (float, float)
        Nearest-neighbour coupling alpha (fraction per neighbour), or
        (alpha_x, alpha_y). Default 0.
    crosstalk_kernel : array (3, 3), optional
        Explicit kernel instead of `crosstalk`.
    allow_charge_loss : bool
        Accept a kernel that sums to less than 1.
    intrapixel : float
        Depth of the intra-pixel profile ``1 - depth (2u)^2`` in [0, 1):
        0.1 makes the pixel edge 10 % less sensitive than its centre.
    intrapixel_map : array (N, N), optional
        Explicit sub-pixel sensitivity map (>= 0, not all 0; normalised to
        mean 1) instead of `intrapixel`.
    intrapixel_subpixels : int
        N of the parametric profile (default 8).
    diffusion_px : float
        Charge-diffusion sigma, px (default 0).
    """

    crosstalk: object = 0.0
    crosstalk_kernel: object = None
    allow_charge_loss: bool = False
    intrapixel: float = 0.0
    intrapixel_map: object = None
    intrapixel_subpixels: int = 8
    diffusion_px: float = 0.0
    _kernel: np.ndarray = field(init=False, repr=False, compare=False)
    _sub: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "crosstalk", _pair("crosstalk", self.crosstalk))
        kern = crosstalk_kernel(self.crosstalk, self.crosstalk_kernel, allow_charge_loss=bool(self.allow_charge_loss))
        kern.setflags(write=False)
        object.__setattr__(self, "_kernel", kern)
        if self.crosstalk_kernel is not None:
            object.__setattr__(self, "crosstalk_kernel", tuple(tuple(float(v) for v in r) for r in kern))
        object.__setattr__(self, "allow_charge_loss", bool(self.allow_charge_loss))
        check_nonnegative("intrapixel", self.intrapixel)
        if self.intrapixel >= 1:
            raise ParameterError(f"`intrapixel` (edge sensitivity loss) must be in [0, 1), got {self.intrapixel!r}")
        object.__setattr__(self, "intrapixel", float(self.intrapixel))
        n = check_count("intrapixel_subpixels", self.intrapixel_subpixels, minimum=1)
        object.__setattr__(self, "intrapixel_subpixels", n)
        if self.intrapixel_map is not None:
            if self.intrapixel:
                raise ParameterError("give `intrapixel` (depth) or `intrapixel_map`, not both")
            m = as_real("intrapixel_map", self.intrapixel_map, copy=True)
            if m.ndim != 2 or m.shape[0] != m.shape[1] or m.shape[0] < 1:
                raise ParameterError(f"`intrapixel_map` must be a square N x N array, got shape {m.shape}")
            check_nonnegative("intrapixel_map", m)
            if m.sum() <= 0:
                raise ParameterError("`intrapixel_map` must not be all zero")
            sub = m / m.mean()
            object.__setattr__(self, "intrapixel_map", tuple(tuple(float(v) for v in r) for r in sub))
        elif self.intrapixel:
            s = intrapixel_profile(self.intrapixel, n)
            sub = s[:, None] * s[None, :]
        else:
            sub = np.ones((1, 1))
        sub.setflags(write=False)
        object.__setattr__(self, "_sub", sub)
        check_nonnegative("diffusion_px", self.diffusion_px)
        object.__setattr__(self, "diffusion_px", float(self.diffusion_px))

    # -- properties -------------------------------------------------------------
    @property
    def kernel(self) -> np.ndarray:
        """The 3 x 3 crosstalk kernel (read-only)."""
        return self._kernel

    @property
    def subpixel_map(self) -> np.ndarray:
        """The N x N sub-pixel sensitivity map, mean 1 (1 x 1 of ones for a flat pixel; read-only)."""
        return self._sub

    @property
    def has_crosstalk(self) -> bool:
        """True when the kernel is not the identity."""
        ident = np.zeros((3, 3))
        ident[1, 1] = 1.0
        return not np.array_equal(self._kernel, ident)

    @property
    def needs_gaussian(self) -> bool:
        """True when intra-pixel sensitivity or diffusion is on (stamps need a Gaussian optical PSF)."""
        return self._sub.size > 1 or self.diffusion_px > 0

    @property
    def is_ideal(self) -> bool:
        """True for a flat pixel without crosstalk or diffusion."""
        return not (self.has_crosstalk or self.needs_gaussian)

    # -- application --------------------------------------------------------------
    def apply_crosstalk(self, image) -> np.ndarray:
        """The collected charge after crosstalk: `image` (H, W) or a stamp batch (n, k, k) convolved with the kernel.

        Charge that moves beyond the array edge is lost (mode "constant").
        Returns a new float64 array.
        """
        from scipy.ndimage import convolve

        a = np.asarray(image, dtype=float)
        if not self.has_crosstalk:
            return a.copy()
        kern = self._kernel if a.ndim == 2 else self._kernel[None]
        return convolve(a, kern, mode="constant", cval=0.0)

    def convolve_stamps(self, stamps) -> np.ndarray:
        """Crosstalk on stamps of size k + 2, cropped to k (the border pixels feed the inner ones)."""
        a = self.apply_crosstalk(stamps)
        return a[:, 1:-1, 1:-1]

    def describe(self) -> dict:
        """JSON-serialisable settings (:meth:`from_dict` restores them)."""
        return {"crosstalk": list(self.crosstalk),
                "crosstalk_kernel": None if self.crosstalk_kernel is None else [list(r) for r in self.crosstalk_kernel],
                "allow_charge_loss": self.allow_charge_loss, "intrapixel": self.intrapixel,
                "intrapixel_map": None if self.intrapixel_map is None else [list(r) for r in self.intrapixel_map],
                "intrapixel_subpixels": self.intrapixel_subpixels, "diffusion_px": self.diffusion_px}

    @classmethod
    def from_dict(cls, d: dict) -> PixelResponse:
        """A PixelResponse from :meth:`describe` output."""
        return cls(**d)


class ResponseGaussian:
    """Stamps of a Gaussian optical PSF collected through a :class:`PixelResponse`.

    The stamp interface of :class:`startrack.psf.PSF` (``stamp(x0, y0,
    size)``, ``stamp_size()``, ``describe()``): pixel fractions of the
    light, diffusion and intra-pixel sensitivity integrated exactly (module
    docstring), crosstalk applied on a stamp two pixels larger and cropped.
    Without any response effect it equals ``PixelGaussian(sigma)``.

    Parameters
    ----------
    sigma : float or (float, float)
        Optical Gaussian sigma, px (a pair: sigma_x, sigma_y).
    response : PixelResponse
    """

    def __init__(self, sigma, response: PixelResponse):
        sx, sy = _pair("sigma", sigma)
        check_positive("sigma", [sx, sy])
        if not isinstance(response, PixelResponse):
            raise ParameterError(f"`response` must be a PixelResponse, got {type(response).__name__}")
        self.sigma = (sx, sy)
        self.response = response
        d2 = response.diffusion_px**2
        self._eff = (float(np.sqrt(sx**2 + d2)), float(np.sqrt(sy**2 + d2)))

    def _strips(self, c, size, sigma, n_sub):
        """Integrals of N(u; c, sigma) over the n_sub strips of each of `size` pixels: (n, size, n_sub)."""
        edges = np.arange(size * n_sub + 1) / n_sub - size / 2.0
        z = (edges[None, :] - c[:, None]) / sigma
        # upper tail for the right half keeps small values precise
        cdf = np.where(z < 0, ndtr(z), 1.0 - ndtr(-z))
        return np.diff(cdf, axis=1).reshape(len(c), size, n_sub)

    def collected(self, x0, y0, size: int) -> np.ndarray:
        """Charge fractions (n, size, size) before crosstalk: diffusion and intra-pixel sensitivity only."""
        size = check_odd_roi("size", size)
        x0 = np.atleast_1d(np.asarray(x0, dtype=float)).ravel()
        y0 = np.atleast_1d(np.asarray(y0, dtype=float)).ravel()
        sub = self.response.subpixel_map
        n_sub = sub.shape[0]
        X = self._strips(x0, size, self._eff[0], n_sub)  # (n, size, m)
        Y = self._strips(y0, size, self._eff[1], n_sub)  # (n, size, n)
        if n_sub == 1:
            return Y[:, :, 0][:, :, None] * X[:, :, 0][:, None, :]
        # out[s, j, i] = sum_{n, m} Y[s, j, n] S[n, m] X[s, i, m]
        return np.einsum("sjn,nm,sim->sji", Y, sub, X, optimize=True)

    def stamp(self, x0, y0, size: int) -> np.ndarray:
        """Pixel fractions (n, size, size) of stars at offsets (x0, y0) px from the stamp's centre pixel."""
        size = check_odd_roi("size", size)
        if not self.response.has_crosstalk:
            return self.collected(x0, y0, size)
        return self.response.convolve_stamps(self.collected(x0, y0, size + 2))

    def stamp_size(self, fraction: float = 1e-6) -> int:
        """Odd stamp size holding all but about `fraction` of the light (as PixelGaussian's, plus the kernel)."""
        from scipy.special import ndtri

        h = float(-ndtri(fraction / 4.0)) * max(self._eff) + 1.0 + (1.0 if self.response.has_crosstalk else 0.0)
        return max(2 * int(np.ceil(h)) + 1, 3)

    def describe(self) -> dict:
        """JSON-serialisable settings."""
        return {"type": "ResponseGaussian", "sigma": list(self.sigma), "response": self.response.describe()}

    def __repr__(self):
        return f"ResponseGaussian(sigma={self.sigma}, response={self.response!r})"
