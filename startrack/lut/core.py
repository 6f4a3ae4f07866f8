"""Calibration lookup tables (LUTs) that remove the systematic error of a centroid estimator.

A LUT tabulates f_lu(x0) = x0 + delta_tot(x0) (paper Eq. 27): the offset an
estimator measures (per axis) for a star whose true offset from the ROI
centre pixel is x0. Applying it inverts f_lu (Eq. 28) by linear
interpolation, with linear extrapolation beyond the table and no clipping
(``shared/paper/NOTES.md``). The 2-D Gaussian is separable, so one table
serves x and y.

Three ways to make one:

- :func:`model_lut`: the estimator on noise-free ROIs over a fine grid of
  sub-pixel phases (any registered estimator).
- :func:`measured_lut`: measured offsets of stars whose true offsets are
  known (a lab scan, rendered frames), binned by true offset, made monotonic
  by isotonic regression and smoothed.
- :func:`blind_lut`: no truth. Stars at random sub-pixel phases are uniform in
  the ROI centre pixel, so the empirical distribution function of the
  measured offsets F_n maps a measured offset z to its true phase,
  x0 = F_n(z) - 1/2 (Eqs. 26-27 read backwards).

Files: a LUT is saved as ``<name>.npz`` (the table) and ``<name>.json``
(metadata and a SHA-256 checksum of table and metadata), each written
atomically. The model LUTs shipped with the package (``startrack/calib/``)
are *LUT families*, one file per (estimator, ROI size) holding a table per
PSF sigma of a grid; :func:`find_lut` uses them when the settings match.
"""

from __future__ import annotations

__all__ = ['LUT_FORMAT_VERSION', 'Lut', 'LutFamily', 'model_lut', 'measured_lut', 'blind_lut', 'find_lut', 'load_lut', 'load_lut_family', 'shipped_luts', 'pool_axes', 'isotonic_increasing', 'phase_histogram', 'uniformity_chi2', 'blind_lut_rms_theory', 'blind_stars_needed']

import datetime as _dt
import hashlib
import io as _io
import json
import logging
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from startrack._validate import check_odd_roi, check_positive
from startrack.errors import CalibrationError, ParameterError
from startrack.table import to_jsonable

log = logging.getLogger(__name__)

#: version of the LUT file format written by :meth:`Lut.save`; :func:`load_lut` reads these
LUT_FORMAT_VERSION = 1
KNOWN_FORMAT_VERSIONS = (1,)
_FORMAT_TAG = "startrack-lut"

#: folder of the LUTs shipped with the package
CALIB_DIR = Path(__file__).resolve().parents[1] / "calib"


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------
def _settings_meta(settings: dict) -> dict:
    return {k: to_jsonable(v) for k, v in sorted(settings.items())}


def _now_utc() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def _version() -> str:
    try:
        from startrack._version import __version__

        return __version__
    except ImportError:  # pragma: no cover
        return "unknown"


def _first_not_increasing(a: np.ndarray):
    """Index i of the first pair a[i] >= a[i+1], or None when strictly increasing."""
    bad = ~(np.diff(a) > 0)
    return int(np.argmax(bad)) if bad.any() else None


def _check_table(true: np.ndarray, measured: np.ndarray, what: str = "LUT"):
    """Validate a 1-D table: equal lengths >= 2, finite, both strictly increasing."""
    if true.ndim != 1 or true.shape != measured.shape or true.size < 2:
        raise CalibrationError(
            f"{what} `true` and `measured` must be 1-D of equal length >= 2, got shapes {true.shape} and {measured.shape}"
        )
    for name, a in (("true", true), ("measured", measured)):
        if not np.all(np.isfinite(a)):
            i = int(np.argmax(~np.isfinite(a)))
            raise CalibrationError(f"{what} `{name}` holds non-finite values (first at node {i}: {a[i]!r})")
    for name, a in (("true", true), ("measured", measured)):
        i = _first_not_increasing(a)
        if i is not None:
            raise CalibrationError(
                f"{what} `{name}` is not strictly increasing between node {i} and node {i + 1}: "
                f"true offset {true[i]:.6g} -> {true[i + 1]:.6g} px, measured {measured[i]:.6g} -> "
                f"{measured[i + 1]:.6g} px; the table is not invertible there"
            )


def _estimator_name(estimator) -> str:
    if isinstance(estimator, str):
        return estimator
    name = getattr(estimator, "name", None) or getattr(estimator, "__name__", None)
    if not name:
        raise ParameterError(f"`estimator` must be a registered name or a named callable, got {estimator!r}")
    return str(name)


# ---------------------------------------------------------------------------
# the LUT type
# ---------------------------------------------------------------------------
def _interp_extrapolate(z, xp, fp):
    """np.interp on increasing nodes `xp`, extended linearly along the end segments beyond them."""
    z = np.asarray(z, dtype=float)
    out = np.interp(z, xp, fp)
    lo = z < xp[0]
    hi = z > xp[-1]
    if lo.any():
        out = np.where(lo, fp[0] + (z - xp[0]) * ((fp[1] - fp[0]) / (xp[1] - xp[0])), out)
    if hi.any():
        out = np.where(hi, fp[-1] + (z - xp[-1]) * ((fp[-1] - fp[-2]) / (xp[-1] - xp[-2])), out)
    return out


