"""NSFT surface, iota closed form, SGASMC and the two adaptive-law readings."""

from __future__ import annotations

import math

import pytest

from flightcore.config import ChannelGains, OuterLoop
from flightcore import sliding_mode as sm

G = OuterLoop().x  # paper x channel: lambda1 4, lambda2 3, chi/xi 4/3, phi 2.5, alpha 0.008, beta 10


def test_sig_is_odd_and_finite_for_negative_inputs():
    assert sm.sig(-8.0, 1 / 3) == pytest.approx(-2.0)
    assert sm.sig(8.0, 1 / 3) == pytest.approx(2.0)
    assert sm.sig(0.0, 0.5) == 0.0


def test_surface_eq20_value():
    e, ed = 0.1, -0.2
    expected = 0.1 + 4 * 0.1 ** 2.5 - 3 * 0.2 ** (4 / 3)
    assert sm.nsft_surface(e, ed, G) == pytest.approx(expected, rel=1e-12)


def test_iota_equals_omega1_over_omega2_where_defined_and_is_finite_at_zero():
    for e, ed in [(0.3, 0.2), (-0.1, -0.05), (0.05, -1.0)]:
        r = G.chi / G.xi
        omega1 = ed * (1 + G.lambda1 * G.phi * abs(e) ** (G.phi - 1))
        omega2 = G.lambda2 * r * abs(ed) ** (r - 1)
        assert sm.iota(e, ed, G) == pytest.approx(omega1 / omega2, rel=1e-12)
    assert sm.iota(0.2, 0.0, G) == 0.0 and math.isfinite(sm.nsft_surface(0.2, 0.0, G))


def test_sgasmc_eq27_opposes_sigma():
    assert sm.sgasmc(0.04, 0.5) == pytest.approx(-2 * 0.5 * 0.2 - 0.125 * 0.04)
    assert sm.sgasmc(-0.04, 0.5) == pytest.approx(2 * 0.5 * 0.2 + 0.125 * 0.04)
    assert sm.sgasmc(0.3, 0.0) == 0.0


@pytest.mark.parametrize("law", ["printed", "proof"])
def test_gain_follows_each_reading_on_constant_sigma(law):
    # Constant sigma: k' = a - b k^2 has the closed form k(t) = sqrt(a/b) tanh(sqrt(a b) t) from k(0) = 0.
    g = ChannelGains(alpha=0.5, beta=2.0)
    sigma = 0.25
    if law == "printed":
        a, b = g.alpha * math.sqrt(sigma), 0.5 * g.beta
    else:
        a, b = math.sqrt(g.alpha) * math.sqrt(sigma), math.sqrt(g.beta)
    k, dt = 0.0, 1e-4
    for _ in range(20000):  # 2 s
        k = sm.gain_step(k, sigma, g, law, dt)
    assert k == pytest.approx(math.sqrt(a / b) * math.tanh(math.sqrt(a * b) * 2.0), rel=1e-3)


def test_readings_differ_and_gain_never_negative():
    g = ChannelGains(alpha=0.5, beta=2.0)
    assert sm.gain_rate(0.25, 0.3, g, "printed") != pytest.approx(sm.gain_rate(0.25, 0.3, g, "proof"))
    # sigma = 0 and a large gain: one big step would go negative; k stays >= 0.
    assert sm.gain_step(1.0, 0.0, g, "proof", 10.0) == 0.0
    with pytest.raises(ValueError, match="adaptive law"):
        sm.gain_rate(0.1, 0.1, g, "B")


def test_closed_loop_channel_sigma_dot_is_omega2_u_a():
    # Imposing e'' = -iota + u_a gives sigma' = Omega2 u_a (derivation of Eq. (25)); check numerically.
    e, ed, k, dt = 0.2, 0.1, 0.3, 1e-6
    out = sm.channel_law(e, ed, k, G, "proof", dt)
    edd = out.e_ddot_cmd
    s1 = sm.nsft_surface(e + ed * dt + 0.5 * edd * dt * dt, ed + edd * dt, G)
    assert (s1 - out.sigma) / dt == pytest.approx(sm.omega2(ed, G) * out.u_a, rel=1e-3)
