"""Yale Bright Star Catalogue reader, proper motion, magnitudes to electrons."""

import numpy as np
import pytest

from startrack.errors import CatalogError, ParameterError
from startrack.sky import (
    V_ZERO_POINT_PHOTONS,
    apply_proper_motion,
    default_bsc5_path,
    mag_to_electrons,
    radec_to_vectors,
    read_bsc5,
    stars_in_cone,
    vectors_to_radec,
)


@pytest.fixture(scope="module")
def bsc():
    return read_bsc5()


def test_packaged_copy_is_the_shared_file(real_dir):
    assert default_bsc5_path().read_bytes() == (real_dir / "bsc5").read_bytes()


def test_read_bsc5_columns_and_known_stars(bsc):
    assert bsc.colnames == ["id", "ra", "dec", "mag", "pm_ra", "pm_dec"]
    assert len(bsc) == 9110 - 14  # 14 deleted entries dropped
    assert bsc["id"].dtype == np.int64
    assert np.all(np.diff(bsc["id"]) > 0)
    assert len(read_bsc5(keep_deleted=True)) == 9110
    by_hr = {int(h): i for i, h in enumerate(bsc["id"])}
    # Sirius, HR 2491: RA 06h45m08.9s, Dec -16d42'58", V -1.46 (J2000)
    s = by_hr[2491]
    assert np.degrees(bsc["ra"][s]) == pytest.approx(15 * (6 + 45 / 60 + 8.9 / 3600), abs=2e-4)
    assert np.degrees(bsc["dec"][s]) == pytest.approx(-(16 + 42 / 60 + 58 / 3600), abs=2e-4)
    assert bsc["mag"][s] == pytest.approx(-1.46)
    # Polaris, HR 424, Dec +89d15'51"
    assert np.degrees(bsc["dec"][by_hr[424]]) == pytest.approx(89 + 15 / 60 + 51 / 3600, abs=2e-4)
    # 61 Cyg A, HR 8085: proper motion (4.136, 3.203) arcsec/yr, mu_alpha* convention (Hipparcos 4.17, 3.27)
    arcsec = np.radians(1 / 3600)
    assert bsc["pm_ra"][by_hr[8085]] / arcsec == pytest.approx(4.136, abs=2e-3)
    assert bsc["pm_dec"][by_hr[8085]] / arcsec == pytest.approx(3.203, abs=2e-3)
    assert np.all((bsc["ra"] >= 0) & (bsc["ra"] < 2 * np.pi))
    assert bsc["mag"].max() < 8.5


def test_proper_motion(bsc):
    i = int(np.flatnonzero(bsc["id"] == 8085)[0])
    one = bsc[[i]]
    moved = apply_proper_motion(one, 2100.0)
    dt = 100.0
    dra = (moved["ra"][0] - one["ra"][0]) * np.cos(one["dec"][0])
    ddec = moved["dec"][0] - one["dec"][0]
    assert dra == pytest.approx(one["pm_ra"][0] * dt, rel=2e-3)
    assert ddec == pytest.approx(one["pm_dec"][0] * dt, rel=2e-3)
    assert moved.meta["epoch"] == 2100.0
    assert one["ra"][0] == bsc["ra"][i]  # input unchanged
    # total angle moved = |pm| dt for every star (small-angle, linear)
    allm = apply_proper_motion(bsc, 2050.0)
    ang = np.arccos(np.clip(np.sum(radec_to_vectors(bsc["ra"], bsc["dec"]) *
                                   radec_to_vectors(allm["ra"], allm["dec"]), axis=1), -1, 1))
    pm = np.hypot(bsc["pm_ra"], bsc["pm_dec"]) * 50
    big = pm > np.radians(1 / 3600)
    assert ang[big] == pytest.approx(pm[big], rel=1e-4)


