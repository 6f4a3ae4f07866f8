"""The frame pipeline: a detector frame in, a star table (pixels, flux, flags, angles) out; solving frames.

============================  ================================================================  ================
process_frame, ...frames      the frame pipeline as a sequence of named stages                  ``process``
PipelineSettings              its settings, checked once                                        ``settings``
(the stages)                  frame checks, background, centres, ROIs, centroids, angles        ``stages``
(photometry)                  flux, peak and SNR columns                                        ``photometry``
match_to_truth, accuracy      matching to true stars, truth columns, accuracy summary           ``truth``
STAR_COLUMNS, table_records   the star table's columns; rows as JSON records                    ``star_table``
estimate_sigma                PSF width of a frame; ``sigma_psf="auto"`` (``resolve_sigma``)    ``sigma``
solve_stars, solve_frame      star table or frame to attitude                                   ``solve``
measured/blind LUTs           offsets and LUTs from frames and their truth                      ``luts``
compare_estimators            estimators side by side on the same frames                        ``compare``
============================  ================================================================  ================
"""

from __future__ import annotations

from startrack.pipeline.compare import DEMO_ESTIMATORS, compare_estimators
from startrack.pipeline.luts import blind_lut_from_frames, frame_offsets, measured_lut_from_frames, pooled_offsets
from startrack.pipeline.process import process_frame, process_frames
from startrack.pipeline.settings import PipelineSettings
from startrack.pipeline.sigma import estimate_sigma, resolve_sigma
from startrack.pipeline.solve import solve_frame, solve_stars
from startrack.pipeline.star_table import STAR_COLUMNS, table_records
from startrack.pipeline.truth import accuracy, match_to_truth

__all__ = ['process_frame', 'process_frames', 'match_to_truth', 'accuracy', 'table_records', 'STAR_COLUMNS',
           'estimate_sigma', 'frame_offsets', 'pooled_offsets', 'measured_lut_from_frames',
           'blind_lut_from_frames', 'solve_stars', 'solve_frame', 'compare_estimators', 'DEMO_ESTIMATORS',
           'PipelineSettings', 'resolve_sigma']
