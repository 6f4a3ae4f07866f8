"""Camera geometry: pixels <-> angles <-> unit vectors, and attitude.

Frames
------
Camera frame: +z along the boresight (out of the lens, towards the sky), +x
towards increasing column, +y towards increasing row (down the image). This
is OpenCV's camera frame; it is right-handed.

Attitude: a rotation matrix ``R`` with ``v_cam = R @ v_icrs`` for unit
vectors; its rows are the camera x, y and z axes in ICRS. It is built from
(RA, Dec, roll) in the tetra3 convention (``shared/data/real/SOURCES.md``):
RA and Dec of the boresight, and roll the angle of celestial north from image
up (towards y = 0), positive counter-clockwise as the image is displayed (row
0 at the top); the sky is not mirrored, so with roll 0 north is up and east
is left. Checked against the published solution of a real tetra3 frame
(``tests/test_camera.py``).

Projection: pinhole, ``x = cx + fx X/Z``, ``y = cy + fy Y/Z``, with focal
lengths in pixels, and optionally OpenCV distortion coefficients (then
``cv2.projectPoints`` / ``cv2.undistortPoints`` do the work).
"""

from __future__ import annotations

__all__ = ['Camera']

import numpy as np

from startrack._validate import check_choice, check_finite, check_frame_shape, check_points, check_positive
from startrack.errors import ParameterError, ShapeError
from startrack.sky.catalog import radec_to_vectors, vectors_to_radec
from startrack.sky.rotations import as_attitude_matrix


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

    Examples
    --------
    >>> cam = Camera(focal_length_mm=35.3, pixel_pitch_um=6.9, shape=(768, 1024))
    >>> round(cam.fx, 3)
    5115.942
    >>> cam = Camera.from_fov(11.425367, (768, 1024))
    >>> round(cam.fov_deg(), 6)
    11.425367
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
        self.shape = check_frame_shape("shape", shape)
        h, w = self.shape
        self.pixel_pitch_um = None if pixel_pitch_um is None else float(check_positive("pixel_pitch_um", pixel_pitch_um))
        if camera_matrix is not None:
            K = np.asarray(camera_matrix, dtype=float)
            if K.shape != (3, 3):
                raise ShapeError(f"`camera_matrix` must be 3x3, got shape {K.shape}")
            check_finite("camera_matrix", K)
            if abs(K[0, 1]) > 1e-12 or np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0:
                raise ParameterError(f"`camera_matrix` must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}")
            fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        else:
            if focal_length_px is not None:
                f = np.atleast_1d(np.asarray(focal_length_px, dtype=float))
                if f.shape not in ((1,), (2,)):
                    raise ShapeError(f"`focal_length_px` must be a number or (fx, fy), got {focal_length_px!r}")
                fx, fy = (f[0], f[0]) if f.size == 1 else (f[0], f[1])
            elif focal_length_mm is not None and pixel_pitch_um is not None:
                check_positive("focal_length_mm", focal_length_mm)
                fx = fy = 1000.0 * float(focal_length_mm) / self.pixel_pitch_um
            else:
                raise ParameterError(
                    "give `focal_length_mm` and `pixel_pitch_um`, or `focal_length_px`, or `camera_matrix` "
                    f"(got focal_length_mm={focal_length_mm!r}, pixel_pitch_um={pixel_pitch_um!r})"
                )
            if principal_point is None:
                cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
            else:
                cx, cy = (float(v) for v in principal_point)
        check_positive("focal_length_px", [fx, fy])
        check_finite("principal_point", [cx, cy])
        self.fx, self.fy, self.cx, self.cy = float(fx), float(fy), float(cx), float(cy)
        if dist_coeffs is not None:
            d = np.asarray(dist_coeffs, dtype=float).ravel()
            if d.size not in (4, 5, 8, 12, 14):
                raise ShapeError(f"`dist_coeffs` must have 4, 5, 8, 12 or 14 elements (OpenCV), got {d.size}")
            check_finite("dist_coeffs", d)
            self.dist_coeffs = None if not np.any(d) else d
        else:
            self.dist_coeffs = None

    # -- constructors and description ------------------------------------
    @classmethod
    def from_fov(cls, fov_deg: float, shape, axis: str = "x", *, pixel_pitch_um=None, **kwargs) -> Camera:
        """Camera of field of view `fov_deg` (degrees) across `axis` of a frame of `shape` (H, W).

        The focal length is f = (N / 2) / tan(fov / 2) pixels, with N = W for
        ``axis='x'`` (the horizontal field of view, as tetra3 gives it) or H
        for ``axis='y'``: the FOV spans the outer pixel edges.
        """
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

    def fov_deg(self, axis: str = "x") -> float:
        """Field of view across the frame's outer pixel edges along `axis` ('x', 'y' or 'diag'), degrees.

        For the pinhole part only (distortion ignored), centred at the principal point.
        """
        check_choice("axis", axis, ("x", "y", "diag"))
        h, w = self.shape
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
        """Camera from :meth:`describe` output."""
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
    def _normalised(self, xy):
        """Undistorted normalised coordinates (X/Z, Y/Z), (n, 2), of pixel positions."""
        xy = check_points("xy", xy, 2, what="(x, y) columns")
        if self.dist_coeffs is None or len(xy) == 0:
            return np.column_stack([(xy[:, 0] - self.cx) / self.fx, (xy[:, 1] - self.cy) / self.fy])
        import cv2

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

    def _from_normalised(self, uv):
        uv = np.asarray(uv, dtype=float)
        if self.dist_coeffs is None or len(uv) == 0:
            return np.column_stack([self.cx + self.fx * uv[:, 0], self.cy + self.fy * uv[:, 1]])
        import cv2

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
        uv = self._normalised(xy)
        v = np.column_stack([uv, np.ones(len(uv))])
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def vectors_to_pixels(self, v) -> np.ndarray:
        """Pixel positions (n, 2) = (x, y) of camera-frame vectors `v` (n, 3); NaN for z <= 0 (behind)."""
        v = np.asarray(v, dtype=float)
        if v.ndim == 1 and v.shape[0] == 3:
            v = v[None, :]
        if v.ndim != 2 or v.shape[1] != 3:
            raise ShapeError(f"`v` must have shape (n, 3), got {v.shape}")
        front = v[:, 2] > 0
        z = np.where(front, v[:, 2], np.nan)
        uv = v[:, :2] / z[:, None]
        return self._from_normalised(uv)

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
        return self._from_normalised(np.tan(phi))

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