@dataclass(frozen=True, eq=False)
class Lut:
    """A per-axis lookup table from measured to true offsets.

    Parameters
    ----------
    true : ndarray of shape (m,)
        True offsets x0 of the table nodes, in pixels from the ROI centre
        pixel, strictly increasing.
    measured : ndarray of shape (m,)
        What the estimator measures at those nodes, f_lu(x0) (Eq. 27), in
        pixels; strictly increasing (the table must be invertible).
    estimator : str
        Registry name of the estimator the table corrects (e.g. ``"cog"``).
    roi : int
        ROI size k the table was made for.
    meta : dict
        Everything else (JSON-serialisable): ``psf`` (description or None
        when unknown), ``method`` ("model", "measured", "blind"),
        ``n_samples``, ``settings`` (creation settings), ``version`` (file
        format), ``created``, and method-specific entries (dropped NaN
        counts, uncertainty of a blind LUT...).

    Notes
    -----
    The same table corrects x and y. ``valid_range`` is the measured range
    the table covers; beyond it :meth:`invert` extrapolates linearly
    (NOTES.md: no clipping).

    Examples
    --------
    >>> from startrack.psf import PixelGaussian
    >>> lut = model_lut("cog", PixelGaussian(0.6), 3)
    >>> z = lut.forward([0.3])          # what the CoG measures at x0 = 0.3 px
    >>> round(float(lut.invert(z)[0]), 6)
    0.3
    """

    true: np.ndarray
    measured: np.ndarray
    estimator: str
    roi: int
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        t = np.array(self.true, dtype=float)
        m = np.array(self.measured, dtype=float)
        _check_table(t, m)
        t.setflags(write=False)
        m.setflags(write=False)
        object.__setattr__(self, "true", t)
        object.__setattr__(self, "measured", m)
        if not isinstance(self.estimator, str) or not self.estimator:
            raise CalibrationError(f"LUT `estimator` must be a non-empty registry name, got {self.estimator!r}")
        object.__setattr__(self, "roi", check_odd_roi("roi", self.roi, minimum=3))
        meta = dict(self.meta or {})
        meta.setdefault("version", LUT_FORMAT_VERSION)
        object.__setattr__(self, "meta", meta)

    # -- metadata ----------------------------------------------------------
    @property
    def valid_range(self):
        """(min, max) of the measured offsets covered by the table, in pixels."""
        return float(self.measured[0]), float(self.measured[-1])

    @property
    def true_range(self):
        """(min, max) of the true offsets of the table nodes, in pixels."""
        return float(self.true[0]), float(self.true[-1])

    @property
    def method(self) -> str:
        """How the table was made: "model", "measured", "blind" (or "unknown")."""
        return str(self.meta.get("method", "unknown"))

    @property
    def psf(self):
        """PSF description the table was made for (None when unknown, e.g. blind LUTs)."""
        return self.meta.get("psf")

    @property
    def n_samples(self) -> int:
        """Number of samples behind the table (model: phase nodes)."""
        return int(self.meta.get("n_samples", self.true.size))

    @property
    def settings(self) -> dict:
        """Creation settings (estimator settings, bins, smoothing...)."""
        return dict(self.meta.get("settings", {}))

    def __repr__(self):
        return (
            f"Lut(estimator={self.estimator!r}, roi={self.roi}, method={self.method!r}, "
            f"nodes={self.true.size}, valid_range=({self.valid_range[0]:.4f}, {self.valid_range[1]:.4f}))"
        )

    def check_compatible(self, estimator: str, roi: int):
        """Raise CalibrationError unless this LUT was made for `estimator` and `roi`."""
        if estimator != self.estimator or int(roi) != self.roi:
            raise CalibrationError(
                f"LUT made for estimator {self.estimator!r}, ROI {self.roi} cannot be applied to "
                f"estimator {estimator!r}, ROI {roi}"
            )

    # -- use ---------------------------------------------------------------
    def invert(self, measured):
        """True offsets for measured offsets (any shape), per Eq. 28; NaN stays NaN.

        Piecewise-linear between the nodes, linear extrapolation along the end
        segments beyond them (no clipping; ``shared/paper/NOTES.md``).
        """
        return _interp_extrapolate(measured, self.measured, self.true)

    def apply(self, offsets):
        """Correct an (n, 2) array of measured (x, y) offsets; returns a new array.

        float32 input gives float32 output.
        """
        arr = np.asarray(offsets)
        out = self.invert(arr)
        return out.astype(np.float32) if arr.dtype == np.float32 else out

    def apply_with_flags(self, offsets):
        """:meth:`apply` and a flag per row: ``Flag.LUT_EXTRAPOLATED`` where an axis is outside `valid_range`.

        Returns
        -------
        (corrected (n, 2), flags int64 (n,))
        """
        from startrack.flags import Flag

        arr = np.asarray(offsets)
        out = self.apply(arr)
        lo, hi = self.valid_range
        with np.errstate(invalid="ignore"):
            outside = (arr < lo) | (arr > hi)
        outside = outside.reshape(outside.shape[0], -1).any(axis=1) if outside.ndim > 1 else outside
        return out, np.where(outside, int(Flag.LUT_EXTRAPOLATED), 0).astype(np.int64)

    def forward(self, true):
        """f_lu: the measured offset for a true offset (linear interpolation, linear extrapolation).

        The exact inverse of :meth:`invert`, also beyond the table.
        """
        return _interp_extrapolate(true, self.true, self.measured)

    def error_against(self, reference: Lut, x_range=(-0.5, 0.5), n: int = 1001) -> np.ndarray:
        """Position error of this LUT where `reference` is right, on a grid of true offsets.

        For true offsets x0 on `n` points of `x_range`, the estimator measures
        ``reference.forward(x0)``; this LUT turns that into ``self.invert(...)``.
        Returns ``self.invert(reference.forward(x0)) - x0`` in pixels (n,).
        """
        x0 = np.linspace(x_range[0], x_range[1], int(n))
        return self.invert(reference.forward(x0)) - x0

    # -- files -------------------------------------------------------------
    def _header(self) -> dict:
        return {
            "format": _FORMAT_TAG,
            "version": LUT_FORMAT_VERSION,
            "kind": "lut",
            "estimator": self.estimator,
            "roi": self.roi,
            "n_nodes": int(self.true.size),
            "valid_range": list(self.valid_range),
            "true_range": list(self.true_range),
            "meta": to_jsonable({k: v for k, v in self.meta.items() if k != "version"}),
        }

    def save(self, path) -> tuple:
        """Write ``<path>.npz`` (table) and ``<path>.json`` (metadata, checksum), atomically.

        Parameters
        ----------
        path : str or Path
            File name with or without the ``.npz``/``.json`` suffix.

        Returns
        -------
        (npz_path, json_path)

        Notes
        -----
        Each file is written to a temporary file in the same folder and
        renamed (:func:`startrack.table.atomic_write_bytes`), so a failure
        never leaves a half-written file. The JSON holds a SHA-256 checksum
        of the table arrays and the metadata: a table or metadata edited
        afterwards, or a pair of files from two different saves, is refused
        by :func:`load_lut`.
        """
        arrays = {"true": self.true, "measured": self.measured}
        return _save_pair(path, arrays, self._header())


def _stem(path) -> Path:
    p = Path(path)
    return p.with_suffix("") if p.suffix in (".npz", ".json") else p


def _checksum(arrays: dict, header: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(np.asarray(arrays[name], dtype="<f8"))
        h.update(f"{name}:{a.shape}:".encode())
        h.update(a.tobytes())
    h.update(json.dumps({k: v for k, v in header.items() if k != "checksum"}, sort_keys=True).encode())
    return h.hexdigest()


def _save_pair(path, arrays: dict, header: dict):
    from startrack.table import atomic_write_bytes, atomic_write_text

    stem = _stem(path)
    npz_path = stem.with_name(stem.name + ".npz")
    json_path = stem.with_name(stem.name + ".json")
    buf = _io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v, dtype="<f8") for k, v in arrays.items()})
    header = dict(header)
    header["checksum"] = {"algorithm": "sha256", "value": _checksum(arrays, header)}
    text = json.dumps(header, indent=1, sort_keys=True) + "\n"
    # npz first, then json: a crash between the two leaves a pair whose checksum
    # does not match, which load_lut refuses (never a silently mixed pair).
    atomic_write_bytes(npz_path, buf.getvalue())
    atomic_write_text(json_path, text)
    return npz_path, json_path


