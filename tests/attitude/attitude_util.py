"""Synthetic star fields and matched-star frames shared by the attitude tests."""

from __future__ import annotations

import numpy as np

from startrack.attitude.matching import predict_stars
from startrack.camera import Camera
from startrack.sky.rotations import attitude_matrix

SHAPE = (768, 1024)
FOV = 11.425

#: an off-centre lens: principal point (+6.5, +6) px from the centre, k1 0.09
TRUE_LENS = Camera(shape=SHAPE, focal_length_px=5100.0, principal_point=(518.0, 389.5), dist_coeffs=[0.09, 0, 0, 0])
POINTINGS = [(30.0, 40.0, 10.0), (120.0, -20.0, 200.0), (250.0, 65.0, 80.0), (330.0, 5.0, 300.0)]


def field(stars, ra, dec, roll, *, fov=FOV, k1=0.0, noise_px=0.1, n_false=20, drop=0.1, rng=0, shape=SHAPE):
    """Detections of a catalogue field: projected, noisy, some missing, false stars added, bright first.

    Returns (xy (n, 2), catalogue id per row (-1 for false stars), attitude matrix).
    """
    rng = np.random.default_rng(rng)
    R = attitude_matrix(ra, dec, roll)
    lens = Camera.from_fov(fov, shape).replace(k1=k1)
    rows, xy = predict_stars(stars, R, lens)
    keep = rng.random(len(rows)) >= drop
    rows, xy = rows[keep], xy[keep] + rng.normal(0, noise_px, (keep.sum(), 2))
    mag = stars.mag[rows]
    false_xy = rng.uniform([0, 0], [shape[1] - 1, shape[0] - 1], (n_false, 2))
    false_mag = rng.uniform(4.0, 9.0, n_false)  # false stars mixed among the bright ones too
    allxy = np.concatenate([xy, false_xy])
    allmag = np.concatenate([mag, false_mag])
    ids = np.concatenate([stars.ids[rows], -np.ones(n_false, np.int64)])
    order = np.argsort(allmag)
    return allxy[order], ids[order], R


def synthetic_frames(noise_px, n_stars=30, rng=0, lens=TRUE_LENS, pointings=POINTINGS):
    """Directly projected synthetic stars: uniform on the frame, true vectors through `lens`, noisy pixels.

    Returns ([(xy, ref_vectors) per frame], [attitude matrix per frame]).
    """
    rng = np.random.default_rng(rng)
    out, Rs = [], []
    for ra, dec, roll in pointings:
        R = attitude_matrix(ra, dec, roll)
        xy = rng.uniform([5.0, 5.0], [SHAPE[1] - 6.0, SHAPE[0] - 6.0], (n_stars, 2))
        ref = lens.pixels_to_vectors(xy) @ R  # ICRS directions of those pixels
        out.append((xy + rng.normal(0, noise_px, xy.shape), ref))
        Rs.append(R)
    return out, Rs
