"""The paper's analytic theory (startrack.theory) against the paper's numbers and independent references."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import integrate
from scipy.special import erf

from startrack import theory as th
from startrack.centroid import cog
from startrack.cli import main
from startrack.errors import ParameterError
from startrack.psf import PixelGaussian

# ---------------------------------------------------------------------------
# systematic errors (Sec. 2)
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("sigma", [0.3, 0.6, 1.2])
@pytest.mark.parametrize("roi", [1, 3, 7])
def test_systematic_error_is_noise_free_cog_of_pixelgaussian(sigma, roi):
    """Eq. 24 equals the CoG estimator (a separate implementation) on noise-free stamps."""
    x0 = np.linspace(-0.5, 0.5, 21)
    if roi == 1:
        np.testing.assert_allclose(th.systematic_error(x0, sigma, 1), -x0, atol=1e-15)
        return
    stamps = PixelGaussian(sigma).stamp(x0, 0.3 * x0, roi)
    ref = cog(stamps)[:, 0] - x0
    np.testing.assert_allclose(th.systematic_error(x0, sigma, roi), ref, rtol=0, atol=1e-13)


@pytest.mark.parametrize("sigma", [0.3, 0.35, 0.4])
def test_sampling_error_eq17_equals_eq24_on_large_roi(sigma):
    x0 = np.linspace(-0.5, 0.5, 41)
    exact = th.systematic_error(x0, sigma, 15)
    assert np.abs(exact).max() > 0.005  # the error is not trivially small here
    np.testing.assert_allclose(th.sampling_error(x0, sigma, n_terms=10), exact, rtol=0, atol=1e-12)
    # the paper keeps one term: good to the size of the second, exp(-8 pi^2 sg^2) / (2 pi)
    second = np.exp(-8 * np.pi**2 * sigma**2) / (2 * np.pi)
    np.testing.assert_allclose(th.sampling_error(x0, sigma, n_terms=1), exact, rtol=0, atol=1.01 * second)


def test_truncation_eq22_eq23_approach_eq24_for_large_sigma():
    """Fig. 2: Eq. 22 and Eq. 23 (with the factor) converge to the exact Eq. 24 as sigma grows (3x3)."""
    x0 = np.linspace(-0.5, 0.5, 201)

    def rel(approx, exact):
        return np.abs(approx - exact).max() / np.abs(exact).max()

    sigmas = [0.6, 1.0, 1.5, 2.0, 3.0]
    d22, d23, d23_plain = [], [], []
    for s in sigmas:
        exact = th.systematic_error(x0, s, 3)
        d22.append(rel(th.truncation_error(x0, s, 3), exact))
        d23.append(rel(th.f_cut(s, 3) * x0, exact))
        d23_plain.append(rel(th.f_cut(s, 3, second_order=False) * x0, exact))
    assert np.all(np.diff(d22) < 0) and np.all(np.diff(d23) < 0)
    assert d22[-1] < 0.012 and d23[-1] < 1e-3
    # at sigma 1.4-1.5 (the bottom red lines of Fig. 2) the corrected Eq. 23 matches to < 1%,
    # and the factor [1 + 1/(12 s^2)] is what makes it match (plain Eq. 23 is ~4% off)
    for s in (1.4, 1.45, 1.5):
        exact = th.systematic_error(x0, s, 3)
        assert rel(th.f_cut(s, 3) * x0, exact) < 0.006
        assert rel(th.f_cut(s, 3, second_order=False) * x0, exact) > 0.03


def test_sec32_fcut_and_truncated_light():
    assert th.f_cut(0.85, 3) == pytest.approx(-0.359, abs=0.0015)  # docs/paper_notes.md, "Conventions"
    assert round(th.f_cut(0.85, 3) / 2, 2) == -0.18
    assert th.f_cut(0.85, 3, second_order=False) / 2 == pytest.approx(-0.161, abs=0.0005)
    # 15% of the light outside the 3x3 ROI; 0.65% for 5x5 (erratum 8 in docs/paper_notes.md)
    assert 1 - th.light_fraction(0.85, 3) == pytest.approx(0.15, abs=0.002)
    assert 1 - th.light_fraction(0.85, 5) == pytest.approx(0.0065, abs=0.0001)
    # and it equals the PixelGaussian box fraction (an independent code path)
    assert th.light_fraction(0.85, 3) == pytest.approx(float(PixelGaussian(0.85).box_fraction(3)[0]), rel=1e-12)
    # f_cut broadcasts over roi as well
    np.testing.assert_allclose(th.f_cut(0.85, np.array([3, 5])), [th.f_cut(0.85, 3), th.f_cut(0.85, 5)], rtol=1e-15)


def test_monotonic_threshold_near_0425():
    """Sec. 2.3, docs/paper_notes.md "Findings": delta_tot strictly decreasing for sigma >= ~0.425 (3x3), not below."""
    thr = th.min_monotonic_sigma(3)
    assert 0.415 <= thr <= 0.435
    x = np.linspace(-0.5, 0.5, 4001)  # finite differences of Eq. 24 itself, not the slope function
    for s in (thr + 0.003, 0.45, 0.6, 0.85, 1.5):
        assert np.all(np.diff(th.systematic_error(x, s, 3)) < 0), s
    for s in (thr - 0.003, 0.4, 0.35, 0.3):
        assert not np.all(np.diff(th.systematic_error(x, s, 3)) < 0), s


@pytest.mark.parametrize("sigma", [0.35, 0.6, 0.85, 1.5])
def test_sigma_sys_against_dense_average(sigma):
    x = (np.arange(200_000) + 0.5) / 200_000 - 0.5  # midpoint rule, 2e5 nodes
    ref = np.sqrt(np.mean(th.systematic_error(x, sigma, 3) ** 2))
    assert th.sigma_sys(sigma, 3) == pytest.approx(ref, rel=1e-6)
    if sigma >= 1.5:  # Sec. 4.2: sigma_sys^2 -> F_cut^2 / 12 for large sigma
        assert th.sigma_sys(sigma, 3) == pytest.approx(abs(th.f_cut(sigma, 3)) / np.sqrt(12), rel=0.005)


@pytest.mark.parametrize("sigma", [0.6, 0.85])
def test_systematic_error_pdf_matches_histogram(sigma):
    lo, hi = th.systematic_error(0.5, sigma, 3), th.systematic_error(-0.5, sigma, 3)
    y = np.linspace(lo - 0.01, hi + 0.01, 40001)
    p = th.systematic_error_pdf(y, sigma, 3)
    dy = y[1] - y[0]
    assert np.sum(p) * dy == pytest.approx(1.0, abs=2e-3)
    assert np.all(p[(y < lo - 1e-9) | (y > hi + 1e-9)] == 0)
    assert np.sum(p * y**2) * dy == pytest.approx(th.sigma_sys(sigma, 3) ** 2, rel=2e-3)
    # histogram of delta_tot(U), U uniform (deterministic midpoint sample)
    u = (np.arange(400_000) + 0.5) / 400_000 - 0.5
    hist, edges = np.histogram(th.systematic_error(u, sigma, 3), bins=20, range=(lo, hi), density=True)
    mids = 0.5 * (edges[1:] + edges[:-1])
    np.testing.assert_allclose(th.systematic_error_pdf(mids, sigma, 3), hist, rtol=0.02)
    if sigma == 0.85:  # Sec. 3.2: nearly uniform on [F_cut/2, -F_cut/2] = [-0.18, 0.18]
        # (the exact end points are -+0.190; the linear approximation F_cut/2 = -0.179 is 6% inside)
        assert lo == pytest.approx(th.f_cut(0.85, 3) / 2, rel=0.07) and hi == pytest.approx(-lo, rel=1e-12)


def test_f_broad_against_lut_slope():
    """Eq. 41 from the analytic slope vs the numerical slope of the model LUT of startrack.calibration."""
    from startrack.lut import model_lut

    for sigma in (0.6, 0.85):
        lut = model_lut("cog", PixelGaussian(sigma), 3, n_nodes=3001)
        keep = np.abs(lut.true) <= 0.5 + 1e-12
        t, m = lut.true[keep], lut.measured[keep]
        slope = np.gradient(m, t)
        ref = integrate.trapezoid(slope**-2, t)
        assert th.f_broad(sigma, 3) == pytest.approx(ref, rel=1e-4)
        assert th.f_broad(sigma, 3) > 1
    # no bias to remove on a huge ROI (41 px = +-6.8 sigma; at 31 px F_cut ~ -1e-5 is still visible)
    assert th.f_broad(3.0, 41) == pytest.approx(1.0, abs=1e-8)


# ---------------------------------------------------------------------------
# random errors, SNR (Secs. 3.1, 4.1)
# ---------------------------------------------------------------------------


def test_snr_and_detection_threshold_sec3():
    assert round(th.snr(500, 0.85, 3, 10.0)) == 12
    assert round(th.snr(5e4, 0.85, 3, 10.0)) == 204
    assert round(th.snr(500, 0.85, 9, 10.0)) == 5
    assert round(th.snr(5e4, 0.85, 9, 10.0)) == 207
    assert th.detection_threshold(1.0, 10.0) == pytest.approx(430, abs=5)
    assert th.snr(0.0, 0.85, 3, 10.0) == 0.0


def _propagated_variance(n_photons, sigma, roi, s_eta, x0, y0):
    """Variance of the linearised CoG (noisy denominator included) by explicit per-pixel propagation.

    X_c = sum x_i I'_ij / sum I'_ij; d X_c / d I'_ij = (x_i - X_c) / I_tot; each pixel has
    variance s_eta^2 + I_ij (Poisson + Gaussian), independent. Returns (pix, phot) parts.
    """
    mean = n_photons * PixelGaussian(sigma).stamp(x0, y0, roi)  # (n, k, k), [m, row, col]
    xi = np.arange(roi) - roi // 2
    itot = mean.sum(axis=(1, 2))
    xc = (mean * xi[None, None, :]).sum(axis=(1, 2)) / itot
    g2 = ((xi[None, None, :] - xc[:, None, None]) / itot[:, None, None]) ** 2
    g2 = np.broadcast_to(g2, mean.shape)  # every pixel of the k x k ROI, rows included
    return (g2 * s_eta**2).sum(axis=(1, 2)), (g2 * mean).sum(axis=(1, 2))


@pytest.mark.parametrize("sigma, roi", [(0.6, 3), (0.85, 3), (0.85, 5), (1.2, 7)])
def test_sigma_pix_sigma_phot_brute_force(sigma, roi):
    npx, s = 1e4, 10.0
    pix0, phot0 = _propagated_variance(npx, sigma, roi, s, [0.0], [0.0])
    # at x0 = y0 = 0 Eqs. 34-35 are exact for the linearised CoG
    assert th.sigma_pix(npx, sigma, roi, s) ** 2 == pytest.approx(pix0[0], rel=1e-12)
    assert th.sigma_phot(npx, sigma, roi) ** 2 == pytest.approx(phot0[0], rel=1e-12)
    # averaged over the pixel phase: the paper's "< 5% for sigma >= 0.6" (8x8 Gauss-Legendre)
    t, w = np.polynomial.legendre.leggauss(8)
    gx, gy = np.meshgrid(t / 2, t / 2)
    ww = np.outer(w, w).ravel() / 4
    pix, phot = _propagated_variance(npx, sigma, roi, s, gx.ravel(), gy.ravel())
    total = np.sum(ww * (pix + phot))
    analytic = th.sigma_pix(npx, sigma, roi, s) ** 2 + th.sigma_phot(npx, sigma, roi) ** 2
    assert analytic == pytest.approx(total, rel=0.05)


def test_eq36_vs_eq35():
    r = th.sigma_phot(1e4, 0.6, 3) / th.sigma_phot(1e4, 0.6, 3, method="integral")
    assert 1.07 < r < 1.13  # "a typical error of ~10% at sigma 0.6"
    # fine sampling on a large ROI: both tend to sigma / sqrt(Np)
    for m in ("sum", "integral"):
        assert th.sigma_phot(1e4, 4.0, 41, method=m) == pytest.approx(4.0 / 100, rel=0.003)


def _simulate(sigma, n_photons, s_eta, n_trials, seed):
    """x errors of CoG, LUT-corrected CoG and linearly corrected CoG, tracking case, 3x3."""
    from startrack.lut import find_lut

    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-0.5, 0.5, n_trials)
    y0 = rng.uniform(-0.5, 0.5, n_trials)
    mean = n_photons * PixelGaussian(sigma).stamp(x0, y0, 3)
    img = rng.poisson(mean) + rng.normal(0.0, s_eta, mean.shape)
    xc = cog(img)[:, 0]
    lut = find_lut("cog", PixelGaussian(sigma), 3)
    full = lut.invert(xc)
    lin = xc / (1 + th.f_cut(sigma, 3))
    return {"none": xc - x0, "full": full - x0, "linear": lin - x0}


@pytest.mark.parametrize("sigma", [0.6, 0.85])
def test_centroid_error_against_monte_carlo(sigma):
    """Eqs. 38, 40, 43 vs simulated CoG / LUT / linear errors (Np = 1e4, 3x3, s_eta = 10).

    4e4 trials: the RMS carries ~0.4% statistical error; docs/paper_notes.md ("Findings") puts the
    analytic-vs-MC agreement at ~1% here, so 3% can fail only on a real error.
    """
    errs = _simulate(sigma, 1e4, 10.0, 40_000, seed=2024 + int(100 * sigma))
    for corr, e in errs.items():
        rms = np.sqrt(np.mean(e**2))
        assert th.centroid_error(1e4, sigma, 3, 10.0, corr) == pytest.approx(rms, rel=0.03), corr


# ---------------------------------------------------------------------------
# Cramer-Rao bound
# ---------------------------------------------------------------------------


def test_table2_header_crlb_minima():
    for n_photons, value, where in ((1e3, 0.055, 0.49), (1e4, 0.013, 0.69)):
        opt = th.optimum_sigma(n_photons, 10.0)
        assert round(opt.crlb_normalised, 3) == value
        assert abs(opt.sigma_psf - where) <= 0.02
        assert opt.crlb_px == pytest.approx(th.crlb(n_photons, opt.sigma_psf, 10.0), rel=1e-12)
        # it is a minimum of crlb / sigma
        for d in (-0.05, 0.05):
            s = opt.sigma_psf + d
            assert th.crlb(n_photons, s, 10.0) / s > opt.crlb_normalised


def test_crlb_at_centre_is_not_the_paper_convention():
    """docs/paper_notes.md, "Conventions": evaluating at x0 = y0 = 0 puts the minima at 0.58 and 0.62 instead."""
    assert th.optimum_sigma(1e3, 10.0, average=False).sigma_psf == pytest.approx(0.58, abs=0.02)
    assert th.optimum_sigma(1e4, 10.0, average=False).sigma_psf == pytest.approx(0.62, abs=0.02)


def test_crlb_brute_force_fisher_matrix():
    """crlb(average=False) vs an explicit 2x2 Fisher matrix on a big stamp from PixelGaussian."""
    npx, s_eta, sigma, x0, y0 = 2e3, 7.0, 0.55, 0.31, -0.22
    f, dfx, dfy = PixelGaussian(sigma).stamp_deriv([x0], [y0], 21)
    mu = npx * f[0].ravel()
    dmu = npx * np.stack([dfx[0].ravel(), dfy[0].ravel()])
    fm = np.einsum("km,lm->kl", dmu / (mu + s_eta**2), dmu)
    assert abs(fm[0, 1]) > 1e-3 * fm[0, 0]  # the cross term is there off-centre
    ref = np.sqrt(np.linalg.inv(fm)[0, 0])
    assert th.crlb(npx, sigma, s_eta, average=False, x0=x0, y0=y0) == pytest.approx(ref, rel=1e-10)
    np.testing.assert_allclose(th.fisher_matrix(mu, dmu, s_eta), fm, rtol=1e-12)
    # the bound is 1-periodic in the offset (unbounded grid)
    assert th.crlb(npx, sigma, s_eta, average=False, x0=x0 - 1, y0=y0 + 2) == pytest.approx(ref, rel=1e-10)
    # on-centre the matrix is diagonal
    f, dfx, dfy = PixelGaussian(sigma).stamp_deriv([0.0], [0.0], 21)
    dmu0 = npx * np.stack([dfx[0].ravel(), dfy[0].ravel()])
    fm0 = th.fisher_matrix(npx * f[0].ravel(), dmu0, s_eta)
    assert abs(fm0[0, 1]) < 1e-12 * fm0[0, 0]


def test_crlb_average_against_independent_quadrature():
    """The periodic-trapezoid average vs 24x24 Gauss-Legendre over [-1/2, 1/2]^2 of the pointwise bound."""
    t, w = np.polynomial.legendre.leggauss(24)
    gx, gy = np.meshgrid(t / 2, t / 2)
    ww = np.outer(w, w) / 4
    for npx, sigma in ((1e3, 0.3), (1e3, 0.49), (1e4, 0.69), (1e4, 1.3)):
        var = th.crlb(npx, sigma, 10.0, average=False, x0=gx, y0=gy) ** 2
        # (the 24-point Gauss-Legendre rule itself is only good to ~1e-6 at sigma 0.3)
        assert th.crlb(npx, sigma, 10.0) == pytest.approx(np.sqrt(np.sum(ww * var)), rel=2e-6)


def test_crlb_limits():
    # no pixel noise, fine sampling: the bound tends to sqrt((sigma^2 + 1/12) / Np) (box-broadened Gaussian)
    assert th.crlb(1e4, 3.0, 0.0) == pytest.approx(np.sqrt((9 + 1 / 12) / 1e4), rel=2e-3)
    # scales as 1/sqrt(Np) without pixel noise
    assert th.crlb(4e4, 0.7, 0.0) == pytest.approx(th.crlb(1e4, 0.7, 0.0) / 2, rel=1e-12)
    assert th.crlb(0.0, 0.7, 10.0) == np.inf


def test_exact_likelihood_close_to_approximation():
    for npx in (1e3, 1e4):
        for sigma in (0.49, 0.69, 1.0):
            a = th.crlb(npx, sigma, 10.0)
            e = th.crlb(npx, sigma, 10.0, likelihood="exact")
            assert e <= a * (1 + 1e-9)  # the exact likelihood carries at least as much information
            assert abs(e / a - 1) < 0.005


def test_poisson_gaussian_information_ratio_against_quad():
    """The convolution-based exact information vs scipy.integrate.quad of the mixture density."""
    from scipy.stats import norm, poisson

    for mu, s in ((3.0, 0.7), (40.0, 2.5)):
        n = np.arange(0, int(mu + 15 * np.sqrt(mu) + 30))
        pm = poisson.pmf(n, mu)
        dpm = np.concatenate([[0.0], pm[:-1]]) - pm

        def integrand(z, n=n, s=s, pm=pm, dpm=dpm):
            k = norm.pdf(z, loc=n, scale=s)
            return np.dot(dpm, k) ** 2 / np.dot(pm, k)

        pts = list(n[n < mu + 6 * np.sqrt(mu)]) if s < 1 else None  # narrow bumps at the integers
        j, _ = integrate.quad(integrand, -10 * s, n[-1] + 10 * s, limit=2000, epsabs=0, epsrel=1e-10, points=pts)
        assert th.poisson_gaussian_information_ratio(mu, s) == pytest.approx(j * (mu + s * s), rel=1e-5)
    # mu -> 0: R = s^2 (exp(1/s^2) - 1)
    assert th.poisson_gaussian_information_ratio(0.0, 10.0) == pytest.approx(100 * np.expm1(0.01), rel=1e-8)


# ---------------------------------------------------------------------------
# broadcasting, bad input
# ---------------------------------------------------------------------------


def test_broadcasting_matches_scalar_calls():
    nps = np.array([[5e2], [1e4]])
    sg = np.array([0.5, 0.85, 1.2])
    funcs = {
        "sigma_pix": lambda a, b: th.sigma_pix(a, b, 3, 10.0),
        "sigma_phot": lambda a, b: th.sigma_phot(a, b, 5),
        "snr": lambda a, b: th.snr(a, b, 3, 10.0),
        "centroid_error": lambda a, b: th.centroid_error(a, b, 3, 10.0, "linear"),
        "crlb": lambda a, b: th.crlb(a, b, 10.0),
    }
    for name, fn in funcs.items():
        arr = fn(nps, sg)
        assert arr.shape == (2, 3), name
        for i in range(2):
            for j in range(3):
                assert arr[i, j] == pytest.approx(fn(float(nps[i, 0]), float(sg[j])), rel=1e-12), name
        assert isinstance(fn(1e3, 0.6), float)
    x = np.linspace(-0.5, 0.5, 5)[:, None]
    assert th.systematic_error(x, sg, 3).shape == (5, 3)
    assert th.sigma_sys(sg, 3).shape == (3,)
    assert th.f_broad(sg[None, :], 3).shape == (1, 3)


BAD = [
    ("sigma_psf", lambda v: th.systematic_error(0.1, v, 3), [0.0, -0.6, np.nan]),
    ("sigma_psf", lambda v: th.crlb(1e3, v, 10.0), [0.0, -1.0, np.nan]),
    ("sigma_psf", lambda v: th.centroid_error(1e3, v, 3, 10.0), [0.0, np.nan]),
    ("sigma_psf", lambda v: th.f_cut(v, 3), [-0.1]),
    ("roi", lambda v: th.systematic_error(0.1, 0.6, v), [4, 0, -3, 2.5]),
    ("roi", lambda v: th.centroid_error(1e3, 0.6, v, 10.0), [2, -1]),
    ("roi", lambda v: th.f_cut(0.6, v), [6, np.array([3, 4])]),
    ("n_photons", lambda v: th.sigma_pix(v, 0.6, 3, 10.0), [-1.0, np.nan]),
    ("n_photons", lambda v: th.crlb(v, 0.6, 10.0), [-5.0, np.nan]),
    ("n_photons", lambda v: th.snr(v, 0.6, 3, 10.0), [np.array([1.0, -2.0])]),
    ("read_noise_e", lambda v: th.crlb(1e3, 0.6, v), [-1.0, np.nan]),
    ("read_noise_e", lambda v: th.centroid_error(1e3, 0.6, 3, v), [-0.5, np.nan]),
    ("x0", lambda v: th.systematic_error(v, 0.6, 3), [np.nan, np.array([0.0, np.nan])]),
    ("x0", lambda v: th.sampling_error(v, 0.6), [np.nan]),
    ("x0", lambda v: th.crlb(1e3, 0.6, 10.0, average=False, x0=v), [np.nan]),
    ("y0", lambda v: th.crlb(1e3, 0.6, 10.0, average=False, y0=v), [np.nan]),
    ("correction", lambda v: th.centroid_error(1e3, 0.6, 3, 10.0, v), ["lut"]),
    ("likelihood", lambda v: th.crlb(1e3, 0.6, 10.0, likelihood=v), ["poisson"]),
]


@pytest.mark.parametrize("name, call, values", BAD, ids=[f"{b[0]}-{i}" for i, b in enumerate(BAD)])
def test_bad_input_raises_parameter_error(name, call, values):
    for v in values:
        with pytest.raises(ParameterError) as exc:
            call(v)
        msg = str(exc.value)
        assert f"`{name}`" in msg
        assert "must" in msg  # says what is allowed
        shown = "nan" if isinstance(v, float) and np.isnan(v) else None
        if shown is None and np.ndim(v) == 0:
            shown = repr(v) if isinstance(v, str) else str(v)
        if shown is not None:
            assert shown in msg, (shown, msg)


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------


def test_cli_crlb_json_and_table(capsys):
    argv = ["theory", "crlb", "--photons", "1000", "10000", "--sigma-psf", "0.49", "--read-noise", "10", "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["average"] is True and len(out["rows"]) == 2
    assert out["rows"][0]["crlb_px"] == pytest.approx(th.crlb(1e3, 0.49, 10.0), rel=1e-12)
    assert round(out["rows"][0]["crlb_normalised"], 3) == 0.055
    assert main(["theory", "crlb", "--photons", "1000", "--sigma-psf", "0.6", "--at-centre"]) == 0
    text = capsys.readouterr().out
    assert "crlb_px" in text and f"{th.crlb(1e3, 0.6, 10.0, average=False):.6g}" in text


def test_cli_optimum(capsys):
    assert main(["theory", "optimum", "--photons", "1e4", "--read-noise", "10", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)["rows"][0]
    assert round(row["crlb_normalised"], 3) == 0.013 and abs(row["sigma_psf"] - 0.69) <= 0.02
    assert main(["theory", "optimum", "--photons", "1e3"]) == 0
    assert "0.05548" in capsys.readouterr().out


def test_cli_errors(capsys):
    argv = ["theory", "errors", "--photons", "1e4", "--sigma-psf", "0.85", "--roi", "3", "--read-noise", "10"]
    assert main(argv + ["--json"]) == 0
    terms = json.loads(capsys.readouterr().out)["terms"]
    assert terms["f_cut"] == pytest.approx(th.f_cut(0.85, 3), rel=1e-12)
    assert terms["error_full"] == pytest.approx(th.centroid_error(1e4, 0.85, 3, 10.0, "full"), rel=1e-12)
    assert terms["light_fraction"] == pytest.approx(erf(3 / (2 * np.sqrt(2) * 0.85)) ** 2, rel=1e-12)
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "F_broad" in text and "Eq. 43" in text
    assert main(["theory", "errors", "--photons", "1e4", "--sigma-psf", "0.85", "--roi", "4"]) == 2
    assert "`roi`" in capsys.readouterr().err
    assert main(["theory", "crlb", "--photons", "-1", "--sigma-psf", "0.85"]) == 2
    assert "`n_photons`" in capsys.readouterr().err
