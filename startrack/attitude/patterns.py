"""Star-pattern database: 4-star patterns keyed by their edge ratios, built once and cached on disk.

Patterns
--------
A pattern is four catalogue stars. Its six edges (chords between the unit
vectors) sorted by length, divided by the longest, give five ratios in
[0, 1] that do not depend on the field of view (the scale). Each ratio is
quantised in bins of `bin_width` (default 0.02: 50 bins); the five bin
numbers form one integer key, and the database is the pattern list sorted by
key, so a lookup is a binary search (:meth:`PatternDatabase.lookup`). At
solve time every bin within the ratio tolerance is looked up, so a
measurement near a bin edge is still found.

Which patterns
--------------
The detections a camera sees first are the brightest in its field. The sky
is covered with fields (circles of diameter d, centres on a Fibonacci
lattice spaced d / 4); in each field the `stars_per_field` (default 8)
brightest catalogue stars give all their 4-star combinations (70). This is
repeated for field diameters d from 0.75 x the largest to 0.3 x the
smallest horizontal field of view of `fov_range`, in steps of sqrt(2),
and the patterns are merged (each kept once). With the BSC to V 6.5 and the
default range 5-30 deg this gives about 0.7 million patterns (11 MB) in a
few seconds.

The Yale Bright Star Catalogue to V 6.5 has about 0.2 stars per square
degree: a 5 deg x 3.75 deg field holds 4 on average, fewer than the 6
matches a solution needs, so below about 8 deg of horizontal field of view
(4:3 frame) many attitudes cannot be solved with it whatever the database.

Cache
-----
:func:`pattern_database` keeps one database per (catalogue, magnitude
limit, field-of-view range, bin width, stars per field): in memory, and on
disk under :func:`pattern_cache_dir` (``$STARTRACK_CACHE_DIR`` or
``platformdirs.user_cache_dir("startrack")``, sub-folder ``patterns``).
The catalogue is identified by a checksum of its epoch-free content, never
by the epoch of a frame: proper motion moves the verification stars only,
and a pattern's ratios change by far less than the lookup tolerance. A file
carries its metadata and a SHA-256 checksum of its arrays; one that is
truncated, altered or built for other settings is detected on loading
(:meth:`PatternDatabase.load` raises :class:`~startrack.errors.CatalogError`
saying why) and rebuilt by :func:`pattern_database`. When the cache folder
is not writable the database is built in memory, with a warning.
"""

from __future__ import annotations

__all__ = ["PatternDatabase", "build_pattern_database", "pattern_database", "pattern_cache_dir",
           "cached_pattern_files", "clear_pattern_cache", "edge_ratios", "pattern_keys", "catalog_checksum",
           "check_fov_range",
           "DEFAULT_FOV_RANGE", "FORMAT_VERSION", "EDGES"]

import hashlib
import io
import itertools
import json
import logging
import os
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_positive
from startrack.errors import CatalogError, ParameterError
from startrack.table import atomic_write_bytes

log = logging.getLogger(__name__)

#: default range of horizontal fields of view, degrees
DEFAULT_FOV_RANGE = (5.0, 30.0)
#: version of the file layout; a file of another version is rebuilt
FORMAT_VERSION = 3
#: the six edges of a 4-star pattern, as pairs of its star positions 0..3
EDGES = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])
_MEMORY: dict = {}
_NAMES: dict = {}


def edge_ratios(vectors):
    """The five scale-free edge ratios and the longest edge of 4-star patterns.

    Parameters
    ----------
    vectors : ndarray of shape (m, 4, 3)
        Unit vectors of the four stars of each pattern.

    Returns
    -------
    ratios : ndarray (m, 5)
        The five shorter chords divided by the longest, ascending.
    longest : ndarray (m,)
        The longest chord (a chord of c is an angle of 2 arcsin(c / 2)).
    """
    v = np.asarray(vectors, dtype=float)
    e = np.empty(v.shape[:1] + (6,))
    for k, (i, j) in enumerate(EDGES):
        d = v[:, i] - v[:, j]
        e[:, k] = np.sqrt(np.einsum("ij,ij->i", d, d))
    e.sort(axis=1)
    longest = e[:, 5]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratios = e[:, :5] / longest[:, None]
    return ratios, longest


def pattern_keys(ratios, bin_width: float) -> np.ndarray:
    """Integer keys of edge ratios (m, 5): the bin numbers in base ``ceil(1 / bin_width)``."""
    nb = int(np.ceil(1.0 / bin_width - 1e-9))
    b = np.clip(np.floor(np.asarray(ratios) / bin_width).astype(np.int64), 0, nb - 1)
    return b @ (nb ** np.arange(5, dtype=np.int64))


