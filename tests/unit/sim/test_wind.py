"""Wind model, Eq. (8): MIL parameters, forming filters, exact discretisation, statistics, gate, mean wind."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, signal

from flightcore.config import WindParams, replace
from flightcore.state import WindSample
from sim.wind import (
    FT,
    WindModel,
    discretise,
    dryden_psd,
    dryden_tf,
    filter_response,
    mil_low_altitude,
    simulate_filter,
    von_karman_psd,
    von_karman_tf,
)

VK_RATIO = {"u": 0.9687, "v": 0.9623, "w": 0.9623}  # var / sigma^2: docs/reproduction.md §1 Wind
AXES = ("u", "v", "w")
V_PAPER = math.sqrt(5.0**2 + 5.0**2 + 2.0**2)


def _tf(kind, axis, sigma, L, V):
    return (von_karman_tf if kind == "von_karman" else dryden_tf)(axis, sigma, L, V)


def _params(**kw) -> WindParams:
    """The paper's wind at the MIL-normalised turbulence level (turbulence_scale 1.0), which is
    what the MIL-HDBK-1797 oracles below are stated for; the scenario default is 0.2 (the level
    calibrated to the paper's gust statement)."""
    return replace(WindParams(), **{"turbulence_scale": 1.0, **kw})


# --------------------------------------------------------------------------------------------
# MIL-HDBK-1797 parameters (docs/reproduction.md §1 Wind, MIL low-altitude table)


@pytest.mark.parametrize("h, floor, expected", [
    (2.5, 0.1, (19.09, 9.55, 1.25, 2.954, 2.954, 1.50)),      # 8.20 ft, no clip
    (2.5, 3.048, (23.06, 11.53, 1.524, 2.944, 2.944, 1.50)),  # clipped to 10 ft (JSBSim)
    (4.0, 3.048, (29.76, 14.88, 2.00, 2.928, 2.928, 1.50)),   # 13.1 ft
])
def test_mil_low_altitude_matches_reference_table(h, floor, expected):
    got = mil_low_altitude(h, 15.0, floor)
    np.testing.assert_allclose(got[:3], expected[:3], atol=0.006)  # table: 2 decimals
    np.testing.assert_allclose(got[3:], expected[3:], atol=6e-4)


def test_mil_low_altitude_relations_and_clip():
    L_u, L_v, L_w, s_u, s_v, s_w = mil_low_altitude(30.0, 20.0, 3.048)
    h_ft = 30.0 / FT
    assert L_u == pytest.approx(h_ft / (0.177 + 0.000823 * h_ft) ** 1.2 * FT, rel=1e-12)
    assert (2 * L_v, 2 * L_w, s_w) == pytest.approx((L_u, 30.0, 2.0), rel=1e-12)
    assert s_u == s_v == pytest.approx(2.0 / (0.177 + 0.000823 * h_ft) ** 0.4, rel=1e-12)
    # anything below the 10 ft floor gives the 10 ft values
    assert mil_low_altitude(0.5, 15.0, 3.048) == mil_low_altitude(3.048, 15.0, 3.048)
    with pytest.raises(ValueError, match="1000 ft"):
        mil_low_altitude(400.0, 15.0, 3.048)
    with pytest.raises(ValueError, match="altitude_m"):
        mil_low_altitude(-1.0, 15.0, 3.048)


# --------------------------------------------------------------------------------------------
# Forming filters against the exact spectra (deterministic)


@pytest.mark.parametrize("axis", AXES)
def test_exact_von_karman_psd_integrates_to_sigma_squared(axis):
    sigma, L, V = 2.0, 11.0, 7.0
    area, _ = integrate.quad(lambda w: float(von_karman_psd(axis, sigma, L, V, w)), 0.0, np.inf, limit=400)
    assert area == pytest.approx(sigma**2, rel=2e-3)


# docs/reproduction.md §1 Wind, rational-fit table: |H|^2 / Phi_exact at x = omega tau
# (tau = L_u/V for u, 2 L/V for v, w)
FIT_TABLE = {"u": (1.000, 1.001, 1.008, 1.007, 0.972, 1.018, 0.798, 0.554),
             "v": (1.000, 1.003, 1.009, 1.006, 0.980, 0.974, 0.886, 0.637)}
FIT_X = (0.01, 0.1, 0.32, 1.0, 3.2, 10.0, 31.6, 100.0)


@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("V", [1.0, V_PAPER])
def test_rational_von_karman_against_exact_spectrum(axis, V):
    L = 23.06 if axis == "u" else 11.53
    tau = L / V if axis == "u" else 2 * L / V
    num, den = von_karman_tf(axis, 2.944, L, V)

    def ratio(x):
        omega = np.asarray(x) / tau
        h2 = np.abs(np.polyval(num, 1j * omega) / np.polyval(den, 1j * omega)) ** 2
        return h2 / von_karman_psd(axis, 2.944, L, V, omega)

    # the rational-fit table, every point (1.5e-3: its 3-digit rounding), so within 3 % for x <= 10
    table = FIT_TABLE["u" if axis == "u" else "v"]
    np.testing.assert_allclose(ratio(FIT_X), table, atol=1.5e-3)
    assert np.all(np.abs(ratio([x for x in FIT_X if x <= 10.0]) - 1.0) < 0.03)
    # between the table points the fit dips further: measured max 3.3 % (u, x = 2.5) and
    # 4.5 % (v, w, x = 5.6) for x <= 10, and at most 1.5 % for x <= 1
    dense = np.logspace(-2, 1, 601)
    worst = np.abs(ratio(dense) - 1.0)
    assert worst.max() == pytest.approx(0.033 if axis == "u" else 0.045, abs=1.5e-3)
    assert worst[dense <= 1.0].max() < 0.016


@pytest.mark.parametrize("axis", AXES)
def test_dryden_filter_magnitude_is_the_dryden_psd(axis):
    sigma, L, V = 1.5, 4.0, 3.0
    omega = np.logspace(-3, 3, 50)
    num, den = dryden_tf(axis, sigma, L, V)
    h2 = np.abs(np.polyval(num, 1j * omega) / np.polyval(den, 1j * omega)) ** 2
    np.testing.assert_allclose(h2, dryden_psd(axis, sigma, L, V, omega), rtol=1e-12)


def test_filter_arguments_are_checked():
    with pytest.raises(ValueError, match="axis"):
        von_karman_tf("x", 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="L = "):
        von_karman_tf("u", 1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="V = "):
        dryden_tf("w", 1.0, 1.0, -2.0)
    with pytest.raises(ValueError, match="dt = "):
        discretise([1.0], [1.0, 1.0], 0.0)
    with pytest.raises(ValueError, match="strictly proper"):
        discretise([1.0, 1.0], [1.0, 1.0], 0.01)


# --------------------------------------------------------------------------------------------
# Exact discretisation (deterministic)


@pytest.mark.parametrize("kind", ["von_karman", "dryden"])
@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("V, L, dt", [(V_PAPER, 23.06, 0.01), (1.0, 5.0, 0.05), (20.0, 1.524, 0.0025)])
def test_discrete_variance_ratio_and_stationarity(kind, axis, V, L, dt):
    sigma = 2.944
    filt = discretise(*_tf(kind, axis, sigma, L, V), dt)
    expected = VK_RATIO[axis] if kind == "von_karman" else 1.0
    tol = 5e-4 if kind == "von_karman" else 1e-9
    assert filt.variance() / sigma**2 == pytest.approx(expected, abs=tol)
    # the Van Loan Q_d keeps P stationary: P = Phi P Phi^T + Q_d
    np.testing.assert_allclose(filt.Phi @ filt.P @ filt.Phi.T + filt.Q_d, filt.P, atol=1e-12 * np.abs(filt.P).max())
    np.testing.assert_allclose(filt.L_d @ filt.L_d.T, filt.Q_d, atol=1e-12 * np.abs(filt.Q_d).max())


def test_dryden_u_autocorrelation_is_exp_minus_dt_over_tau():
    L, V, dt = 23.06, V_PAPER, 0.05
    filt = discretise(*dryden_tf("u", 2.944, L, V), dt)
    r = filt.autocovariance([0, 1, 10])
    assert r[1] / r[0] == pytest.approx(math.exp(-dt * V / L), rel=1e-12)
    assert r[2] / r[0] == pytest.approx(math.exp(-10 * dt * V / L), rel=1e-11)


@pytest.mark.parametrize("axis", AXES)
def test_correlation_time_scales_as_L_over_V_and_variance_does_not_depend_on_V(axis):
    L, dt = 11.53, 0.02
    slow = discretise(*von_karman_tf(axis, 2.944, L, 3.0), 2 * dt)
    fast = discretise(*von_karman_tf(axis, 2.944, L, 6.0), dt)
    lags = [0, 1, 5, 50]
    np.testing.assert_allclose(fast.autocovariance(lags), slow.autocovariance(lags), rtol=1e-9)


@pytest.mark.parametrize("axis", AXES)
def test_sampled_psd_closed_form(axis):
    L, V, dt, sigma = (23.06 if axis == "u" else 1.524), V_PAPER, 0.01, 2.944
    num, den = von_karman_tf(axis, sigma, L, V)
    filt = discretise(num, den, dt)
    # G integrates to the sample variance over [0, Nyquist]
    f = np.linspace(0.0, 0.5 / dt, 200001)
    assert np.trapezoid(filt.psd(f), f) == pytest.approx(filt.variance(), rel=1e-4)
    # far below Nyquist, G(f) is the continuous one-sided PSD per Hz: 2 pi |H(j 2 pi f)|^2 (noise PSD pi)
    f_low = np.logspace(-3, 0, 30)
    h2 = np.abs(np.polyval(num, 2j * np.pi * f_low) / np.polyval(den, 2j * np.pi * f_low)) ** 2
    np.testing.assert_allclose(filt.psd(f_low), 2 * np.pi * h2, rtol=0.01)


@pytest.mark.parametrize("kind, axis, dt", [("von_karman", "u", 0.0025), ("von_karman", "v", 0.0025),
                                            ("von_karman", "w", 0.05), ("dryden", "v", 0.01)])
def test_vectorised_response_equals_state_recursion(kind, axis, dt, rng):
    # GIVEN the same x0 and innovations
    filt = discretise(*_tf(kind, axis, 2.944, 11.53, V_PAPER), dt)
    n, count = filt.order, 4000
    x0 = filt.P_factor @ rng.standard_normal(n)
    eta = rng.standard_normal((count - 1, n))
    # WHEN run through the loop x_{k+1} = Phi x_k + L_d eta_k and through the SISO decomposition
    x, y_loop = x0.copy(), np.empty(count)
    for k in range(count):
        y_loop[k] = filt.C[0] @ x
        if k < count - 1:
            x = filt.Phi @ x + filt.L_d @ eta[k]
    y_fast = filter_response(filt, x0, eta)
    # THEN they agree to rounding
    np.testing.assert_allclose(y_fast, y_loop, rtol=0, atol=1e-9 * y_loop.std())
    assert filter_response(filt, x0, eta[:0]) == pytest.approx([filt.C[0] @ x0])


def test_psd_factor_handles_singular_covariances():
    from sim.wind import _psd_factor

    for m in (np.array([[1.0, 1.0], [1.0, 1.0]]), np.diag([2.0, 0.0, 1e-30]), np.zeros((2, 2))):
        f = _psd_factor(m)  # Cholesky refuses these; the eigen factor takes over
        np.testing.assert_allclose(f @ f.T, m, atol=1e-14)


def test_tiny_step_with_near_singular_q_d_still_factors_and_runs(rng):
    # at dt = 1e-6 the eigenvalues of Q_d span 27 decades (~dt^4 between neighbours);
    # the factor must still give L_d L_d^T = Q_d and the exact recursion
    filt = discretise(*von_karman_tf("v", 2.944, 11.53, V_PAPER), 1e-6)
    np.testing.assert_allclose(filt.L_d @ filt.L_d.T, filt.Q_d, rtol=0, atol=1e-12 * np.abs(filt.Q_d).max())
    assert filt.variance() / 2.944**2 == pytest.approx(VK_RATIO["v"], abs=5e-4)
    x0 = filt.P_factor @ rng.standard_normal(3)
    eta = rng.standard_normal((999, 3))
    x, y_loop = x0.copy(), np.empty(1000)
    for k in range(1000):
        y_loop[k] = filt.C[0] @ x
        if k < 999:
            x = filt.Phi @ x + filt.L_d @ eta[k]
    np.testing.assert_allclose(filter_response(filt, x0, eta), y_loop, rtol=0, atol=1e-8 * abs(y_loop).max())


# --------------------------------------------------------------------------------------------
# Monte Carlo statistics of the model (16 seeds x 10 000 s at 0.05 s)

N_SEEDS, DURATION, DT = 16, 10_000.0, 0.05


def _ensemble(turbulence: str) -> dict:
    var_ratio, r1, welch = [], [], []
    model = None
    for s in range(N_SEEDS):
        p = _params(seeds=(1000 + s, 2000 + s, 3000 + s, 4000 + s), gust_axes="ned", turbulence=turbulence)
        model = WindModel(p, DT, DURATION)
        g = model.gust_uvw
        var_ratio.append(g.var(axis=0) / np.square(model.sigmas))
        r1.append(np.mean(g[1:] * g[:-1], axis=0) / np.mean(g * g, axis=0))
        f, pxx = signal.welch(g, fs=1.0 / DT, nperseg=4096, axis=0)
        welch.append(pxx)
    return {"var_ratio": np.mean(var_ratio, axis=0), "r1": np.mean(r1, axis=0), "f": f,
            "welch": np.mean(welch, axis=0), "model": model}


@pytest.fixture(scope="module")
def von_karman_ensemble() -> dict:
    return _ensemble("von_karman")


@pytest.mark.slow
@pytest.mark.parametrize("i, axis", list(enumerate(AXES)))
def test_turbulence_variance_ratio(von_karman_ensemble, i, axis):
    ratio = von_karman_ensemble["var_ratio"][i]
    assert ratio == pytest.approx(VK_RATIO[axis], rel=0.05)
    # tighter than the 5 %: the Monte-Carlo error of 160 000 s is about 0.7 %,
    # so a unit-variance (not dt-scaled) or unit-PSD noise, or an exact-sigma^2 target, would show
    assert ratio == pytest.approx(VK_RATIO[axis], rel=0.02)


@pytest.mark.slow
def test_dryden_variance_ratio_is_one():
    ens = _ensemble("dryden")
    np.testing.assert_allclose(ens["var_ratio"], 1.0, rtol=0.03)
    for axis in AXES:
        assert ens["model"].filters[axis].variance() / ens["model"].sigmas[AXES.index(axis)] ** 2 == \
            pytest.approx(1.0, abs=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("i, axis", list(enumerate(AXES)))
def test_lag_one_autocorrelation_matches_theory(von_karman_ensemble, i, axis):
    filt = von_karman_ensemble["model"].filters[axis]
    r = filt.autocovariance([0, 1])
    assert von_karman_ensemble["r1"][i] == pytest.approx(r[1] / r[0], abs=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("i, axis", list(enumerate(AXES)))
def test_welch_psd_matches_exact_sampled_psd_per_band(von_karman_ensemble, i, axis):
    f, pxx = von_karman_ensemble["f"], von_karman_ensemble["welch"][:, i]
    g = von_karman_ensemble["model"].filters[axis].psd(f)
    edges = np.logspace(-2, math.log10(0.49 / DT), 13)
    for lo, hi in zip(edges[:-1], edges[1:]):
        band = (f >= lo) & (f < hi)
        assert band.any()
        ratio = pxx[band].mean() / g[band].mean()
        # issue: within 25 % per band; measured within 3 %, so assert 10 %
        assert abs(ratio - 1.0) < 0.10, (lo, hi, ratio)


# --------------------------------------------------------------------------------------------
# WindModel: determinism, gate, mean wind, axes, sampling


def test_deterministic_for_a_seed_and_prefix_stable():
    a = WindModel(_params(), 0.01, 80.0)
    b = WindModel(_params(), 0.01, 80.0)
    for name in ("t", "mean", "gust", "gate", "wind"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    longer = WindModel(_params(), 0.01, 200.0)
    np.testing.assert_array_equal(longer.gust[: len(a)], a.gust)
    np.testing.assert_array_equal(longer.mean[: len(a)], a.mean)


def test_different_seeds_give_different_wind():
    a = WindModel(_params(), 0.05, 2000.0)
    b = WindModel(_params(seeds=(1, 2, 3, 4)), 0.05, 2000.0)
    for i in range(3):
        assert not np.allclose(a.gust[:, i], b.gust[:, i])
        assert abs(np.corrcoef(a.gust_uvw[:, i], b.gust_uvw[:, i])[0, 1]) < 0.2
    assert not np.allclose(a.mean, b.mean)
    # changing only the mean-wind seed leaves the turbulence alone
    c = WindModel(_params(seeds=(23341, 23342, 23343, 99)), 0.05, 2000.0)
    np.testing.assert_array_equal(a.gust, c.gust)
    assert not np.allclose(a.mean, c.mean)


def test_gate_zero_outside_window_and_exactly_mean_plus_gust_inside():
    m = WindModel(_params(), 0.01, 80.0)
    inside = (m.t >= 20.0 - 1e-9) & (m.t <= 60.0 + 1e-9)
    assert inside.sum() == 4001  # 20.00 ... 60.00 inclusive
    np.testing.assert_array_equal(m.gate, inside.astype(float))
    np.testing.assert_array_equal(m.wind[~inside], 0.0)
    np.testing.assert_array_equal(m.wind[inside], (m.mean + m.gust)[inside])
    # the processes themselves are ungated and nonzero before the window
    assert np.all(np.abs(m.mean[m.t < 20.0]).max(axis=0) > 0.5)
    assert np.all(np.abs(m.gust[m.t < 20.0]).std(axis=0) > 0.1)


def test_mean_wind_held_over_each_second_with_paper_statistics():
    m = WindModel(_params(turbulence="none"), 0.05, 10_000.0)
    j = np.floor(m.t + 1e-9).astype(int)
    np.testing.assert_array_equal(m.mean, m.mean_draws[j])
    # changes happen only at whole seconds
    changes = np.flatnonzero(np.any(np.diff(m.mean, axis=0) != 0.0, axis=1)) + 1
    np.testing.assert_allclose(m.t[changes], np.round(m.t[changes]), atol=1e-9)
    assert len(changes) == 10_000
    per_second = m.mean_draws[:10_000]
    np.testing.assert_allclose(per_second.mean(axis=0), (5.0, 5.0, 2.0), atol=0.04)  # 4 sigma / sqrt(10^4)
    np.testing.assert_allclose(per_second.std(axis=0), 1.0, rtol=0.03)
    np.testing.assert_array_equal(m.gust, 0.0)


def test_mean_wind_linear_interpolation():
    hold = WindModel(_params(turbulence="none"), 0.1, 30.0)
    lin = WindModel(_params(turbulence="none", mean_interp="linear"), 0.1, 30.0)
    np.testing.assert_array_equal(lin.mean_draws, hold.mean_draws)
    whole = np.flatnonzero(np.isclose(lin.t % 1.0, 0.0) | np.isclose(lin.t % 1.0, 1.0))
    np.testing.assert_allclose(lin.mean[whole], hold.mean[whole], atol=1e-12)
    half = np.flatnonzero(np.isclose(lin.t % 1.0, 0.5))
    j = np.floor(lin.t[half]).astype(int)
    np.testing.assert_allclose(lin.mean[half], 0.5 * (lin.mean_draws[j] + lin.mean_draws[j + 1]), atol=1e-12)


def test_wind_aligned_axes_rotate_the_ned_gusts_by_the_mean_azimuth():
    ned = WindModel(_params(gust_axes="ned"), 0.05, 200.0)
    aligned = WindModel(_params(), 0.05, 200.0)
    np.testing.assert_array_equal(ned.gust, ned.gust_uvw)
    np.testing.assert_array_equal(aligned.gust_uvw, ned.gust_uvw)
    assert aligned.azimuth == pytest.approx(math.pi / 4)
    c = s = math.sqrt(0.5)
    # u is along the mean wind (N+E)/sqrt2, v to its right (E-N)/sqrt2, w down
    np.testing.assert_allclose(c * aligned.gust[:, 0] + s * aligned.gust[:, 1], ned.gust[:, 0], atol=1e-12)
    np.testing.assert_allclose(-s * aligned.gust[:, 0] + c * aligned.gust[:, 1], ned.gust[:, 1], atol=1e-12)
    np.testing.assert_array_equal(aligned.gust[:, 2], ned.gust[:, 2])


def test_airspeed_scale_lengths_and_sigmas_follow_the_params():
    m = WindModel(_params(), 0.05, 10.0)
    assert m.airspeed == pytest.approx(V_PAPER)
    assert m.scale_lengths == pytest.approx((23.055, 11.527, 1.524), abs=1e-3)
    assert m.sigmas == pytest.approx((2.9445, 2.9445, 1.5), abs=1e-4)
    calm = WindModel(_params(mean=(0.0, 0.0, 0.3), airspeed_floor=1.0), 0.05, 10.0)
    assert calm.airspeed == 1.0 and calm.azimuth == 0.0
    # the w filter's time constant is 2 L_w / V: its slowest discrete pole is exp(x_min dt / tau_w)
    # with x_min the slowest root of 1 + 2.9958 x + 1.9754 x^2 + 0.1539 x^3
    tau_w = 2 * 1.524 / V_PAPER
    x_min = max(np.roots([0.1539, 1.9754, 2.9958, 1.0]).real)
    pole = max(abs(np.linalg.eigvals(m.filters["w"].Phi)))
    assert pole == pytest.approx(math.exp(x_min * 0.05 / tau_w), rel=1e-9)


def test_turbulence_scale_scales_the_gust_exactly():
    one = WindModel(_params(), 0.05, 100.0)
    two = WindModel(_params(turbulence_scale=2.0), 0.05, 100.0)
    np.testing.assert_allclose(two.gust, 2.0 * one.gust, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(two.mean, one.mean)
    zero = WindModel(_params(turbulence_scale=0.0), 0.05, 100.0)
    np.testing.assert_array_equal(zero.gust, 0.0)


def test_disabled_wind_is_all_zero():
    m = WindModel(_params(enabled=False), 0.01, 80.0)
    for name in ("mean", "gust", "gate", "wind"):
        np.testing.assert_array_equal(getattr(m, name), 0.0)
    s = m.sample(30.0)
    assert s.wind == (0.0, 0.0, 0.0) and s.gate == 0.0


def test_sample_holds_on_the_grid_and_clamps_past_the_end():
    m = WindModel(_params(), 0.01, 80.0)
    s = m.sample(30.0)
    k = 3000
    assert isinstance(s, WindSample) and s.t == 30.0
    assert s.mean == tuple(m.mean[k]) and s.gust == tuple(m.gust[k]) and s.wind == tuple(m.wind[k])
    assert s.gate == 1.0
    assert s.wind == pytest.approx(tuple(m.mean[k] + m.gust[k]))
    assert m.index(0.03) == 3  # 0.03 / 0.01 = 2.9999999999999996
    assert m.sample(30.0099).wind == s.wind  # held until the next grid point
    assert m.sample(30.01).wind == tuple(m.wind[k + 1])
    assert m.index(1e9) == len(m) - 1 == 8000
    assert m.sample(500.0).gust == tuple(m.gust[-1])
    assert m.sample(19.99).gate == 0.0 and m.sample(60.0).gate == 1.0 and m.sample(60.01).gate == 0.0
    with pytest.raises(ValueError, match="t = "):
        m.sample(-1.0)
    with pytest.raises(ValueError, match="t = "):
        m.sample(float("nan"))


def test_model_arguments_are_checked():
    with pytest.raises(ValueError, match="dt = "):
        WindModel(_params(), 0.0, 10.0)
    with pytest.raises(ValueError, match="duration = "):
        WindModel(_params(), 0.01, float("inf"))


def test_simulate_filter_draw_order(rng):
    filt = discretise(*von_karman_tf("w", 1.5, 1.524, V_PAPER), 0.01)
    seed = 77
    y = simulate_filter(filt, 500, np.random.default_rng(seed))
    g = np.random.default_rng(seed)
    x0 = filt.P_factor @ g.standard_normal(filt.order)
    eta = g.standard_normal((499, filt.order))
    np.testing.assert_array_equal(y, filter_response(filt, x0, eta))
    with pytest.raises(ValueError, match="count"):
        simulate_filter(filt, 0, rng)
