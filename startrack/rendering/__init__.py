"""Synthetic frames: stars, PSF and detector to a frame and its ground-truth table."""

from __future__ import annotations

from .core import (
    psf_from_dict,
    random_stars,
    render,
    render_field,
    render_sky,
    render_sky_field,
    rerender,
    save_render,
    stars_from_catalog,
)

__all__ = ['random_stars', 'render', 'render_sky', 'render_field', 'render_sky_field', 'rerender', 'save_render', 'psf_from_dict', 'stars_from_catalog']