# ---------------------------------------------------------------------------
# a family of LUTs over a PSF parameter (the shipped model LUTs)
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class LutFamily:
    """Model LUTs of one estimator and ROI size for a grid of PSF sigma, sharing their true-offset nodes.

    Parameters
    ----------
    true : ndarray of shape (m,)
        True-offset nodes, in pixels (common to every member).
    measured : ndarray of shape (s, m)
        ``measured[j]`` is f_lu for ``sigma[j]``.
    sigma : ndarray of shape (s,)
        PSF sigma_psf of each member, in pixels, strictly increasing.
    estimator, roi, meta
        As in :class:`Lut`; ``meta["psf_type"]`` names the PSF family
        (``"PixelGaussian"``).

    Notes
    -----
    A family is a compact file format for many model LUTs (one ``.npz`` per
    estimator and ROI size instead of one per sigma). :meth:`lut` returns a
    member as a plain :class:`Lut`; there is no interpolation between sigmas.
    """

    true: np.ndarray
    measured: np.ndarray
    sigma: np.ndarray
    estimator: str
    roi: int
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        t = np.array(self.true, dtype=float)
        m = np.array(self.measured, dtype=float)
        s = np.array(self.sigma, dtype=float)
        if m.ndim != 2 or m.shape != (s.size, t.size) or s.ndim != 1:
            raise CalibrationError(
                f"LUT family shapes do not match: true {t.shape}, measured {m.shape}, sigma {s.shape}"
            )
        if s.size == 0 or _first_not_increasing(s) is not None:
            raise CalibrationError(f"LUT family `sigma` must be non-empty and strictly increasing, got {s.tolist()}")
        for j in range(s.size):  # per member: validation messages name the sigma
            _check_table(t, m[j], what=f"LUT family member sigma={s[j]:g}")
        for a in (t, m, s):
            a.setflags(write=False)
        object.__setattr__(self, "true", t)
        object.__setattr__(self, "measured", m)
        object.__setattr__(self, "sigma", s)
        object.__setattr__(self, "roi", check_odd_roi("roi", self.roi, minimum=3))
        object.__setattr__(self, "meta", dict(self.meta or {}))

    def index(self, sigma_psf: float, *, tol: float = 1e-9):
        """Index of the member with `sigma_psf` (within `tol`), or None."""
        j = int(np.argmin(np.abs(self.sigma - float(sigma_psf))))
        return j if abs(self.sigma[j] - float(sigma_psf)) <= tol else None

    def lut(self, sigma_psf: float) -> Lut:
        """The member LUT for `sigma_psf` (must be on the grid)."""
        j = self.index(sigma_psf)
        if j is None:
            raise CalibrationError(
                f"`sigma_psf` {sigma_psf!r} is not on the grid of this LUT family "
                f"({self.sigma[0]:g} to {self.sigma[-1]:g} in {self.sigma.size} steps: {np.round(self.sigma, 4).tolist()})"
            )
        meta = {k: v for k, v in self.meta.items() if k not in ("psf_type", "sigma")}
        meta["psf"] = {"type": self.meta.get("psf_type", "PixelGaussian"), "sigma": float(self.sigma[j])}
        meta["family"] = self.meta.get("name")
        return Lut(self.true, self.measured[j], self.estimator, self.roi, meta)

    def save(self, path):
        """Write the family as ``.npz`` + ``.json`` (atomic, checksummed), like :meth:`Lut.save`."""
        header = {
            "format": _FORMAT_TAG,
            "version": LUT_FORMAT_VERSION,
            "kind": "family",
            "estimator": self.estimator,
            "roi": self.roi,
            "n_nodes": int(self.true.size),
            "sigma": self.sigma.tolist(),
            "meta": to_jsonable(self.meta),
        }
        return _save_pair(path, {"true": self.true, "measured": self.measured, "sigma": self.sigma}, header)


# ---------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------
def shipped_luts() -> list:
    """Names of the LUT files shipped in ``startrack/calib/`` (load them with :func:`load_lut`)."""
    if not CALIB_DIR.is_dir():
        return []
    return sorted(p.stem for p in CALIB_DIR.glob("*.json") if p.with_suffix(".npz").exists())


def _resolve(path_or_name) -> Path:
    p = _stem(path_or_name)
    for cand in (p, CALIB_DIR / str(path_or_name)):
        c = _stem(cand)
        if c.with_name(c.name + ".json").exists() or c.with_name(c.name + ".npz").exists():
            return c
    raise CalibrationError(
        f"`lut` {str(path_or_name)!r} is neither a LUT file (.npz + .json) nor a shipped LUT; "
        f"shipped LUTs: {', '.join(shipped_luts()) or 'none'}"
    )