def _fibonacci_sphere(n: int) -> np.ndarray:
    """n nearly evenly spaced unit vectors (a Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _field_diameters(fov_range) -> list:
    lo, hi = fov_range
    d, out = 0.75 * hi, []
    while d >= 0.3 * lo * (1 - 1e-9):
        out.append(d)
        d /= np.sqrt(2.0)
    return out


class PatternDatabase:
    """4-star patterns of a catalogue sorted by their edge-ratio key.

    Built by :func:`build_pattern_database`; :func:`pattern_database` caches it.

    Attributes
    ----------
    keys : ndarray of int64 (m,)
        Pattern keys (:func:`pattern_keys`), ascending.
    patterns : ndarray of int (m, 4)
        Rows of the catalogue (a :class:`~startrack.attitude.ReferenceStars`) of each pattern's stars.
    longest : ndarray of float32 (m,)
        Longest edge (chord) of each pattern, for a quick scale test.
    meta : dict
        ``catalog_key``, ``n_stars``, ``mag_limit``, ``fov_range`` (deg), ``bin_width``,
        ``stars_per_field``, ``field_diameters_deg``, ``build_time_s``, ``format_version``, ``sha256``.
    path : Path or None
        The file it was loaded from or saved to.
    """

    def __init__(self, keys, patterns, longest, meta: dict, path=None):
        self.keys = np.asarray(keys).astype(np.int64, copy=False)
        self.patterns = np.asarray(patterns)
        self.longest = np.asarray(longest, dtype=np.float32)
        self.meta = dict(meta)
        self.path = None if path is None else Path(path)
        self.meta.setdefault("sha256", self.checksum())

    def __len__(self) -> int:
        return len(self.keys)

    def __repr__(self) -> str:
        lo, hi = self.fov_range
        ml = self.meta.get("mag_limit")
        return (f"PatternDatabase({len(self)} patterns, {self.meta['n_stars']} stars"
                f"{'' if ml is None else f', V <= {ml:g}'}, FOV {lo:g}-{hi:g} deg)")

    @property
    def fov_range(self) -> tuple:
        """(smallest, largest) horizontal field of view it is built for, degrees."""
        lo, hi = self.meta["fov_range"]
        return float(lo), float(hi)

    @property
    def bin_width(self) -> float:
        """Width of an edge-ratio bin."""
        return float(self.meta["bin_width"])

    def _stored(self):
        """The arrays as stored on disk: the narrowest integer types that hold them."""
        kd = "<i4" if len(self.keys) == 0 or self.keys.max() < 2**31 else "<i8"
        pd = "<i2" if int(self.meta["n_stars"]) < 2**15 else "<i4"
        return (np.ascontiguousarray(self.keys, dtype=kd), np.ascontiguousarray(self.patterns, dtype=pd),
                np.ascontiguousarray(self.longest, dtype="<f4"))

    def checksum(self) -> str:
        """SHA-256 of the key, pattern and longest-edge arrays as stored (hex)."""
        return _sha256(*self._stored())

    def lookup(self, keys):
        """Patterns with any of `keys`: (query index, pattern row) pairs, both int64 arrays (in key order).

        One binary search per query in the distinct keys (:meth:`key_index`, half the size of the pattern
        list and in 32 bits where the keys fit), with the queries sorted so the searches stay close in memory.
        """
        q = np.asarray(keys, dtype=np.int64)
        distinct, first, count = self.key_index()
        if len(distinct) == 0 or len(q) == 0:
            e = np.zeros(0, dtype=np.int64)
            return e, e
        order = np.argsort(q, kind="stable")
        qs = q[order]
        if distinct.dtype == np.int32:  # a search in the same type (numpy would convert the whole table)
            qs = np.minimum(np.maximum(qs, -(2**31)), 2**31 - 1).astype(np.int32)
        pos = np.minimum(np.searchsorted(distinct, qs), len(distinct) - 1)
        hit = distinct[pos] == qs
        order, pos = order[hit], pos[hit]
        cnt = count[pos].astype(np.int64)
        total = int(cnt.sum())
        if total == 0:
            e = np.zeros(0, dtype=np.int64)
            return e, e
        qi = np.repeat(order, cnt)
        rows = np.repeat(first[pos].astype(np.int64) - (np.cumsum(cnt) - cnt), cnt) + np.arange(total)
        return qi, rows

    def key_index(self):
        """The distinct keys (ascending), the row of each one's first pattern and its number of patterns.

        Computed on first use (a few ms) and kept; int32 arrays where the values fit, else int64.
        """
        got = self.__dict__.get("_key_index")
        if got is None:
            k = self.keys
            first = np.flatnonzero(np.concatenate([[True], k[1:] != k[:-1]])) if len(k) else np.zeros(0, np.int64)
            count = np.diff(np.append(first, len(k)))
            distinct = k[first]
            small = len(k) < 2**31 and (len(k) == 0 or (k[0] >= -(2**31) and k[-1] < 2**31))
            t = np.int32 if small else np.int64
            got = (distinct.astype(t), first.astype(t), count.astype(t))
            self.__dict__["_key_index"] = got
        return got

    def to_bytes(self) -> bytes:
        """The database as an ``.npz`` file's bytes (arrays and JSON metadata with the checksum)."""
        buf = io.BytesIO()
        keys, patterns, longest = self._stored()
        meta = dict(self.meta, sha256=_sha256(keys, patterns, longest))
        np.savez(buf, keys=keys, patterns=patterns, longest=longest, meta=np.array(json.dumps(meta, sort_keys=True)))
        return buf.getvalue()

    def save(self, path) -> Path:
        """Write the database to `path` (atomically); returns the path."""
        path = Path(path)
        atomic_write_bytes(path, self.to_bytes())
        self.path = path
        return path

    @classmethod
    def load(cls, path, *, expect: dict | None = None) -> PatternDatabase:
        """Read a database file, checking its integrity and, optionally, its settings.

        Parameters
        ----------
        path : str or Path
            An ``.npz`` written by :meth:`save`.
        expect : dict, optional
            Metadata entries that must match (e.g. ``catalog_key``, ``fov_range``).

        Raises
        ------
        CatalogError
            The file is missing, truncated or not a database, its checksum does
            not match its content, or its metadata differ from `expect`.
        """
        path = Path(path)
        try:
            data = path.read_bytes()
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                keys, patterns, longest = z["keys"], z["patterns"], z["longest"]
                meta = json.loads(str(z["meta"]))
        except FileNotFoundError:
            raise CatalogError(f"pattern database {path} does not exist") from None
        except Exception as exc:  # a truncated or foreign file: zipfile, numpy and json all raise their own
            raise CatalogError(f"pattern database {path} is unreadable ({type(exc).__name__}: {exc})") from None
        if meta.get("format_version") != FORMAT_VERSION:
            raise CatalogError(f"pattern database {path} has format version {meta.get('format_version')!r}, "
                               f"this version of startrack reads {FORMAT_VERSION}")
        if keys.ndim != 1 or patterns.shape != (len(keys), 4) or longest.shape != keys.shape:
            raise CatalogError(f"pattern database {path} is damaged: keys {keys.shape}, patterns {patterns.shape}, "
                               f"longest edges {longest.shape}")
        if _sha256(keys, patterns, longest) != meta.get("sha256"):
            raise CatalogError(f"pattern database {path} is damaged or was altered: its checksum does not match "
                               "its content")
        db = cls(keys, patterns, longest, meta, path=path)
        for k, v in (expect or {}).items():
            got = meta.get(k)
            if _norm(got) != _norm(v):
                raise CatalogError(f"pattern database {path} was built for {k}={got!r}, not {v!r}")
        if len(patterns) and (patterns.min() < 0 or patterns.max() >= int(meta["n_stars"])):
            raise CatalogError(f"pattern database {path} refers to stars outside its catalogue of "
                               f"{meta['n_stars']} stars")
        return db


