"""Files: frames (PNG, TIFF, FITS), real camera frames, truth tables, sidecars, other tools' pixel conventions."""

from __future__ import annotations

from .frames import FRAME_SUFFIXES, read_frame, write_frame, to_grey  # noqa: F401
from .files import sidecar_paths, write_sidecar, read_sidecar, write_truth, read_truth  # noqa: F401
from .conventions import to_tetra3_centroids, from_tetra3_centroids, to_fits_pixels, from_fits_pixels  # noqa: F401
from .real import RealFrame, read_real_frame, check_real_frame, inspect_bits, epoch_from_name, SUPPORTED_DTYPES  # noqa: F401

__all__ = ['FRAME_SUFFIXES', 'read_frame', 'write_frame', 'to_grey', 'sidecar_paths', 'write_sidecar', 'read_sidecar', 'write_truth', 'read_truth', 'to_tetra3_centroids', 'from_tetra3_centroids', 'to_fits_pixels', 'from_fits_pixels', 'RealFrame', 'read_real_frame', 'check_real_frame', 'inspect_bits', 'epoch_from_name', 'SUPPORTED_DTYPES']
