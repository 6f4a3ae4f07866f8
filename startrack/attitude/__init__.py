"""Star identification (lost in space, tracking), attitude (Wahba's problem) and camera fits.

Our own, self-contained solver: no external plate solver is needed. It turns
centroids (x, y) in pixels into an attitude (RA, Dec, roll in the tetra3
convention of :mod:`startrack.camera`), a refined focal length and one radial
distortion term, with per-star residuals and a false-match probability.

Modules
-------
:mod:`~startrack.attitude.estimation`
    Wahba's problem (weighted SVD) and :func:`solve_attitude` with clipping.
:mod:`~startrack.attitude.reference`
    :class:`ReferenceStars`: the catalogue (BSC to V 6.5) at the frame epoch.
:mod:`~startrack.attitude.starid`
    The pair table and the triangle search on unit vectors.
:mod:`~startrack.attitude.patterns`
    :class:`PatternDatabase`: 4-star patterns keyed by edge ratios, built once and cached on disk.
:mod:`~startrack.attitude.matching`
    Prediction on the frame, :func:`match_stars`, :func:`false_match_probability`.
:mod:`~startrack.attitude.camera_fit`
    :func:`fit_camera` (one frame) and :func:`calibrate_camera` (several frames of one camera).
:mod:`~startrack.attitude.result`
    :class:`SolveResult` and :func:`predict_catalogue`.
:mod:`~startrack.attitude.tracking`
    :func:`track`: from an approximate attitude.
:mod:`~startrack.attitude.identification`
    :func:`identify`: lost in space, with a nominal field of view or without one.

The camera is a :class:`startrack.camera.Camera` with square pixels and
OpenCV's radial term k1 only (``dist_coeffs = (k1, 0, 0, 0)``), principal
point at the frame centre unless calibrated; every ``lens=`` argument and
attribute (``SolveResult.lens``, ``CameraCalibration.lens``) is such a Camera.

The field of view reported is the true angle across the frame width through
the principal point (outer pixel edges), distortion included
(``Camera.fov_deg(distortion=True)``): this is how tetra3 defines its FOV
(its distortion model leaves the horizontal edge fixed).

Joint camera calibration (:func:`calibrate_camera`) fits one focal length,
one k1 and (optionally) a free principal point to several frames; its
``lens`` can be given back to :func:`startrack.pipeline.solve_frame`,
:func:`identify` or :func:`track` (``lens=``): identification through the
calibrated camera, then only the attitude is fitted. With a principal point
off the frame centre, RA/Dec/roll are those of the optical axis through it.

Stellar aberration (up to 20 arcsec annual, nearly a common shift plus a
2e-5 scale change, absorbed by the attitude and the focal length when not
corrected) is corrected on request: :meth:`ReferenceStars.aberrated` moves
the catalogue to its apparent directions (``solve_frame(..., aberration=True)``).
:mod:`~startrack.attitude.wcs` gives a solution's world coordinates (pixel to
RA/Dec and back, a TAN-SIP ``astropy.wcs.WCS``). Not modelled: refraction
(the tetra3 frames were taken from the ground at 40-60 deg altitude: a few
arcsec of differential refraction, partly absorbed by the focal length),
parallax.

References
----------
Wahba, G., "A Least Squares Estimate of Satellite Attitude", SIAM Review 7 (3), 409, 1965.
Markley, F. L., "Attitude Determination using Vector Observations and the
Singular Value Decomposition", J. Astronaut. Sci. 36 (3), 245-258, 1988.
Mortari, D. et al., "The Pyramid Star Identification Technique", Navigation 51 (3), 2004.
"""

from __future__ import annotations

from startrack.attitude.camera_fit import CameraCalibration, calibrate_camera, fit_camera
from startrack.attitude.estimation import solve_attitude, wahba
from startrack.attitude.identification import identify
from startrack.attitude.matching import false_match_probability, local_false_match_probability, match_stars
from startrack.attitude.patterns import PatternDatabase, build_pattern_database, pattern_database
from startrack.attitude.reference import ReferenceStars, reference_stars
from startrack.attitude.result import SolveResult, predict_catalogue
from startrack.attitude.starid import PairTable, pair_table, triangle_candidates
from startrack.attitude.tracking import track

__all__ = ['PairTable', 'pair_table', 'triangle_candidates', 'wahba', 'solve_attitude', 'ReferenceStars',
           'reference_stars', 'SolveResult', 'identify', 'track', 'fit_camera', 'calibrate_camera',
           'CameraCalibration', 'match_stars', 'predict_catalogue', 'false_match_probability',
           'local_false_match_probability', 'PatternDatabase', 'pattern_database', 'build_pattern_database']
