"""Camera geometry: pixels <-> angles <-> unit vectors, and sky projection.

Frames
------
Camera frame: +z along the boresight (out of the lens, towards the sky), +x
towards increasing column, +y towards increasing row (down the image). This
is OpenCV's camera frame; it is right-handed.

Attitude: a rotation matrix ``R`` with ``v_cam = R @ v_icrs`` for unit
vectors; its rows are the camera x, y and z axes in ICRS. It is built from
(RA, Dec, roll) in the tetra3 convention (:mod:`startrack.sky.rotations`):
RA and Dec of the boresight, and roll the angle of celestial north from image
up (towards y = 0), positive counter-clockwise as the image is displayed (row
0 at the top); the sky is not mirrored, so with roll 0 north is up and east
is left. ``tests/camera/test_camera.py`` checks it: against the published
solution of a real tetra3 frame
(``test_catalogue_projection_matches_real_tetra3_frame``: the mirrored roll
puts the catalogue nowhere near the stars) and, for random pointings, the
direction of north on the image (``test_attitude_round_trip_random``).

Projection: pinhole, ``x = cx + fx X/Z``, ``y = cy + fy Y/Z``, with focal
lengths in pixels, and optionally OpenCV distortion coefficients. With only
the radial term k1 non-zero (the model the attitude fit uses,
:mod:`startrack.attitude`) the projection ``x = cx + fx u (1 + k1 r^2)``,
``y = cy + fy v (1 + k1 r^2)`` (u = X/Z, v = Y/Z, r^2 = u^2 + v^2) and its
inverse (Newton's method on the radius) are computed with numpy; other
coefficients go through ``cv2.projectPoints`` / ``cv2.undistortPoints``.

A :class:`Camera` is immutable: :meth:`Camera.replace` returns a changed copy.
"""

from __future__ import annotations

__all__ = ['Camera']

import math

import cv2
import numpy as np

from startrack._validate import as_real, check_choice, check_finite, check_frame_shape, check_points, check_positive
from startrack.errors import ParameterError, ShapeError
from startrack.sky.catalog import angular_separation, radec_to_vectors, vectors_to_radec
from startrack.sky.rotations import as_attitude_matrix

#: the keywords of :meth:`Camera.replace`
_REPLACEABLE = frozenset({"shape", "focal_length_px", "principal_point", "cx", "cy", "k1", "dist_coeffs",
                          "pixel_pitch_um"})


def _real_pair(name: str, value) -> tuple:
    """Two floats from a pair; ParameterError naming `name` otherwise (finiteness is checked by the caller)."""
    arr = as_real(name, value, copy=True)
    if arr.shape != (2,):
        raise ParameterError(f"`{name}` must be a pair of numbers, got {value!r}")
    return float(arr[0]), float(arr[1])


def _focal_pair(value):
    """(fx, fy) of a focal length in pixels given as a number or a pair (not yet checked to be > 0)."""
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value), float(value)
    f = np.atleast_1d(as_real("focal_length_px", value, copy=True))
    if f.shape not in ((1,), (2,)):
        raise ShapeError(f"`focal_length_px` must be a number or (fx, fy), got {value!r}")
    return (float(f[0]), float(f[0])) if f.size == 1 else (float(f[0]), float(f[1]))


def _dist_coeffs(value):
    """OpenCV distortion coefficients as a read-only float array, or None when absent or all zero."""
    if value is None:
        return None
    d = as_real("dist_coeffs", value, copy=True).ravel()
    if d.size not in (4, 5, 8, 12, 14):
        raise ShapeError(f"`dist_coeffs` must have 4, 5, 8, 12 or 14 elements (OpenCV), got {d.size}")
    check_finite("dist_coeffs", d)
    if not np.count_nonzero(d):
        return None
    d.flags.writeable = False
    return d


def _derive(fields: dict) -> None:
    """Set the derived entries of a Camera's attribute dict: k1 and whether k1 is the only distortion term."""
    d = fields["dist_coeffs"]
    fields["_k1"] = 0.0 if d is None else float(d[0])
    fields["_radial"] = d is None or not np.count_nonzero(d[1:])