def _sha256(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(str(a.dtype.str).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _norm(v):
    """Metadata values comparable after a JSON round trip (tuples become lists, ints floats)."""
    if isinstance(v, (list, tuple)):
        return [_norm(x) for x in v]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return round(float(v), 9)
    return v


def build_pattern_database(vectors, mag, *, fov_range=DEFAULT_FOV_RANGE, stars_per_field: int = 8,
                           bin_width: float = 0.02, catalog_key: str | None = None,
                           mag_limit: float | None = None) -> PatternDatabase:
    """Build the 4-star pattern database of a catalogue (see the module notes).

    Parameters
    ----------
    vectors : ndarray (n, 3)
        Catalogue unit vectors (ICRS, at the catalogue epoch).
    mag : ndarray (n,)
        Magnitudes (brighter stars make the patterns).
    fov_range : (float, float), optional
        Smallest and largest horizontal field of view served, degrees; default (5, 30).
    stars_per_field : int, optional
        Brightest stars per field that form patterns; default 8 (70 patterns per field).
    bin_width : float, optional
        Edge-ratio bin width; default 0.02.
    catalog_key : str, optional
        An identifier of the catalogue, stored in the metadata (default a checksum of `vectors` and `mag`).
    mag_limit : float, optional
        Faintest magnitude of the catalogue, stored in the metadata.

    Returns
    -------
    PatternDatabase
    """
    t0 = time.perf_counter()
    v = np.asarray(vectors, dtype=float)
    mag = np.asarray(mag, dtype=float)
    lo, hi = _check_fov_range(fov_range)
    check_positive("bin_width", bin_width)
    if not 0.002 <= bin_width <= 0.2:
        raise ParameterError(f"`bin_width` must be in [0.002, 0.2], got {bin_width!r}")
    if int(stars_per_field) != stars_per_field or not 4 <= stars_per_field <= 12:
        raise ParameterError(f"`stars_per_field` must be an integer in [4, 12], got {stars_per_field!r}")
    n = len(v)
    if catalog_key is None:
        catalog_key = catalog_checksum(v, mag)
    diam = _field_diameters((lo, hi))
    quads = [np.zeros(0, dtype=np.int64)]
    if n >= 4:
        tree = cKDTree(v)
        rank = np.empty(n, dtype=np.int64)
        rank[np.argsort(mag, kind="stable")] = np.arange(n)
        N = int(stars_per_field)
        combos = np.array(list(itertools.combinations(range(N), 4)), dtype=np.int64)
        for d in diam:
            d_rad = np.radians(d)
            if n * d_rad**2 / 16.0 < 0.5:  # fewer than half a star per field: no 4-star patterns to speak of
                continue
            spacing = d_rad / 4.0
            n_fields = int(np.ceil(4.0 * np.pi / (spacing**2 * np.sqrt(3.0) / 2.0)))
            centres = _fibonacci_sphere(n_fields)
            chord = 2.0 * np.sin(d_rad / 4.0)
            cnt = tree.query_ball_point(centres, chord, return_length=True)
            sel = centres[cnt >= 4]
            if len(sel) == 0:
                continue
            fields = np.full((len(sel), N), -1, dtype=np.int64)
            for f, members in enumerate(tree.query_ball_point(sel, chord)):
                m = np.asarray(members, dtype=np.int64)
                m = m[np.argsort(rank[m], kind="stable")[:N]]
                fields[f, : len(m)] = m
            # field members are sorted by brightness rank, so each combination is sorted by rank too: encode
            # the ranks (a unique, order-independent name of the four stars) and drop repeats level by level
            nf = np.count_nonzero(fields >= 0, axis=1)
            r = np.where(fields >= 0, rank[np.maximum(fields, 0)], -1)
            for m in range(4, N + 1):
                sub = r[nf == m]
                if len(sub) == 0:
                    continue
                cm = combos[np.all(combos < m, axis=1)]
                q = sub[:, cm].reshape(-1, 4)
                quads.append(np.unique(((q[:, 0] * n + q[:, 1]) * n + q[:, 2]) * n + q[:, 3]))
    code = np.unique(np.concatenate(quads))
    ranked = np.stack([code // n**3, (code // n**2) % n, (code // n) % n, code % n], axis=1) if n else np.zeros(
        (0, 4), dtype=np.int64)
    by_rank = np.argsort(mag, kind="stable")
    pats = np.sort(by_rank[ranked], axis=1).astype(np.int32)
    ratios, longest = edge_ratios(v[pats]) if len(pats) else (np.zeros((0, 5)), np.zeros(0))
    keys = pattern_keys(ratios, bin_width)
    order = np.argsort(keys, kind="stable")
    meta = dict(catalog_key=catalog_key, n_stars=int(n), mag_limit=None if mag_limit is None else float(mag_limit),
                fov_range=[lo, hi], bin_width=float(bin_width), stars_per_field=int(stars_per_field),
                field_diameters_deg=[round(float(x), 6) for x in diam], format_version=FORMAT_VERSION,
                build_time_s=round(time.perf_counter() - t0, 4))
    db = PatternDatabase(keys[order], pats[order], longest[order], meta)
    log.info("built %r in %.2f s", db, meta["build_time_s"])
    return db


def catalog_checksum(vectors, mag) -> str:
    """A short checksum of a catalogue's unit vectors and magnitudes (hex)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vectors, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(mag, dtype="<f8").tobytes())
    return h.hexdigest()[:20]


def check_fov_range(fov_range) -> tuple:
    """`fov_range` as (smallest, largest) horizontal fields of view in degrees, 0.5 <= smallest < largest <= 60;
    ParameterError otherwise."""
    return _check_fov_range(fov_range)


def _check_fov_range(fov_range):
    try:
        lo, hi = (float(x) for x in fov_range)
    except (TypeError, ValueError):
        raise ParameterError(f"`fov_range` must be (smallest, largest) in degrees, got {fov_range!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.5 <= lo < hi <= 60.0):
        raise ParameterError(f"`fov_range` must satisfy 0.5 <= smallest < largest <= 60 degrees, got {fov_range!r}")
    return lo, hi


def pattern_cache_dir() -> Path:
    """Folder of the cached pattern databases: ``$STARTRACK_CACHE_DIR/patterns`` or the user cache folder's."""
    env = os.environ.get("STARTRACK_CACHE_DIR")
    if env:
        return Path(env) / "patterns"
    import platformdirs  # light (stdlib only) and needed only here

    return Path(platformdirs.user_cache_dir("startrack")) / "patterns"


def _settings(catalog_key, n_stars, mag_limit, fov_range, stars_per_field, bin_width) -> dict:
    return dict(catalog_key=catalog_key, n_stars=int(n_stars),
                mag_limit=None if mag_limit is None else float(mag_limit), fov_range=[float(x) for x in fov_range],
                stars_per_field=int(stars_per_field), bin_width=float(bin_width), format_version=FORMAT_VERSION)


def _file_name(settings: dict) -> str:
    h = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]
    lo, hi = settings["fov_range"]
    return f"patterns-fov{lo:g}-{hi:g}-{h}.npz"


def pattern_database(stars, *, fov_range=DEFAULT_FOV_RANGE, stars_per_field: int = 8, bin_width: float = 0.02,
                     cache: bool = True, rebuild: bool = False) -> PatternDatabase:
    """The pattern database of a catalogue: from memory, else from the disk cache, else built (and saved).

    Parameters
    ----------
    stars : ReferenceStars
        The catalogue (its ``catalog_key`` and ``base_vectors``, the positions at the catalogue epoch,
        are used: the frame epoch plays no part).
    fov_range, stars_per_field, bin_width :
        See :func:`build_pattern_database`.
    cache : bool, optional
        Read and write the disk cache (:func:`pattern_cache_dir`); default True.
    rebuild : bool, optional
        Build anew even when a valid database is cached.

    Returns
    -------
    PatternDatabase

    Warns
    -----
    UserWarning
        A cached file is unusable (it is rebuilt), or the cache folder is not writable (the database
        stays in memory).
    """
    lo, hi = _check_fov_range(fov_range)
    ck = (stars.catalog_key, len(stars), stars.mag_limit, lo, hi, stars_per_field, bin_width)
    got = _NAMES.get(ck)  # the settings and file name of a call seen before (a checksum spared per solve)
    if got is None:
        settings = _settings(stars.catalog_key, len(stars), stars.mag_limit, (lo, hi), stars_per_field, bin_width)
        got = _NAMES[ck] = (settings, _file_name(settings))
    settings, name = got
    db = None if rebuild else _MEMORY.get(name)
    if db is not None:
        return db
    path = pattern_cache_dir() / name if cache else None
    if path is not None and not rebuild and path.exists():
        try:
            db = PatternDatabase.load(path, expect=settings)
        except CatalogError as exc:
            warnings.warn(f"{exc}: rebuilding it", stacklevel=2)
    if db is None:
        db = build_pattern_database(stars.base_vectors, stars.mag, fov_range=(lo, hi),
                                    stars_per_field=stars_per_field, bin_width=bin_width,
                                    catalog_key=stars.catalog_key, mag_limit=stars.mag_limit)
        if path is not None:
            try:
                db.save(path)
            except OSError as exc:
                warnings.warn(f"cannot write the pattern database cache {path.parent} ({exc}); using the database "
                              "in memory (it is rebuilt in every process)", stacklevel=2)
    if len(_MEMORY) >= 4:
        _MEMORY.pop(next(iter(_MEMORY)))
    _MEMORY[name] = db
    return db


def cached_pattern_files() -> list:
    """The pattern database files in :func:`pattern_cache_dir`, sorted by name."""
    d = pattern_cache_dir()
    return sorted(d.glob("patterns-*.npz")) if d.is_dir() else []


def clear_pattern_cache(*, disk: bool = True) -> list:
    """Forget the pattern databases held in memory and, with `disk` (default), delete the cached files.

    Returns the paths deleted.
    """
    _MEMORY.clear()
    gone = []
    for p in cached_pattern_files() if disk else []:
        p.unlink()
        gone.append(p)
    return gone
