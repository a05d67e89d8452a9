import numpy as np
import pytest

from nsomo_cosim import metrics as M


def test_xcorr_delay_recovers_known_shift():
    h = 1e-3
    t = np.arange(0, 20, h)
    truth = 5 * np.sin(t)
    for lag in (0.0, 0.0137, 0.15):
        est = 0.8 * 5 * np.sin(t - lag)
        d = M.xcorr_delay(est, truth, h, 1000, 1000 + int(round(4 * np.pi / h)), 0.5)
        assert d == pytest.approx(lag, abs=2e-4)


def test_iae_and_rise_and_settling_closed_forms():
    h, K = 1e-4, 7.5
    t = np.arange(0, 3, h)
    truth = np.where(t >= 0, 10.0, 0.0)
    est = 10 * (1 - np.exp(-K * t))
    assert M.iae(est, truth, h) == pytest.approx(10 / K * (1 - np.exp(-K * 3)), rel=1e-3)
    st = M.settling_times(est, truth, t, [0.0], band=0.05, t_next=2.9)
    assert st[0] == pytest.approx(np.log(10 / 0.05) / K, abs=2 * h)
    assert M.rise_time(est, t, 10.0, 0.97, 0.0) == pytest.approx(-np.log(0.03) / K, abs=2 * h)


def test_hold_rms_uses_second_half():
    t = np.arange(0, 2, 0.001)
    truth = np.zeros_like(t)
    est = np.where((t % 1.0) < 0.5, 100.0, 0.1)
    assert M.hold_rms(est, truth, t, [0.0, 1.0], t_end=2.0) == pytest.approx(0.1)


def test_xcorr_delay_needs_whole_periods_of_a_sine():
    """The documented pitfall of the unnormalised correlation: a part period moves the peak (here past the sign)."""
    h = 1e-3
    t = h * np.arange(20001)
    est, truth = np.sin(t - 0.02), np.sin(t)
    assert M.xcorr_delay(est, truth, h, 5000, 19500) == pytest.approx(-0.020, abs=1e-3)
    assert M.xcorr_delay(est, truth, h, 5000, 5000 + int(round(4 * np.pi / h))) == pytest.approx(0.020, abs=1e-4)


def test_valid_correlation_is_scipy_signals_bit_for_bit():
    """The correlation xcorr_delay uses is scipy.signal.correlate(mode="valid", method="fft") to the last bit (the
    same FFTs), on lengths that pad differently, so Table 2's delays stay what they were."""
    from scipy import signal

    from nsomo_cosim.metrics import valid_correlation

    rng = np.random.default_rng(1)
    for n, extra in ((1000, 1000), (12567, 1001), (20001, 999), (7, 0)):
        a, b = rng.normal(size=n + extra), rng.normal(size=n)
        np.testing.assert_array_equal(valid_correlation(a, b), signal.correlate(a, b, mode="valid", method="fft"))
        batch = rng.normal(size=(n + extra, 3))  # a batch along axis 1: each column as scipy correlates it alone
        got = valid_correlation(batch, b)
        for j in range(3):
            np.testing.assert_array_equal(got[:, j], signal.correlate(batch[:, j], b, mode="valid", method="fft"))
    with pytest.raises(ValueError, match="at least as long as a 1-D one"):
        valid_correlation(np.ones(3), np.ones(4))