def _finite_float(name: str, value) -> float:
    """`value` as a float; ParameterError naming `name` unless finite (a fast path for scalars)."""
    if isinstance(value, (float, int, np.floating, np.integer)):
        x = float(value)
    else:
        arr = as_real(name, value, copy=True)
        if arr.ndim != 0:
            raise ParameterError(f"`{name}` must be a single number, got {value!r}")
        x = float(arr)
    if not math.isfinite(x):
        check_finite(name, x)
    return x


class Camera:
    """A pinhole camera with square (or rectangular) pixels and optional OpenCV distortion.

    Parameters
    ----------
    focal_length_mm : float, optional
        Focal length, mm. With `pixel_pitch_um` it gives the focal length in
        pixels f = 1000 focal_length_mm / pixel_pitch_um.
    pixel_pitch_um : float, optional
        Pixel pitch, micrometres.
    shape : (int, int)
        Frame shape (H, W), pixels.
    focal_length_px : float or (float, float), optional
        Focal length in pixels (fx, or (fx, fy)); instead of mm and pitch.
    principal_point : (float, float), optional
        (cx, cy) in pixels; default the frame centre ((W - 1)/2, (H - 1)/2).
    camera_matrix : array_like (3, 3), optional
        OpenCV camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; sets the
        focal lengths and principal point (overrides the three above).
    dist_coeffs : array_like, optional
        OpenCV distortion coefficients (k1, k2, p1, p2[, k3[, ...]]).

    Notes
    -----
    Internally everything is in pixels: fx, fy, cx, cy. The angles of a pixel
    are phi_x = atan((x - cx)/fx) = atan((x - cx) p / f), phi_y likewise
    (p the pitch, f the focal length in the same units).

    The camera is immutable (its attributes cannot be set; `dist_coeffs` is a
    read-only array) and compares equal to a camera with the same parameters.
    :meth:`replace` gives a changed copy; :attr:`k1` is the radial term
    ``dist_coeffs[0]``.

    Examples
    --------
    >>> cam = Camera(focal_length_mm=35.3, pixel_pitch_um=6.9, shape=(768, 1024))
    >>> round(cam.fx, 3)
    5115.942
    >>> cam = Camera.from_fov(11.425367, (768, 1024))
    >>> round(cam.fov_deg(), 6)
    11.425367
    >>> cam.replace(k1=0.05).dist_coeffs.tolist()
    [0.05, 0.0, 0.0, 0.0]
    """

    def __init__(
        self,
        focal_length_mm=None,
        pixel_pitch_um=None,
        shape=None,
        *,
        focal_length_px=None,
        principal_point=None,
        camera_matrix=None,
        dist_coeffs=None,
    ):
        if shape is None:
            raise ParameterError("`shape` (H, W) is required, got None")
        shape = check_frame_shape("shape", shape)
        h, w = shape
        pitch = None if pixel_pitch_um is None else _finite_float("pixel_pitch_um", pixel_pitch_um)
        if pitch is not None:
            check_positive("pixel_pitch_um", pitch)
        if camera_matrix is not None:
            K = as_real("camera_matrix", camera_matrix, copy=True)
            if K.shape != (3, 3):
                raise ShapeError(f"`camera_matrix` must be 3x3, got shape {K.shape}")
            check_finite("camera_matrix", K)
            if abs(K[0, 1]) > 1e-12 or np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0:
                raise ParameterError(f"`camera_matrix` must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}")
            fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        else:
            if focal_length_px is not None:
                fx, fy = _focal_pair(focal_length_px)
            elif focal_length_mm is not None and pixel_pitch_um is not None:
                fmm = _finite_float("focal_length_mm", focal_length_mm)
                check_positive("focal_length_mm", fmm)
                fx = fy = 1000.0 * fmm / pitch
            else:
                raise ParameterError(
                    "give `focal_length_mm` and `pixel_pitch_um`, or `focal_length_px`, or `camera_matrix` "
                    f"(got focal_length_mm={focal_length_mm!r}, pixel_pitch_um={pixel_pitch_um!r})"
                )
            if principal_point is None:
                cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
            else:
                cx, cy = _real_pair("principal_point", principal_point)
        check_positive("focal_length_px", [fx, fy])
        check_finite("principal_point", [cx, cy])
        self._set(shape, pitch, float(fx), float(fy), float(cx), float(cy), _dist_coeffs(dist_coeffs))

    def _set(self, shape, pixel_pitch_um, fx, fy, cx, cy, dist_coeffs):
        """Store the (checked) parameters, once."""
        f = self.__dict__
        f.update(shape=shape, pixel_pitch_um=pixel_pitch_um, fx=fx, fy=fy, cx=cx, cy=cy, dist_coeffs=dist_coeffs)
        _derive(f)

    def __setattr__(self, name, value):
        raise AttributeError(f"a Camera is immutable: use camera.replace({name}=...) for a changed copy")

    def __delattr__(self, name):
        raise AttributeError("a Camera is immutable")

    def _key(self) -> tuple:
        d = None if self.dist_coeffs is None else tuple(self.dist_coeffs.tolist())
        return (self.shape, self.fx, self.fy, self.cx, self.cy, self.pixel_pitch_um, d)

    def __eq__(self, other):
        if not isinstance(other, Camera):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self):
        return hash(self._key())

    @property
    def k1(self) -> float:
        """The radial distortion term (OpenCV k1, ``dist_coeffs[0]``; 0 without distortion), dimensionless."""
        return self._k1

    def replace(self, **changes) -> Camera:
        """A copy of this camera with some parameters changed (a Camera itself never changes).

        Parameters
        ----------
        **changes
            Any of ``focal_length_px`` (a number sets fx = fy, or (fx, fy)),
            ``principal_point`` (cx, cy) or ``cx`` / ``cy`` alone (px), ``k1``
            (the radial term; the other distortion coefficients are kept),
            ``dist_coeffs``, ``shape`` (H, W) and ``pixel_pitch_um``, checked
            as by the constructor.

        Returns
        -------
        Camera

        Raises
        ------
        TypeError
            An unknown keyword.
        ParameterError, ShapeError
            A value the constructor would refuse.

        Examples
        --------
        >>> cam = Camera.from_fov(10.0, (480, 640)).replace(focal_length_px=3700.0, cx=320.5)
        >>> (cam.fx, cam.fy, cam.cx, cam.cy)
        (3700.0, 3700.0, 320.5, 239.5)
        """
        if not changes.keys() <= _REPLACEABLE:
            unknown = sorted(set(changes) - _REPLACEABLE)
            raise TypeError(f"Camera.replace() got unexpected keyword(s) {unknown}; it takes {sorted(_REPLACEABLE)}")
        if "principal_point" in changes and ("cx" in changes or "cy" in changes):
            raise ParameterError("give `principal_point` or `cx` / `cy`, not both")
        new = object.__new__(Camera)
        f = new.__dict__
        f.update(self.__dict__)
        f.pop("_half_diagonal", None)  # cached by half_diagonal(); recomputed for the changed camera
        for key, value in changes.items():
            if key == "focal_length_px":
                fx, fy = _focal_pair(value)
                if not (fx > 0 and fy > 0 and math.isfinite(fx) and math.isfinite(fy)):
                    check_positive("focal_length_px", [fx, fy])
                f["fx"], f["fy"] = fx, fy
            elif key in ("cx", "cy"):
                f[key] = _finite_float(key, value)
            elif key == "principal_point":
                cx, cy = _real_pair("principal_point", value)
                check_finite("principal_point", [cx, cy])
                f["cx"], f["cy"] = cx, cy
            elif key == "shape":
                f["shape"] = check_frame_shape("shape", value)
            elif key == "pixel_pitch_um":
                f["pixel_pitch_um"] = None if value is None else float(
                    check_positive("pixel_pitch_um", _finite_float("pixel_pitch_um", value)))
        if "dist_coeffs" in changes:
            f["dist_coeffs"] = _dist_coeffs(changes["dist_coeffs"])
        if "k1" in changes:  # after dist_coeffs: k1 replaces their first element
            k1 = _finite_float("k1", changes["k1"])
            d = f["dist_coeffs"]
            d = np.array([k1, 0.0, 0.0, 0.0]) if d is None else d.copy()
            d[0] = k1
            if k1 == 0.0 and not np.count_nonzero(d):
                d = None
            else:
                d.flags.writeable = False
            f["dist_coeffs"] = d
        if "dist_coeffs" in changes or "k1" in changes:
            _derive(f)
        return new

    # -- constructors and description ------------------------------------
    @classmethod
    def from_fov(cls, fov_deg: float, shape, axis: str = "x", *, pixel_pitch_um=None, **kwargs) -> Camera:
        """Camera of field of view `fov_deg` (degrees) across `axis` of a frame of `shape` (H, W).

        The focal length is f = (N / 2) / tan(fov / 2) pixels, with N = W for
        ``axis='x'`` (the horizontal field of view, as tetra3 gives it) or H
        for ``axis='y'``: the FOV spans the outer pixel edges.
        """
        fov_deg = _finite_float("fov_deg", fov_deg)
        check_positive("fov_deg", fov_deg)
        if fov_deg >= 180:
            raise ParameterError(f"`fov_deg` must be < 180 for a pinhole camera, got {fov_deg!r}")
        check_choice("axis", axis, ("x", "y"))
        h, w = check_frame_shape("shape", shape)
        n = w if axis == "x" else h
        f = (n / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
        return cls(shape=(h, w), focal_length_px=f, pixel_pitch_um=pixel_pitch_um, **kwargs)

    @property
    def camera_matrix(self) -> np.ndarray:
        """OpenCV camera matrix (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def focal_length_px(self) -> float:
        """Focal length in pixels (fx; fy if it differs is in ``self.fy``)."""
        return self.fx

    @property
    def focal_length_mm(self):
        """Focal length in mm, or None when the pixel pitch is unknown."""
        return None if self.pixel_pitch_um is None else self.fx * self.pixel_pitch_um / 1000.0

    @property
    def principal_point(self) -> tuple:
        """(cx, cy) in pixels."""
        return (self.cx, self.cy)

    def fov_deg(self, axis: str = "x", *, distortion: bool = False) -> float:
        """Field of view across the frame's outer pixel edges along `axis` ('x', 'y' or 'diag'), degrees.

        Parameters
        ----------
        axis : {'x', 'y', 'diag'}
            Across the width, the height or corner to corner.
        distortion : bool, optional
            False (default): the pinhole part only (distortion ignored),
            centred at the principal point. True: the true angle between the
            rays of the two outer edges, distortion included, through the
            principal point (pixels (-0.5, cy) and (W - 0.5, cy) for 'x',
            (cx, -0.5) and (cx, H - 0.5) for 'y'; opposite corners for
            'diag'). This is how tetra3 defines its field of view, and what
            :class:`startrack.attitude.SolveResult` reports. Without
            distortion coefficients the two agree.
        """
        check_choice("axis", axis, ("x", "y", "diag"))
        h, w = self.shape
        if distortion:
            edges = {"x": [[-0.5, self.cy], [w - 0.5, self.cy]], "y": [[self.cx, -0.5], [self.cx, h - 0.5]],
                     "diag": [[-0.5, -0.5], [w - 0.5, h - 0.5]]}[axis]
            v = self.pixels_to_vectors(np.array(edges))
            return float(np.degrees(angular_separation(v[0], v[1])))
        if axis == "diag":
            xy = np.array([[-0.5, -0.5], [w - 0.5, h - 0.5]])
            v = np.column_stack([(xy[:, 0] - self.cx) / self.fx, (xy[:, 1] - self.cy) / self.fy, np.ones(2)])
            v /= np.linalg.norm(v, axis=1, keepdims=True)
            return float(np.degrees(np.arccos(np.clip(v[0] @ v[1], -1, 1))))
        if axis == "x":
            lo, hi, c, f = -0.5, w - 0.5, self.cx, self.fx
        else:
            lo, hi, c, f = -0.5, h - 0.5, self.cy, self.fy
        return float(np.degrees(np.arctan((hi - c) / f) - np.arctan((lo - c) / f)))

    def half_diagonal(self) -> float:
        """Largest angle between the optical axis and a frame corner (outer pixel edges, with distortion), radians.

        Computed once per camera (a camera never changes) and cached.
        """
        hd = self.__dict__.get("_half_diagonal")
        if hd is not None:
            return hd
        if self._radial:
            hd = self._half_diagonal_radial()
        if hd is None:
            h, w = self.shape
            corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
            v = self.pixels_to_vectors(corners)
            hd = float(np.max(np.arccos(np.clip(v[:, 2], -1, 1))))
        self.__dict__["_half_diagonal"] = hd
        return hd

    def _half_diagonal_radial(self):
        """:meth:`half_diagonal` without distortion or with k1 alone, in scalar arithmetic (the same Newton
        iteration as :meth:`_undistort`); None where it does not converge (then the general path decides)."""
        h, w = self.shape
        k1 = self._k1
        best = 0.0
        for x in (-0.5, w - 0.5):
            for y in (-0.5, h - 0.5):
                rd = math.hypot((x - self.cx) / self.fx, (y - self.cy) / self.fy)
                ru = rd
                if k1 != 0.0:
                    for _ in range(8):
                        g = ru * (1.0 + k1 * ru * ru) - rd
                        ru = ru - g / (1.0 + 3.0 * k1 * ru * ru)
                    if not abs(g) <= 1e-10 * (1.0 + rd):
                        return None
                best = max(best, math.atan(ru))
        return best

    def plate_scale_arcsec(self) -> float:
        """Angular size of one pixel at the principal point, arcsec / px (206264.8 / fx)."""
        return float(np.degrees(1.0 / self.fx) * 3600.0)

    def describe(self) -> dict:
        """JSON-serialisable description (inverse: :meth:`from_dict`)."""
        return {
            "type": "Camera",
            "shape": list(self.shape),
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "pixel_pitch_um": self.pixel_pitch_um,
            "dist_coeffs": None if self.dist_coeffs is None else self.dist_coeffs.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Camera:
        """Camera from :meth:`describe` output; ParameterError for anything else (not a dict, keys missing)."""
        if not isinstance(d, dict):
            raise ParameterError(f"a camera description must be a dict, got {type(d).__name__}")
        missing = [k for k in ("shape", "fx", "fy", "cx", "cy") if k not in d]
        if missing:
            raise ParameterError(f"the camera description lacks {missing}; it has {sorted(d)}")
        return cls(
            shape=d["shape"],
            focal_length_px=(d["fx"], d["fy"]),
            principal_point=(d["cx"], d["cy"]),
            pixel_pitch_um=d.get("pixel_pitch_um"),
            dist_coeffs=d.get("dist_coeffs"),
        )

    def __repr__(self):
        extra = "" if self.dist_coeffs is None else f", dist_coeffs={self.dist_coeffs.tolist()}"
        return (
            f"Camera(shape={self.shape}, fx={self.fx:.6g}, fy={self.fy:.6g}, cx={self.cx:.6g}, "
            f"cy={self.cy:.6g}, fov_x={self.fov_deg():.6g} deg{extra})"
        )

    # -- normalised image coordinates ---------------------------------------
    def _undistort(self, xy):
        """Undistorted normalised coordinates u = X/Z, v = Y/Z (two (n,) arrays) of checked pixel positions (n, 2)."""
        ud = (xy[:, 0] - self.cx) / self.fx
        vd = (xy[:, 1] - self.cy) / self.fy
        if self.dist_coeffs is None or len(xy) == 0:
            return ud, vd
        if not self._radial:
            uv = self._undistort_opencv(xy)
            return uv[:, 0], uv[:, 1]
        # k1 only: r_u (1 + k1 r_u^2) = r_d by Newton's method from r_u = r_d. The cubic is convex (k1 > 0) or
        # concave (k1 < 0) in r_u > 0, so the iteration approaches the root from one side and stays on its branch.
        k1 = self._k1
        rd = np.hypot(ud, vd)
        ru = rd.copy()
        for _ in range(8):
            g = ru * (1.0 + k1 * ru * ru) - rd
            ru = ru - g / (1.0 + 3.0 * k1 * ru * ru)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(rd > 0, ru / rd, 1.0)
            # not converged (|g| is the residual before the last, quadratically convergent, step): no root where a
            # negative k1 folds the radius back (r_d beyond the cubic's maximum). OpenCV's iteration decides those rows.
            bad = ~(np.abs(g) <= 1e-10 * (1.0 + rd))
        u, v = ud * s, vd * s
        if bad.any():
            uv = self._undistort_opencv(xy[bad])
            u[bad], v[bad] = uv[:, 0], uv[:, 1]
        return u, v

    def _undistort_opencv(self, xy):
        """Undistorted normalised coordinates of pixel positions (n, 2) by ``cv2.undistortPoints``; NaN stays NaN."""
        out = np.full(xy.shape, np.nan)
        ok = np.all(np.isfinite(xy), axis=1)
        if ok.any():
            # iterative undistortion; criteria tight enough for 1e-9 px round trips
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
            und = cv2.undistortPoints(
                xy[ok].reshape(-1, 1, 2), self.camera_matrix, self.dist_coeffs, None, None, None, crit
            )
            out[ok] = und.reshape(-1, 2)
        return out

    def _normalised(self, xy):
        """Undistorted normalised coordinates (X/Z, Y/Z), (n, 2), of pixel positions."""
        xy = check_points("xy", xy, 2, what="(x, y) columns")
        return np.column_stack(self._undistort(xy))

    def _distort(self, u, v):
        """Pixel positions (n, 2) of undistorted normalised coordinates u = X/Z, v = Y/Z ((n,) arrays)."""
        if self.dist_coeffs is None or len(u) == 0:
            return np.column_stack([self.cx + self.fx * u, self.cy + self.fy * v])
        if self._radial:
            d = 1.0 + self._k1 * (u * u + v * v)
            return np.column_stack([self.cx + self.fx * u * d, self.cy + self.fy * v * d])
        uv = np.column_stack([u, v])
        out = np.full(uv.shape, np.nan)
        ok = np.all(np.isfinite(uv), axis=1)
        if ok.any():
            pts = np.column_stack([uv[ok], np.ones(ok.sum())]).reshape(-1, 1, 3)
            proj, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.camera_matrix, self.dist_coeffs)
            out[ok] = proj.reshape(-1, 2)
        return out

    # -- pixels <-> vectors --------------------------------------------------
    def pixels_to_vectors(self, xy) -> np.ndarray:
        """Unit vectors (n, 3) in the camera frame of pixel positions `xy` (n, 2) = (x, y) px."""
        xy = check_points("xy", xy, 2, what="(x, y) columns")
        u, v = self._undistort(xy)
        vec = np.column_stack([u, v, np.ones(len(u))])
        return vec / np.linalg.norm(vec, axis=1, keepdims=True)

    def vectors_to_pixels(self, v) -> np.ndarray:
        """Pixel positions (n, 2) = (x, y) of camera-frame vectors `v` (n, 3); NaN for z <= 0 (behind)."""
        v = np.asarray(v, dtype=float)
        if v.ndim == 1 and v.shape[0] == 3:
            v = v[None, :]
        if v.ndim != 2 or v.shape[1] != 3:
            raise ShapeError(f"`v` must have shape (n, 3), got {v.shape}")
        z = np.where(v[:, 2] > 0, v[:, 2], np.nan)
        return self._distort(v[:, 0] / z, v[:, 1] / z)

    # -- pixels <-> angles ------------------------------------------------------
    def pixels_to_angles(self, xy) -> np.ndarray:
        """Angles (n, 2) = (phi_x, phi_y), radians, of pixel positions (n, 2).

        phi_x = atan((x - cx) p / f) = atan((x - cx)/fx) (after undistortion),
        phi_y likewise: the angles of the ray's projections on the x-z and y-z
        planes.
        """
        return np.arctan(self._normalised(xy))

    def angles_to_pixels(self, phi) -> np.ndarray:
        """Pixel positions (n, 2) of angles (n, 2) = (phi_x, phi_y), radians, |phi| < pi/2."""
        phi = check_points("phi", phi, 2, what="(phi_x, phi_y) columns")
        t = np.tan(phi)
        return self._distort(t[:, 0], t[:, 1])

    def angle_between(self, xy1, xy2) -> np.ndarray:
        """Angle (n,), radians, between the rays of pixel positions `xy1` and `xy2` (each (n, 2))."""
        a = self.pixels_to_vectors(xy1)
        b = self.pixels_to_vectors(xy2)
        return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))

    # -- sky ----------------------------------------------------------------------
    def contains(self, xy, margin: float = 0.0) -> np.ndarray:
        """Bool (n,): pixel positions inside the frame (centre within [-0.5 + margin, N - 0.5 - margin])."""
        xy = check_points("xy", xy, 2, what="(x, y) columns")
        h, w = self.shape
        with np.errstate(invalid="ignore"):
            return (
                (xy[:, 0] >= -0.5 + margin)
                & (xy[:, 0] <= w - 0.5 - margin)
                & (xy[:, 1] >= -0.5 + margin)
                & (xy[:, 1] <= h - 0.5 - margin)
            )

    def project(self, ra, dec, attitude, *, margin: float = 0.0):
        """Project sky directions to pixels.

        Parameters
        ----------
        ra, dec : array_like of shape (n,)
            Directions, radians (ICRS/J2000).
        attitude : ndarray (3, 3), quaternion (4,), (ra_deg, dec_deg, roll_deg) or dict
            See :func:`as_attitude_matrix`; ``v_cam = R @ v_icrs``.
        margin : float, optional
            Pixels a position must be inside the frame edge to count as on it.

        Returns
        -------
        xy : ndarray of shape (n, 2)
            (x, y) pixel positions; NaN for directions behind the camera.
        on_frame : ndarray of bool, shape (n,)
            True where the position lands on the frame. With distortion,
            directions far outside the field (undistorted radius beyond 1.2
            times that of the frame corners) are never on the frame, even
            where the distortion polynomial folds them back onto it.
        """
        R = as_attitude_matrix(attitude)
        v = radec_to_vectors(ra, dec) @ R.T
        xy = self.vectors_to_pixels(v)
        on = self.contains(xy, margin) & np.all(np.isfinite(xy), axis=1)
        if self.dist_coeffs is not None and on.any():
            # polynomial distortion folds far off-axis directions back into the frame: keep only
            # directions whose undistorted radius is within reach of the frame's own (corners + 20%)
            h, w = self.shape
            m = max(0.0, -float(margin)) + 1.0
            corners = np.array([[-m, -m], [w - 1 + m, -m], [-m, h - 1 + m], [w - 1 + m, h - 1 + m]])
            r_max = np.nanmax(np.hypot(*self._normalised(corners).T))
            with np.errstate(invalid="ignore", divide="ignore"):
                r = np.hypot(v[:, 0], v[:, 1]) / v[:, 2]
            on &= r <= 1.2 * r_max
        return xy, on

    def pixels_to_radec(self, xy, attitude):
        """(ra, dec), radians, of pixel positions (n, 2) under `attitude`."""
        R = as_attitude_matrix(attitude)
        return vectors_to_radec(self.pixels_to_vectors(xy) @ R)
