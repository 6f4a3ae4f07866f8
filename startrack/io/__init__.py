"""Files: frames (PNG, TIFF, FITS), real camera frames, truth tables, sidecars, other tools' pixel conventions."""

from __future__ import annotations

from startrack.io.conventions import from_fits_pixels, from_tetra3_centroids, to_fits_pixels, to_tetra3_centroids
from startrack.io.files import read_sidecar, read_truth, sidecar_paths, write_sidecar, write_truth
from startrack.io.frames import FRAME_SUFFIXES, read_frame, to_grey, write_frame
from startrack.io.real import (
    SUPPORTED_DTYPES,
    RealFrame,
    check_real_frame,
    epoch_from_name,
    inspect_bits,
    read_real_frame,
)

__all__ = ['FRAME_SUFFIXES', 'read_frame', 'write_frame', 'to_grey', 'sidecar_paths', 'write_sidecar', 'read_sidecar',
           'write_truth', 'read_truth', 'to_tetra3_centroids', 'from_tetra3_centroids', 'to_fits_pixels',
           'from_fits_pixels', 'RealFrame', 'read_real_frame', 'check_real_frame', 'inspect_bits', 'epoch_from_name',
           'SUPPORTED_DTYPES']
