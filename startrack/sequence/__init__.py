"""Sequences of frames and the star-tracker loop: lost in space, then tracking.

================  ================================================================  ============
Tracker           the loop: lost in space, tracking on predicted positions          ``tracker``
TrackResult       one frame's attitude, covariance, rate, mode and reason            ``tracker``
fit_rate          body rate from attitudes by a weighted constant-rate fit           ``rate``
propagate         an attitude carried forward at a constant body rate                ``rate``
render_sequence   a catalogue sequence along a trajectory, written to a directory    ``files``
read_sequence     frames in time order from a directory or a list of files           ``files``
read_trajectory   the true ``trajectory.csv`` of a rendered sequence                 ``files``
track_sequence    a Tracker over a Sequence, with errors against the truth           ``evaluate``
================  ================================================================  ============
"""

from __future__ import annotations

from startrack.sequence.evaluate import track_sequence
from startrack.sequence.files import Sequence, read_sequence, read_trajectory, render_sequence
from startrack.sequence.rate import fit_rate, propagate
from startrack.sequence.tracker import MODES, Tracker, TrackResult

__all__ = ["Tracker", "TrackResult", "MODES", "fit_rate", "propagate", "render_sequence", "read_sequence",
           "read_trajectory", "Sequence", "track_sequence"]