def test_vectors_radec_round_trip(bsc):
    ra, dec = vectors_to_radec(radec_to_vectors(bsc["ra"], bsc["dec"]))
    assert np.abs(np.angle(np.exp(1j * (ra - bsc["ra"])))).max() < 1e-12
    assert np.abs(dec - bsc["dec"]).max() < 1e-12


def test_stars_in_cone(bsc):
    sub = stars_in_cone(bsc, np.radians(88.79), np.radians(7.41), np.radians(1.0))  # Betelgeuse
    assert 2061 in sub["id"]
    bright = stars_in_cone(bsc, 0.0, np.pi / 2, np.pi, mag_limit=1.0)
    assert np.all(bright["mag"] <= 1.0) and len(bright) >= 15


def test_mag_to_electrons():
    area_1m2 = 2e3 / np.sqrt(np.pi)
    assert float(mag_to_electrons(0.0, aperture_mm=area_1m2, exposure_s=1.0)) == pytest.approx(V_ZERO_POINT_PHOTONS)
    e = mag_to_electrons([0.0, 5.0, 2.5], aperture_mm=20.0, exposure_s=0.1, qe=0.6, throughput=0.8)
    assert e[0] / e[1] == pytest.approx(100.0) and e[0] / e[2] == pytest.approx(10.0)
    assert e[0] == pytest.approx(8.8e9 * np.pi * 0.01**2 * 0.1 * 0.6 * 0.8)
    assert float(mag_to_electrons(0, aperture_mm=20.0, exposure_s=1, obstruction=0.5)) == pytest.approx(
        0.75 * float(mag_to_electrons(0, aperture_mm=20.0, exposure_s=1)))
    with pytest.raises(ParameterError, match="`qe`"):
        mag_to_electrons(1.0, aperture_mm=20, exposure_s=1, qe=1.5)
    with pytest.raises(ParameterError, match="`aperture_mm`"):
        mag_to_electrons(1.0, aperture_mm=-1, exposure_s=1)
    with pytest.raises(ParameterError, match="`mag`"):
        mag_to_electrons(np.nan, aperture_mm=20, exposure_s=1)


def _write(tmp_path, data, name="bad"):
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_corrupt_or_truncated_catalogue(tmp_path):
    good = default_bsc5_path().read_bytes()
    with pytest.raises(CatalogError, match="path"):
        read_bsc5(tmp_path / "missing")
    with pytest.raises(CatalogError, match="truncated"):
        read_bsc5(_write(tmp_path, good[:20]))
    with pytest.raises(CatalogError, match="truncated or corrupt"):
        read_bsc5(_write(tmp_path, good[:-7]))
    with pytest.raises(CatalogError, match="truncated or corrupt"):
        read_bsc5(_write(tmp_path, good[:28 + 32 * 100]))
    hdr = bytearray(good)
    hdr[24:28] = np.int32(40).tobytes()  # record length 40
    with pytest.raises(CatalogError, match="not a BSC5"):
        read_bsc5(_write(tmp_path, bytes(hdr)))
    b1950 = bytearray(good)
    b1950[8:12] = np.int32(9110).tobytes()
    with pytest.raises(CatalogError, match="B1950"):
        read_bsc5(_write(tmp_path, bytes(b1950)))
    nan = bytearray(good)
    nan[28 + 32 * 5 + 4:28 + 32 * 5 + 12] = np.float64(np.nan).tobytes()
    with pytest.raises(CatalogError, match="non-finite SRA0"):
        read_bsc5(_write(tmp_path, bytes(nan)))
    wild = bytearray(good)
    wild[28 + 32 * 5 + 12:28 + 32 * 5 + 20] = np.float64(3.0).tobytes()  # |dec| > pi/2
    with pytest.raises(CatalogError, match="record 5"):
        read_bsc5(_write(tmp_path, bytes(wild)))
    with pytest.raises(CatalogError):
        read_bsc5(_write(tmp_path, b"\x00" * len(good)))