def _read_pair(path_or_name):
    """Read and verify a LUT file pair; returns (header, arrays)."""
    stem = _resolve(path_or_name)
    json_path = stem.with_name(stem.name + ".json")
    npz_path = stem.with_name(stem.name + ".npz")
    for p in (json_path, npz_path):
        if not p.exists():
            raise CalibrationError(f"LUT file {str(p)!r} is missing (a LUT is a .npz table plus a .json metadata file)")
    try:
        header = json.loads(json_path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"LUT metadata {str(json_path)!r} is not valid JSON (truncated or edited?): {exc}") from None
    if not isinstance(header, dict) or header.get("format") != _FORMAT_TAG:
        raise CalibrationError(f"{str(json_path)!r} is not a startrack LUT file (no `format: {_FORMAT_TAG}`)")
    version = header.get("version")
    if version not in KNOWN_FORMAT_VERSIONS:
        raise CalibrationError(
            f"LUT file {str(json_path)!r} has format `version` {version!r}; this startrack reads versions "
            f"{list(KNOWN_FORMAT_VERSIONS)} (made by a newer startrack?)"
        )
    try:
        raw = npz_path.read_bytes()  # read whole: np.load on a broken file would leave it open
        with np.load(_io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: np.array(z[k]) for k in z.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        raise CalibrationError(f"LUT table {str(npz_path)!r} cannot be read (truncated or corrupt): {exc}") from None
    kind = header.get("kind")
    needed = {"lut": ("true", "measured"), "family": ("true", "measured", "sigma")}.get(kind)
    if needed is None:
        raise CalibrationError(f"LUT file {str(json_path)!r} has unknown `kind` {kind!r}; expected 'lut' or 'family'")
    missing = [k for k in needed if k not in arrays]
    if missing:
        raise CalibrationError(f"LUT table {str(npz_path)!r} lacks array(s) {missing}")
    stored = (header.get("checksum") or {}).get("value")
    if stored != _checksum({k: arrays[k] for k in needed}, header):
        raise CalibrationError(
            f"LUT {str(stem)!r}: checksum mismatch: the table or its metadata was edited, or the .npz and "
            ".json come from different saves; re-create the LUT"
        )
    return header, arrays, stem


def load_lut(path_or_name, *, sigma_psf=None) -> Lut:
    """Read a LUT saved by :meth:`Lut.save`, or a shipped one by name.

    Parameters
    ----------
    path_or_name : str or Path
        A path to ``<name>.npz`` or ``<name>.json`` (or the common stem), or
        the name of a shipped LUT (see :func:`shipped_luts`).
    sigma_psf : float, optional
        For a LUT family (the shipped model LUTs ``cog_roi3`` ...): the PSF
        sigma of the member to return (on the family's grid).

    Returns
    -------
    Lut

    Raises
    ------
    CalibrationError
        Missing, truncated or corrupt files, an unknown format version, a
        checksum mismatch (edited table or metadata), a table that is not
        finite and strictly increasing, or a family without `sigma_psf`.
    """
    header, arrays, stem = _read_pair(path_or_name)
    if header["kind"] == "family":
        fam = _family_from(header, arrays, stem)
        if sigma_psf is None:
            raise CalibrationError(
                f"{str(path_or_name)!r} is a LUT family over sigma_psf {fam.sigma[0]:g}..{fam.sigma[-1]:g}; "
                "pass `sigma_psf` to pick one"
            )
        return fam.lut(sigma_psf)
    meta = dict(header.get("meta") or {})
    meta["version"] = header["version"]
    meta["file"] = str(stem)
    try:
        return Lut(arrays["true"], arrays["measured"], header.get("estimator"), header.get("roi"), meta)
    except (CalibrationError, ParameterError) as exc:
        raise CalibrationError(f"LUT {str(stem)!r} is invalid: {exc}") from None


def _family_from(header, arrays, stem) -> LutFamily:
    meta = dict(header.get("meta") or {})
    meta["version"] = header["version"]
    meta.setdefault("name", stem.name)
    try:
        return LutFamily(arrays["true"], arrays["measured"], arrays["sigma"], header.get("estimator"), header.get("roi"), meta)
    except (CalibrationError, ParameterError) as exc:
        raise CalibrationError(f"LUT family {str(stem)!r} is invalid: {exc}") from None


def load_lut_family(path_or_name) -> LutFamily:
    """Read a LUT family file (e.g. the shipped ``cog_roi3``); see :func:`load_lut`."""
    header, arrays, stem = _read_pair(path_or_name)
    if header["kind"] != "family":
        raise CalibrationError(f"{str(path_or_name)!r} holds a single LUT, not a family; use load_lut")
    return _family_from(header, arrays, stem)


# ---------------------------------------------------------------------------
# model LUT
# ---------------------------------------------------------------------------
def model_lut(
    estimator="cog",
    psf=None,
    roi: int = 3,
    *,
    n_nodes: int = 2001,
    flux_e: float = 1.0,
    n_y_phases: int = 1,
    half_range: float | None = None,
    **settings,
) -> Lut:
    """LUT from the model: the estimator on noise-free ROIs over a grid of phases (Eq. 24, 27).

    Parameters
    ----------
    estimator : str
        Registered estimator name (default ``"cog"``, the paper's Eq. 24;
        also ``"iwcog"``, ``"cog_threshold"``, ... with their settings).
    psf : PSF
        A pixel-integrated PSF (e.g. ``PixelGaussian(0.6)``).
    roi : int
        ROI size k (odd, >= 3).
    n_nodes : int
        Table nodes over x0 in [-half_range, half_range].
    flux_e : float
        Star flux in electrons: the noise-free ROI is ``flux_e * psf.stamp``.
        Scale-invariant estimators (CoG, IWCoG) do not depend on it. A
        thresholded CoG does: its threshold is in electrons (e.g. 3 x read
        noise), so its S-curve is that of a star of `flux_e` electrons; pass
        the flux of the stars the LUT will correct (one LUT per flux class).
    n_y_phases : int
        For estimators whose x estimate depends on y0 (a thresholded CoG is
        not separable): average the x estimate over this many y0 phases at
        the midpoints of equal parts of [-1/2, 1/2]. 1 (default) uses y0 = 0,
        exact for separable estimators (CoG, IWCoG).
    half_range : float, optional
        Half width of the node range in pixels; default k/2 (NOTES.md).
    **settings
        Settings passed to the estimator (``get_centroider(estimator, **settings)``).

    Returns
    -------
    Lut
        ``meta["method"] == "model"``.

    Raises
    ------
    CalibrationError
        The table is not invertible (the message says between which true
        offsets; e.g. a thresholded CoG far from the centre, where all but
        one pixel fall below the threshold), or the estimator returns NaN on
        noise-free ROIs.

    Notes
    -----
    For the CoG and a Gaussian PSF f_lu is strictly increasing for every
    sigma_psf, but its smallest slope falls fast below sigma_psf ~ 0.4
    (0.08 at 0.43, 9e-4 at 0.25, 1e-9 at 0.15 for 3x3), and with it the
    noise amplification of the correction grows (F_broad, Eq. 41). The
    paper's criterion (delta_tot monotonic on [-1/2, 1/2], sigma_psf >=
    ~0.425) is enforced by ``cog_lut``, not here.
    """
    from startrack.registry import get_centroider

    roi = check_odd_roi("roi", roi, minimum=3)
    if psf is None:
        raise CalibrationError("`psf` is required to build a model LUT")
    check_positive("flux_e", flux_e)
    n_nodes = int(n_nodes)
    if n_nodes < 3:
        raise ParameterError(f"`n_nodes` must be an integer >= 3, got {n_nodes!r}")
    n_y = int(n_y_phases)
    if n_y < 1:
        raise ParameterError(f"`n_y_phases` must be an integer >= 1, got {n_y_phases!r}")
    h = roi / 2 if half_range is None else float(check_positive("half_range", half_range))
    x0 = np.linspace(-h, h, n_nodes)
    y0 = (np.arange(n_y) + 0.5) / n_y - 0.5 if n_y > 1 else np.zeros(1)
    est = get_centroider(estimator, **settings)
    xs, ys = np.meshgrid(x0, y0, indexing="ij")  # (n_nodes, n_y)
    stamps = flux_e * psf.stamp(xs.ravel(), ys.ravel(), roi)
    xm = np.asarray(est(stamps), dtype=float)[:, 0].reshape(n_nodes, n_y)
    name = _estimator_name(estimator)
    if not np.all(np.isfinite(xm)):
        bad = x0[~np.isfinite(xm).all(axis=1)]
        raise CalibrationError(
            f"estimator {name!r} returned NaN on noise-free ROIs for true offsets {bad.min():.4g} to {bad.max():.4g} px; "
            "cannot build a model LUT there (reduce `half_range`, or raise `flux_e` for a thresholded estimator)"
        )
    xm = xm.mean(axis=1)
    meta = {
        "psf": psf.describe(),
        "method": "model",
        "n_samples": n_nodes,
        "settings": _settings_meta(
            dict(settings, n_nodes=n_nodes, flux_e=float(flux_e), n_y_phases=n_y, half_range=float(h))
        ),
        "version": LUT_FORMAT_VERSION,
        "created": _now_utc(),
        "startrack_version": _version(),
    }
    i = _first_not_increasing(xm)
    if i is not None:
        raise CalibrationError(
            f"the model LUT of {name!r} for {psf.describe()} in a {roi}x{roi} ROI is not invertible: the measured "
            f"offset does not increase between true offsets {x0[i]:.4g} and {x0[i + 1]:.4g} px "
            f"({xm[i]:.6g} -> {xm[i + 1]:.6g})"
            + ("; the S-curve is flat to rounding there (sigma_psf too small for this ROI)" if name == "cog" else
               "; a smaller `half_range` (the centre pixel is [-0.5, 0.5]) or, for a thresholded estimator, a larger "
               "`flux_e` may help")
        )
    return Lut(x0, xm, name, roi, meta)


# ---------------------------------------------------------------------------
# pooling, isotonic regression
# ---------------------------------------------------------------------------
def pool_axes(offsets) -> np.ndarray:
    """Pool x and y offsets into one 1-D sample: (n, 2) -> (2n,) as [x..., y...]; (n,) stays.

    The LUT is per axis and the same for x and y (separable PSF), so both
    axes are samples of one S-curve.
    """
    a = np.asarray(offsets, dtype=float)
    if a.ndim == 1:
        return a.copy()
    if a.ndim == 2 and a.shape[1] == 2:
        return np.concatenate([a[:, 0], a[:, 1]])
    raise ParameterError(f"offsets must have shape (n, 2) (x, y) or (n,), got {a.shape}")


def isotonic_increasing(y, weights=None):
    """Weighted least-squares non-decreasing fit (pool adjacent violators).

    Parameters
    ----------
    y : array_like of shape (n,)
    weights : array_like of shape (n,), optional
        Positive weights (default 1).

    Returns
    -------
    fit : ndarray (n,)
        The isotonic regression of `y`.
    blocks : ndarray of int (b + 1,)
        Start index of each pooled block (and n at the end); the fit is
        constant on ``fit[blocks[j]:blocks[j + 1]]`` and strictly increasing
        from block to block.

    Notes
    -----
    Pool adjacent violators is inherently sequential, so it loops in Python
    over the n values (n is a number of bins, a few hundred at most).
    """
    y = np.asarray(y, dtype=float)
    w = np.ones_like(y) if weights is None else np.asarray(weights, dtype=float)
    vals, wts, starts = [], [], []
    for i in range(y.size):
        vals.append(y[i])
        wts.append(w[i])
        starts.append(i)
        while len(vals) > 1 and vals[-2] >= vals[-1]:
            v2, w2 = vals.pop(), wts.pop()
            starts.pop()
            wsum = wts[-1] + w2
            vals[-1] = (vals[-1] * wts[-1] + v2 * w2) / wsum
            wts[-1] = wsum
    blocks = np.array(starts + [y.size], dtype=np.int64)
    fit = np.repeat(np.array(vals), np.diff(blocks))
    return fit, blocks


# ---------------------------------------------------------------------------
# measured LUT
# ---------------------------------------------------------------------------
def measured_lut(
    measured,
    truth,
    *,
    estimator: str = "cog",
    roi: int = 3,
    bins: int = 50,
    true_range=(-0.5, 0.5),
    smoothing="spline",
    min_per_bin: int = 20,
    n_nodes: int = 201,
    reversal_sigma: float = 4.0,
    psf=None,
    settings: dict | None = None,
) -> Lut:
    """LUT from measured offsets of stars whose true offsets are known.

    Parameters
    ----------
    measured : array_like of shape (n, 2) or (n,)
        Raw estimator offsets (x, y) from the ROI centre pixel, in pixels
        (before any LUT). x and y are pooled.
    truth : array_like of the same shape
        True offsets of the same stars from the same ROI centre pixel, in pixels.
    estimator : str
        Registry name of the estimator that measured them.
    roi : int
        ROI size k.
    bins : int
        Number of equal bins of true offset over `true_range`.
    true_range : (float, float)
        Range of true offsets in pixels the table covers (default the
        centre pixel, [-1/2, 1/2]; samples outside are dropped and counted).
        Beyond it the table extrapolates linearly.
    smoothing : "spline", "none" or float
        "spline" (default): a cubic smoothing spline of the bias
        z - x0 against x0 through the (isotonic) bin means, weighted by
        their inverse variance, with the smoothing parameter chosen by
        generalised cross-validation (scipy.interpolate.make_smoothing_spline),
        evaluated at `n_nodes` points. A float is that spline's smoothing
        parameter lambda. "none": the isotonic bin means are the nodes.
    min_per_bin : int
        Fewest samples a bin may hold.
    n_nodes : int
        Nodes of the smoothed table.
    reversal_sigma : float
        A decrease of the bin means from one bin to the next larger than
        this many standard errors means the estimator's S-curve itself is not
        monotonic: refused.
    psf : PSF, optional
        The PSF, when known (recorded in the metadata only).
    settings : dict, optional
        The estimator's settings (recorded in the metadata).

    Returns
    -------
    Lut
        ``meta["method"] == "measured"``; ``meta`` also records
        ``n_samples`` (used), ``n_dropped_nan``, ``n_dropped_range``, the
        bins and the smoothing.

    Raises
    ------
    CalibrationError
        Too few samples for the bins (the message says how many are
        needed), or a significant reversal (non-monotonic S-curve: the
        message says where).

    Notes
    -----
    Binning by the *true* offset estimates f_lu(x0) = E[z | x0] (Eq. 27),
    whose inverse is the unbiased correction (Eq. 28); a bin's node is the
    pair (mean x0, mean z) of its samples, so the finite bin width adds no
    bias to first order. Isotonic regression (pool adjacent violators,
    weighted by bin counts) makes the nodes monotonic by construction; pooled
    blocks become single nodes, so the table is strictly increasing.
    """
    roi = check_odd_roi("roi", roi, minimum=3)
    z = pool_axes(measured)
    x = pool_axes(truth)
    if z.shape != x.shape:
        raise ParameterError(f"`measured` and `truth` must have the same shape, got {np.shape(measured)} and {np.shape(truth)}")
    bins = int(bins)
    if bins < 2:
        raise ParameterError(f"`bins` must be an integer >= 2, got {bins!r}")
    min_per_bin = int(min_per_bin)
    if min_per_bin < 2:
        raise ParameterError(f"`min_per_bin` must be an integer >= 2, got {min_per_bin!r}")
    lo, hi = float(true_range[0]), float(true_range[1])
    if not hi > lo:
        raise ParameterError(f"`true_range` must be (low, high) with high > low, got {true_range!r}")
    finite = np.isfinite(z) & np.isfinite(x)
    n_nan = int((~finite).sum())
    z, x = z[finite], x[finite]
    inside = (x >= lo) & (x <= hi)
    n_out = int((~inside).sum())
    z, x = z[inside], x[inside]
    if n_nan:
        log.info("measured_lut: dropped %d NaN offsets (of %d)", n_nan, n_nan + n_out + z.size)
    edges = np.linspace(lo, hi, bins + 1)
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    cnt = np.bincount(idx, minlength=bins)
    if cnt.min() < min_per_bin:
        j = int(np.argmin(cnt))
        need = bins * min_per_bin
        raise CalibrationError(
            f"too few samples for `bins`={bins}: bin [{edges[j]:.4g}, {edges[j + 1]:.4g}] px holds {cnt[j]} "
            f"(fewest of all bins), need >= `min_per_bin`={min_per_bin} in each, i.e. at least {need} samples spread "
            f"uniformly over true offsets {lo:g}..{hi:g} px ({(need + 1) // 2} stars with x and y pooled); got "
            f"{z.size} usable samples ({n_nan} NaN dropped, {n_out} outside `true_range`). Use fewer bins or more stars"
        )
    xb = np.bincount(idx, x, bins) / cnt
    zb = np.bincount(idx, z, bins) / cnt
    var = np.maximum(np.bincount(idx, z * z, bins) / cnt - zb**2, 0.0) * cnt / (cnt - 1)
    se = np.sqrt(var / cnt)
    se = np.maximum(se, 1e-12 + 1e-9 * np.abs(zb))
    # significant reversals: the S-curve itself is not monotonic there
    drop = (zb[:-1] - zb[1:]) / np.hypot(se[:-1], se[1:])
    if np.any(drop > reversal_sigma):
        j = int(np.argmax(drop))
        raise CalibrationError(
            f"measured offsets are not monotonic in the true offset: the bin mean falls from {zb[j]:.5g} px at "
            f"x0 = {xb[j]:.4g} px to {zb[j + 1]:.5g} px at x0 = {xb[j + 1]:.4g} px ({drop[j]:.1f} standard errors); "
            "no invertible LUT exists for this estimator and PSF there"
        )
    fit, blocks = isotonic_increasing(zb, cnt)
    # pooled blocks -> single nodes (count-weighted means): strictly increasing by construction
    bcnt = np.add.reduceat(cnt, blocks[:-1])
    xn = np.add.reduceat(xb * cnt, blocks[:-1]) / bcnt
    zn = fit[blocks[:-1]]
    sen = np.sqrt(1.0 / np.add.reduceat(1.0 / se**2, blocks[:-1]))
    smooth_meta = {"smoothing": smoothing if isinstance(smoothing, str) else float(smoothing)}
    smooth_info = {}
    true_nodes, meas_nodes = xn, zn
    if not (isinstance(smoothing, str) and smoothing == "none"):
        if isinstance(smoothing, str) and smoothing != "spline":
            raise ParameterError(f"`smoothing` must be 'spline', 'none' or a float > 0, got {smoothing!r}")
        if xn.size >= 5:
            from scipy.interpolate import make_smoothing_spline

            lam = None if isinstance(smoothing, str) else float(check_positive("smoothing", smoothing))
            spl = make_smoothing_spline(xn, zn - xn, w=1.0 / sen**2 / np.mean(1.0 / sen**2), lam=lam)
            xs = np.linspace(edges[0], edges[-1], int(n_nodes))
            zs = xs + spl(xs)
            if _first_not_increasing(zs) is None and np.all(np.isfinite(zs)):
                true_nodes, meas_nodes = xs, zs
                resid = (zn - xn - spl(xn)) / sen
                smooth_info["spline_chi2_per_node"] = float(np.mean(resid**2))
            else:  # the smooth curve is flat somewhere: keep the isotonic nodes (monotonic by construction)
                smooth_info["smoothing_fallback"] = "isotonic nodes (smoothed curve not strictly increasing)"
    meta = {
        "psf": psf.describe() if psf is not None else None,
        "method": "measured",
        "n_samples": int(z.size),
        "n_dropped_nan": n_nan,
        "n_dropped_range": n_out,
        "n_pooled_blocks": int(blocks.size - 1),
        "node_se_rms_px": float(np.sqrt(np.mean(se**2))),
        **smooth_info,
        "settings": _settings_meta(
            dict(
                settings or {},
                bins=bins,
                true_range=[lo, hi],
                min_per_bin=min_per_bin,
                n_nodes=int(n_nodes),
                reversal_sigma=float(reversal_sigma),
                **smooth_meta,
            )
        ),
        "version": LUT_FORMAT_VERSION,
        "created": _now_utc(),
        "startrack_version": _version(),
    }
    return Lut(true_nodes, meas_nodes, _estimator_name(estimator), roi, meta)


# ---------------------------------------------------------------------------
# blind LUT
# ---------------------------------------------------------------------------
def blind_lut_rms_theory(n_samples: int, *, symmetric: bool = True) -> float:
    """Expected RMS error (px, over the centre pixel) of a blind LUT from `n_samples` pooled offsets.

    The empirical distribution function F_n of n uniform phases deviates
    from F by a Brownian bridge B(p)/sqrt(n), whose variance averaged over
    p in [0, 1] is 1/6: the RMS phase error is sqrt(1/(6n)). Symmetrising
    (pooling z and -z, valid for a symmetric PSF) cancels the odd modes of
    the bridge's Karhunen-Loeve expansion and leaves 1/24: sqrt(1/(24n)).
    Estimator noise adds a small extra term (see ``notes/readme_calibration.md``).
    """
    n = float(check_positive("n_samples", n_samples))
    return math.sqrt(1.0 / ((24.0 if symmetric else 6.0) * n))


def blind_stars_needed(accuracy_px: float, *, symmetric: bool = True, kind: str = "rms", alpha: float = 0.05) -> int:
    """Stars (x and y pooled: 2 samples each) a blind LUT needs for a given accuracy.

    Parameters
    ----------
    accuracy_px : float
        Target error of the LUT's true-offset map, in pixels.
    symmetric : bool
        The LUT symmetrises the sample (:func:`blind_lut` default).
    kind : "rms", "quantile" or "sup"
        "rms": expected RMS over the centre pixel (:func:`blind_lut_rms_theory`,
        n = 1/(24 eps^2) samples symmetric, 1/(6 eps^2) otherwise). "sup": the
        Dvoretzky-Kiefer-Wolfowitz bound sup |F_n - F| <= eps with probability
        1 - alpha, n = ln(2/alpha) / (2 eps^2) (conservative for the
        symmetrised LUT).

        "quantile": the RMS error over the centre pixel stays below eps with
        probability 1 - alpha. n eps^2 = q, the (1 - alpha) quantile of
        sum_k Z_k^2 / (k pi)^2 (the bridge's Karhunen-Loeve sum; even k only
        when symmetric), by a seeded Monte Carlo of that sum: q = 0.114
        (symmetric) or 0.465 at alpha = 0.05 (a 0.003 px target:
        2315 stars on average, 6430 for 95% confidence).

    Returns
    -------
    int
        Number of stars, ceil(n / 2).
    """
    eps = float(check_positive("accuracy_px", accuracy_px))
    if kind == "rms":
        n = 1.0 / ((24.0 if symmetric else 6.0) * eps**2)
    elif kind == "quantile":
        if not 0 < alpha < 1:
            raise ParameterError(f"`alpha` must be in (0, 1), got {alpha!r}")
        n = _bridge_msq_quantile(1.0 - alpha, symmetric) / eps**2
    elif kind == "sup":
        if not 0 < alpha < 1:
            raise ParameterError(f"`alpha` must be in (0, 1), got {alpha!r}")
        n = math.log(2.0 / alpha) / (2.0 * eps**2)
    else:
        raise ParameterError(f"`kind` must be 'rms', 'quantile' or 'sup', got {kind!r}")
    return int(math.ceil(n / 2.0))


def _bridge_msq_quantile(level: float, symmetric: bool, *, n_draws: int = 100_000, n_terms: int = 40) -> float:
    """Quantile of int_0^1 B(p)^2 dp (B a Brownian bridge; odd modes removed when symmetric), by seeded Monte Carlo.

    int B^2 = sum_k Z_k^2 / (k pi)^2 (Karhunen-Loeve, Z_k iid standard
    normal); terms beyond `n_terms` are replaced by their mean.
    """
    k = np.arange(1, n_terms + 1, dtype=float)
    if symmetric:
        k = k[1::2]  # even k
    lam = 1.0 / (k * np.pi) ** 2
    total = (1.0 / 24.0) if symmetric else (1.0 / 6.0)
    tail = total - lam.sum()
    g = np.random.default_rng(20260101)
    s = np.zeros(n_draws)
    for j in range(0, lam.size, 50):  # in blocks of 50 terms: memory O(n_draws x 50)
        s += (g.standard_normal((n_draws, lam[j:j + 50].size)) ** 2) @ lam[j:j + 50]
    return float(np.quantile(s + tail, level))


def _lin_extrap(x, xp, fp):
    """np.interp with linear extrapolation beyond both ends."""
    out = np.interp(x, xp, fp)
    lo, hi = x < xp[0], x > xp[-1]
    out[lo] = fp[0] + (x[lo] - xp[0]) * (fp[1] - fp[0]) / (xp[1] - xp[0])
    out[hi] = fp[-1] + (x[hi] - xp[-1]) * (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    return out


def _deconvolve_nodes(true_nodes, meas, noise, symmetric, *, iterations: int = 10, damping: float = 0.5):
    """Blind-LUT nodes corrected for Gaussian measurement noise (see :func:`blind_lut`, `noise_px`).

    Fixed-point iteration (inherently sequential, 10 steps): with the
    current S-curve f, the model CDF G(z) = mean_t Phi((z - f(t)) / noise)
    over t uniform in [-1/2, 1/2] gives model quantiles Q(p); f moves by
    half the difference to the measured quantiles. Stops early rather than
    return a table that is not strictly increasing.
    """
    from scipy.special import ndtr

    p = true_nodes + 0.5
    t = np.linspace(-0.5, 0.5, 1001)
    zg = np.linspace(meas[0] - 6 * noise, meas[-1] + 6 * noise, 2001)
    f = meas.copy()
    for _ in range(int(iterations)):
        ft = _lin_extrap(t, true_nodes, f)
        g = ndtr((zg[:, None] - ft[None, :]) / noise).mean(axis=1)
        g = np.maximum.accumulate(g + np.arange(g.size) * 1e-15)  # strictly increasing for the inversion
        nxt = f + damping * (meas - np.interp(p, g, zg))
        if symmetric:
            nxt = 0.5 * (nxt - nxt[::-1])
        if _first_not_increasing(nxt) is not None or not np.all(np.isfinite(nxt)):
            break
        f = nxt
    return f


def _blind_nodes(z_sorted_pool: np.ndarray, p: np.ndarray, symmetric: bool) -> np.ndarray:
    """Measured-offset nodes: quantiles of the (symmetrised) sample at levels p."""
    q = np.quantile(z_sorted_pool, p)
    if symmetric:
        q = 0.5 * (q - q[::-1])  # p symmetric about 1/2: the mean of the quantile functions of z and -z (exactly odd)
    return q


def blind_lut(
    measured,
    *,
    estimator: str = "cog",
    roi: int = 3,
    n_nodes: int | None = None,
    symmetric: bool = True,
    max_abs_offset: float = 1.0,
    min_samples: int | None = None,
    bootstrap: int = 100,
    alpha: float = 0.05,
    rng=None,
    noise_px: float | None = None,
    psf=None,
    settings: dict | None = None,
) -> Lut:
    """LUT without truth, from the distribution of measured offsets of stars at random phases.

    Parameters
    ----------
    measured : array_like of shape (n, 2) or (n,)
        Raw estimator offsets (x, y) from the ROI centre pixel, in pixels,
        of stars whose ROI is centred on their maximum pixel (acquisition)
        or on the pixel holding their predicted position (tracking). x and y
        are pooled.
    estimator : str
        Registry name of the estimator that measured them.
    roi : int
        ROI size k.
    n_nodes : int, optional
        Table nodes: quantile levels p_j = (j + 1/2) / n_nodes, true offsets
        p_j - 1/2; beyond the outermost nodes (+-(1/2 - 1/(2 n_nodes)) px) the
        table extrapolates linearly. Default: one node per 20 usable samples,
        from 11 to 101.
    symmetric : bool
        Pool z and -z (default): for a PSF symmetric under x -> -x the S-curve
        is odd; this divides the error variance of the table by four (see
        :func:`blind_lut_rms_theory`). Set False for asymmetric optics.
    max_abs_offset : float
        Offsets with |z| above this (px) are not from a star in the centre
        pixel (blends, artefacts): dropped and counted.
    min_samples : int, optional
        Fewest usable samples; default max(200, 10 n_nodes).
    bootstrap : int
        Bootstrap replicates for the uncertainty (0: none).
    alpha : float
        Level of the DKW bound reported.
    rng : int, Generator or None
        Randomness of the bootstrap.
    noise_px : float, optional
        Per-axis RMS noise of the raw estimator, px (e.g. from
        ``theory.centroid_error(..., correction="none")`` without its
        systematic part, or a simulation). When given, the noise broadening
        is partly undone: the nodes are corrected by a damped fixed-point
        deconvolution so that f_lu(U) + N(0, noise_px^2), U uniform on
        [-1/2, 1/2], has the measured quantiles. In simulations this removes
        half to two thirds of the edge bias; the rest comes from the soft
        pixel edges of acquisition (wrong-ROI stars), which it does not model.
    psf, settings
        Recorded in the metadata only.

    Returns
    -------
    Lut
        ``meta["method"] == "blind"``; ``meta["uncertainty"]`` holds the
        bootstrap RMS and max standard error of the true-offset map (px),
        the DKW sup bound at `alpha` (px), the theoretical RMS, and the
        per-node bootstrap standard error (``node_se_px``).

    Raises
    ------
    CalibrationError
        Too few samples (the message says how many are needed), or a
        distribution with an atom (identical offsets: the quantile function
        is flat, the table would not be invertible; the message says where).

    Notes
    -----
    With the true phase X0 uniform in [-1/2, 1/2] and a monotonic S-curve
    f_lu, the measured offset Z = f_lu(X0) has CDF F_Z(z) = f_lu^{-1}(z) + 1/2
    (the paper's Eq. 26 integrated, read backwards), so
    f_lu^{-1}(z) = F_Z(z) - 1/2 and the nodes are the sample quantiles:
    (true, measured) = (p - 1/2, Q_n(p)).

    Noise: Z = f_lu(X0) + n, so the measured distribution is that of
    f_lu(X0) convolved with the noise. In the interior the change of the
    CDF is (s^2/2) g'(z), g the density of f_lu(X0), negligible for smooth
    S-curves; at the edges of the centre pixel the density's step is
    smeared over a few s. In acquisition the ROI is centred on the noisy
    maximum pixel, so near the pixel edges some stars are assigned to the
    neighbouring ROI and appear at offsets beyond +-1/2; by symmetry the
    mass that leaves the interval equals the mass that enters from the
    neighbour, so the CDF inside is unbiased and only the outermost nodes
    move (by up to ~0.4 g s). The RMS of that bias over the centre pixel is
    quantified in ``notes/readme_calibration.md``.
    """
    roi = check_odd_roi("roi", roi, minimum=3)
    z = pool_axes(measured)
    n_total = z.size
    finite = np.isfinite(z)
    n_nan = int((~finite).sum())
    z = z[finite]
    check_positive("max_abs_offset", max_abs_offset)
    keep = np.abs(z) <= max_abs_offset
    n_far = int((~keep).sum())
    z = z[keep]
    if n_nodes is None:
        n_nodes = int(np.clip(z.size // 20, 11, 101))
    n_nodes = int(n_nodes)
    if n_nodes < 3:
        raise ParameterError(f"`n_nodes` must be an integer >= 3, got {n_nodes!r}")
    need = max(200, 10 * n_nodes) if min_samples is None else int(min_samples)
    if z.size < need:
        raise CalibrationError(
            f"too few samples for a blind LUT with `n_nodes`={n_nodes}: need at least {need} usable offsets "
            f"({(need + 1) // 2} stars with x and y pooled), got {z.size} of {n_total} ({n_nan} NaN dropped, "
            f"{n_far} with |offset| > `max_abs_offset`={max_abs_offset:g} px dropped). The table's RMS error is about "
            f"sqrt(1/(24 n)) px: {blind_stars_needed(0.003, symmetric=symmetric)} stars for 0.003 px"
        )
    if n_nan:
        log.info("blind_lut: dropped %d NaN offsets (of %d)", n_nan, n_total)
    p = (np.arange(n_nodes) + 0.5) / n_nodes
    true_nodes = p - 0.5
    zs = np.sort(z)
    meas = _blind_nodes(zs, p, symmetric)
    i = _first_not_increasing(meas)
    if i is not None:
        raise CalibrationError(
            f"the distribution of measured offsets has an atom near {meas[i]:.6g} px (quantiles {p[i]:.3f} and "
            f"{p[i + 1]:.3f} are equal, true offsets {true_nodes[i]:.4g} to {true_nodes[i + 1]:.4g} px): the blind "
            "LUT would not be invertible there; are the offsets quantised or from a saturated/flat source?"
        )
    raw_meas = meas
    if noise_px is not None:
        check_positive("noise_px", noise_px)
        meas = _deconvolve_nodes(true_nodes, meas, float(noise_px), symmetric)
    # uncertainty: bootstrap of the true-offset map at the table's (raw) quantile nodes
    unc = {
        "dkw_sup_px": math.sqrt(math.log(2.0 / alpha) / (2.0 * z.size)),
        "alpha": float(alpha),
        "theory_rms_px": blind_lut_rms_theory(z.size, symmetric=symmetric),
    }
    b = int(bootstrap)
    if b > 0:
        gen = np.random.default_rng(rng)
        reps = np.empty((b, n_nodes))
        # one replicate at a time (each is a sort of n values; memory stays O(n))
        for r in range(b):
            zb = np.sort(zs[gen.integers(0, z.size, z.size)])
            qb = _blind_nodes(zb, p, symmetric)
            reps[r] = np.interp(raw_meas, qb, true_nodes)  # the replicate's true offset at our nodes
        node_se = reps.std(axis=0, ddof=1)
        unc.update(
            {
                "bootstrap": b,
                "bootstrap_rms_px": float(np.sqrt(np.mean(node_se**2))),
                "bootstrap_max_px": float(node_se.max()),
                "node_se_px": [round(float(v), 7) for v in node_se],
            }
        )
    meta = {
        "psf": psf.describe() if psf is not None else None,
        "method": "blind",
        "n_samples": int(z.size),
        "n_dropped_nan": n_nan,
        "n_dropped_far": n_far,
        "uncertainty": unc,
        "settings": _settings_meta(
            dict(
                settings or {},
                n_nodes=n_nodes,
                symmetric=bool(symmetric),
                max_abs_offset=float(max_abs_offset),
                min_samples=need,
                bootstrap=b,
                noise_px=None if noise_px is None else float(noise_px),
            )
        ),
        "version": LUT_FORMAT_VERSION,
        "created": _now_utc(),
        "startrack_version": _version(),
    }
    return Lut(true_nodes, meas, _estimator_name(estimator), roi, meta)


# ---------------------------------------------------------------------------
# phase histograms
# ---------------------------------------------------------------------------
def phase_histogram(offsets, bins: int = 20, value_range=(-0.5, 0.5)):
    """Histogram of pooled (x and y) sub-pixel offsets: (counts, edges). NaN and out-of-range values are left out."""
    z = pool_axes(offsets)
    z = z[np.isfinite(z)]
    return np.histogram(z, bins=int(bins), range=value_range)


def uniformity_chi2(offsets, bins: int = 20, value_range=(-0.5, 0.5)) -> dict:
    """Chi-square flatness test of the phase histogram against a uniform distribution.

    An unbiased estimator gives a flat histogram of sub-pixel phases (stars
    at random phases); a biased CoG piles them up near the pixel centre
    (Eq. 26).

    Returns
    -------
    dict
        ``chi2``, ``dof`` (bins - 1), ``p_value`` (upper tail), ``chi2_per_dof``,
        ``n`` (samples in range) and ``counts``.
    """
    from scipy.stats import chi2 as _chi2

    counts, _ = phase_histogram(offsets, bins, value_range)
    n = int(counts.sum())
    if n == 0:
        raise CalibrationError("no offsets inside `value_range`: cannot test flatness")
    e = n / counts.size
    stat = float(((counts - e) ** 2 / e).sum())
    dof = counts.size - 1
    return {
        "chi2": stat,
        "dof": dof,
        "chi2_per_dof": stat / dof,
        "p_value": float(_chi2.sf(stat, dof)),
        "n": n,
        "counts": counts.tolist(),
    }


# ---------------------------------------------------------------------------
# finding a LUT by settings
# ---------------------------------------------------------------------------
_FAMILY_CACHE: dict = {}


def _shipped_family(estimator: str, roi: int):
    name = f"{estimator}_roi{int(roi)}"
    if name in _FAMILY_CACHE:
        return _FAMILY_CACHE[name]
    fam = None
    if (CALIB_DIR / f"{name}.json").exists():
        try:
            fam = load_lut_family(CALIB_DIR / name)
        except CalibrationError as exc:  # a broken shipped file must not stop the model LUT
            log.warning("shipped LUT %s unusable, computing the model LUT instead: %s", name, exc)
    _FAMILY_CACHE[name] = fam
    return fam


def find_lut(estimator: str, psf, roi: int, **settings) -> Lut:
    """The LUT for `estimator`, `psf` and `roi`: a shipped one when it matches, else the model LUT.

    A shipped model LUT (``startrack/calib/<estimator>_roi<k>``) is used
    when the estimator takes no settings, the PSF is a PixelGaussian and its
    sigma lies on the shipped grid (within 1e-9 px); it equals what
    :func:`model_lut` computes (same nodes), so the choice changes nothing but
    time. Results are cached per (estimator, PSF description, roi, settings).
    """
    key = (estimator, repr(sorted(psf.describe().items())), int(roi), repr(sorted(settings.items())))
    lut = _LUT_CACHE.get(key)
    if lut is None:
        desc = psf.describe()
        if not settings and isinstance(estimator, str) and desc.get("type") == "PixelGaussian":
            fam = _shipped_family(estimator, roi)
            if fam is not None and fam.index(desc["sigma"]) is not None:
                lut = fam.lut(desc["sigma"])
        if lut is None:
            lut = model_lut(estimator, psf, roi, **settings)
        _LUT_CACHE[key] = lut
    return lut


_LUT_CACHE: dict = {}
