"""Synthetic frames: stars, PSF and detector (and camera and attitude) to a frame and its ground-truth table.

Stage 1 of the pipeline.

==================  ===========================================================  ============
random_stars        a random star table (uniform positions, log-uniform fluxes)  ``stars``
stars_from_catalog  catalogue stars projected through a camera, with electrons   ``stars``
mean_signal         the exact mean star image, flux on the frame, edge flags     ``frame``
render              a star table through a PSF and a detector: frame and truth   ``frame``
render_sky          a catalogue field seen by a camera at an attitude            ``skyfield``
render_field        a random field rendered reproducibly from an integer seed    ``fields``
render_sky_field    a catalogue field rendered reproducibly from a seed          ``fields``
rerender            the same frame and truth again from a settings sidecar       ``fields``
save_render         frame, truth CSV and JSON sidecar written beside each other  ``fields``
psf_from_dict       re-exported from :mod:`startrack.psf`                        ``psf``
==================  ===========================================================  ============

The truth table's columns and flags are described in
:mod:`startrack.rendering.frame`. Moving stars (``render(..., smear_px=...)``
for uniform streaks, ``render_sky(..., trajectory=..., exposure=...)`` for a
turning camera with a global or rolling shutter) are integrated along their
paths by :mod:`startrack.rendering.streaks`.
"""

from __future__ import annotations

from startrack.psf import psf_from_dict
from startrack.rendering.fields import render_field, render_sky_field, rerender, save_render
from startrack.rendering.frame import mean_signal, render
from startrack.rendering.skyfield import render_sky
from startrack.rendering.stars import random_stars, stars_from_catalog

__all__ = [
    "random_stars",
    "render",
    "render_sky",
    "render_field",
    "render_sky_field",
    "rerender",
    "save_render",
    "psf_from_dict",
    "stars_from_catalog",
    "mean_signal",
]
