import numpy as np
import pytest

from nsomo_cosim import reaching_laws as rl


def test_nrl_closed_form_values():
    S = np.array([-2.0, -0.3, 0.0, 0.01, 1.7])
    k, mu, a, b, k2 = 15.0, 0.6, 10.0, 0.4, 1.3
    got = rl.nrl(S, k, mu, a, b, k2)
    for s, g in zip(S, got, strict=True):
        x = abs(s)
        expect = -k / (mu + (1 - mu) * np.exp(-a * x)) * (x ** (1 - b) + k2 * x ** (1 + b)) * np.sign(s)
        assert g == pytest.approx(expect, rel=1e-14, abs=0)
    assert got[2] == 0.0  # sgn(0) = 0


def test_nrl_is_odd_and_theorem1_sign():
    S = np.linspace(-5, 5, 2001)
    v = rl.nrl(S, 15, 0.6, 10, 0.4)
    np.testing.assert_allclose(v, -v[::-1], rtol=0, atol=1e-12)
    assert np.all(S * v <= 0)
    assert np.all(S[S != 0] * v[S != 0] < 0)


def test_nrl_gain_limits():
    assert rl.nrl_gain(0.0, 15, 0.6, 10) == pytest.approx(15)
    assert rl.nrl_gain(1e3, 15, 0.6, 10) == pytest.approx(15 / 0.6)


def test_nrl_reduces_to_dprrl_when_mu_near_1():
    S = np.linspace(-3, 3, 61)
    a = rl.nrl(S, 2.0, 1 - 1e-12, 5.0, 0.3, 0.7)
    b = rl.double_power_rate(S, 2.0, 1.4, 0.3)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_other_laws():
    S = np.array([-1.0, 0.0, 2.0])
    np.testing.assert_array_equal(rl.constant_rate(S, 3.0), [3.0, 0.0, -3.0])
    np.testing.assert_allclose(rl.exponential(S, 1.0, 2.0), [3.0, 0.0, -5.0])
    np.testing.assert_allclose(rl.power_rate(S, 2.0, 0.5), [2.0, 0.0, -2.0 * np.sqrt(2.0)])


@pytest.mark.parametrize(
    "kwargs,name",
    [
        (dict(k=15, mu=1.0, alpha=10, beta=0.4), "mu"),
        (dict(k=15, mu=0.6, alpha=10, beta=0.0), "beta"),
        (dict(k=-1, mu=0.6, alpha=10, beta=0.4), "k"),
        (dict(k=15, mu=0.6, alpha=0, beta=0.4), "alpha"),
        (dict(k=15, mu=np.nan, alpha=10, beta=0.4), "mu"),
    ],
)
def test_nrl_refuses_bad_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        rl.nrl(0.5, **kwargs)
