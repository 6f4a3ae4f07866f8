"""Flag bits of star and centroid results, defined once for the whole project.

A bad star is never dropped: its row is NaN where a value cannot be had and
its ``flags`` column carries one or more of these bits. Combine with ``|`` and
test with ``&``; ``Flag(value)`` prints the names.
"""

from __future__ import annotations

import enum

__all__ = [
    "Flag", "BAD", "BLEND_SUSPECT", "EXCLUDE_SCORING", "EXCLUDE_ATTITUDE", "EXCLUDE_CALIBRATION", "describe",
]


class Flag(enum.IntFlag):
    """Bits of the ``flags`` column (an integer per star)."""

    NONE = 0
    #: the ROI is cut by the frame edge (missing pixels were masked)
    EDGE = 1 << 0
    #: at least one ROI pixel is at or above the saturation level
    SATURATED = 1 << 1
    #: some ROI pixels were masked (NaN / inf / hot / user mask)
    MASKED = 1 << 2
    #: every ROI pixel was masked, or the ROI is all zero
    ALL_MASKED = 1 << 3
    #: the sum of the (kept) ROI pixels is not positive
    NONPOSITIVE_SUM = 1 << 4
    #: an iterative estimator did not converge within its iteration limit
    NOT_CONVERGED = 1 << 5
    #: a fit left the ROI or returned a non-physical value
    FIT_FAILED = 1 << 6
    #: the estimate lies outside the ROI
    LEFT_ROI = 1 << 7
    #: the true star lies wholly outside the frame (truth tables)
    OUTSIDE_FRAME = 1 << 8
    #: a second, resolved source spoils the ROI: another detection or a second significant maximum within
    #: the blend reach (:mod:`startrack.acquire.quality`)
    BLENDED = 1 << 9
    #: the ROI contains a hot pixel (single-pixel spike)
    HOT_PIXEL = 1 << 10
    #: the estimate was corrected with a LUT outside its valid range (extrapolated)
    LUT_EXTRAPOLATED = 1 << 11
    #: the star has no counterpart (truth or catalogue matching)
    UNMATCHED = 1 << 12
    #: a low-significance detection: the SNR of the 3 x 3 pixels around the ROI centre is below the
    #: pipeline's ``min_snr`` (most noise peaks that pass the detection threshold)
    LOW_SNR = 1 << 13
    #: the star is partly outside the frame (truth tables)
    PARTLY_OUTSIDE = 1 << 14
    #: a single PSF of the frame's width does not fit the spot: flux it would not put there, or the broadening
    #: and elongation of an unresolved close pair; also set by a PSF unlike the model (on real optics, most
    #: often far off axis), so it is a warning, not a reason to drop the star
    PSF_MISMATCH = 1 << 15
    #: the star's streak leaves the frame or is cut by its ROI (its length is not shortened)
    STREAK_CUT = 1 << 16
    #: the star touches a known defect pixel (hot, dead or low-response pixel or column, masked map)
    DEFECT = 1 << 17
    #: the star touches a cosmic-ray hit that was rejected
    COSMIC_RAY = 1 << 18


#: bits that make a centroid unusable (its x, y are NaN)
BAD = Flag.ALL_MASKED | Flag.NONPOSITIVE_SUM | Flag.FIT_FAILED

#: a neighbour may shift the centroid: a resolved second source (BLENDED) or an unresolved one (PSF_MISMATCH);
#: stars with neither are within 0.1 px of where they would be alone (``docs/blending.md``)
BLEND_SUSPECT = Flag.BLENDED | Flag.PSF_MISMATCH

#: stars left out of accuracy statistics against truth: unusable, saturated or cut by the edge
EXCLUDE_SCORING = BAD | Flag.SATURATED | Flag.EDGE

#: stars left out of the attitude fit (they may still be matched): also blended, on a hot pixel, touching a known
#: defect or a rejected cosmic-ray hit (their masked pixels were filled from neighbours, so the centroid may be biased)
EXCLUDE_ATTITUDE = EXCLUDE_SCORING | Flag.BLENDED | Flag.HOT_PIXEL | Flag.DEFECT | Flag.COSMIC_RAY

#: stars left out of LUT calibration and PSF-width fits, which need clean spots: also partly masked
EXCLUDE_CALIBRATION = EXCLUDE_ATTITUDE | Flag.MASKED


def describe(value: int) -> str:
    """Return the names of the bits set in `value`, joined by ``|`` ("NONE" for 0)."""
    value = int(value)
    if value == 0:
        return "NONE"
    names = [f.name for f in Flag if f.value and value & f.value]
    return "|".join(names)
