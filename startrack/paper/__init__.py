"""Reproduction of the paper's Tables 1-2 and Figs. 3-7: ``reproduce(target, out_dir)``.

:mod:`~startrack.paper.targets` runs the studies of each target and writes its
report, :mod:`~startrack.paper.figures` draws the figures and
:mod:`~startrack.paper.published` holds the paper's numbers and estimator
configurations. ``startrack study reproduce TARGET --out DIR`` and
``scripts/reproduce_paper.py`` call :func:`reproduce`.
"""

from __future__ import annotations

from startrack.paper.targets import TARGETS, reproduce

__all__ = ["TARGETS", "reproduce"]
