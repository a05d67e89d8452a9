import math

import control as ct
import numpy as np
import pytest
from scipy.integrate import quad

from nsomo_cosim.analysis import bandwidth as bw
from nsomo_cosim.observers import PAPER_TABLE1

DB3 = -20 * math.log10(math.sqrt(2))


@pytest.mark.parametrize("K", [7.5, 66.5, 300.0])
def test_gm_continuous_bandwidth_is_K(K):
    assert float(ct.bandwidth(bw.gm_continuous(K), dbdrop=DB3)) == pytest.approx(K, rel=1e-6)


@pytest.mark.parametrize("K", [7.5, 200.0])
def test_gm_discrete_bandwidth_closed_form(K):
    h = 1e-3
    a = 1 - h * K
    w = math.acos((1 + a * a - 2 * (h * K) ** 2) / (2 * a)) / h
    assert bw.discrete_bandwidth(bw.gm_discrete_euler(K, h)) == pytest.approx(w, rel=1e-6)


def test_noise_gains_closed_form():
    tr = bw.gm_noise_transfers(7.5, 1e-3)
    cf = bw.gm_noise_gains_closed_form(7.5, 1e-3)
    assert bw.noise_gain_rms(tr["p_to_r"]) == pytest.approx(cf["p_to_r"], rel=1e-9)
    assert bw.noise_gain_rms(tr["tau_to_r"]) == pytest.approx(cf["tau_to_r"], rel=1e-6)


def test_describing_functions_closed_forms():
    A = 0.37
    ns, ng = bw.somo_df(A)
    assert ng == pytest.approx(4 / (math.pi * A), rel=1e-3)
    c = 4 / math.pi * quad(lambda t: math.sin(t) ** 1.5, 0, math.pi / 2)[0]
    assert ns == pytest.approx(c / math.sqrt(A), rel=1e-3)


def test_equivalent_bandwidth_confirmed_by_simulation():
    w = bw.nsomo_equivalent_bandwidth(5.0, PAPER_TABLE1["NSOMO"])
    assert bw.simulated_gain(PAPER_TABLE1["NSOMO"], 5.0, w) == pytest.approx(1 / math.sqrt(2), abs=0.02)
    ws = bw.somo_equivalent_bandwidth(5.0, PAPER_TABLE1["SOMO"])
    assert bw.simulated_gain(PAPER_TABLE1["SOMO"], 5.0, ws) == pytest.approx(1 / math.sqrt(2), abs=0.02)


@pytest.mark.parametrize("w, amplitude", [(20.0, 5.0), (8.0, 2.0)])
def test_tuner_equal_bandwidth(w, amplitude):
    """What the tuner promises, measured on the observers themselves (a simulation, not its own formulas):
    every tuned observer passes a sine of that amplitude at the target frequency with gain 1/sqrt(2)."""
    tuned = bw.tune_equal_bandwidth(w, amplitude)
    assert set(tuned) == {"GM", "SOMO", "NSOMO"}
    for k, p in tuned.items():
        assert bw.simulated_gain(p, amplitude, w) == pytest.approx(1 / math.sqrt(2), abs=0.02), k
        # and not at a frequency twice as high: the bandwidth is where it is said to be
        assert bw.simulated_gain(p, amplitude, 2 * w) < 0.66, k


def test_bad_arguments():
    with pytest.raises(ValueError, match="K"):
        bw.gm_continuous(-1.0)
    with pytest.raises(ValueError, match="amplitude"):
        bw.nsomo_equivalent_bandwidth(0.0)
    assert np.isfinite(bw.nsomo_df(0.1))


def test_gm_discrete_transfer_function_matches_the_observer_code():
    """The module's discrete GM transfer function against the observer itself (nsomo_cosim.observers, not the
    module): a sinusoidal external torque through run_observer, steady-state amplitude by projection. At
    K h = 0.2 the discrete gain differs from the continuous K/(s+K) by 3.7 %, so this tells them apart."""
    from nsomo_cosim.observers import GM, GMParams, run_observer

    K, w, h = 200.0, 150.0, 1e-3
    mag = abs(complex(bw.gm_discrete_euler(K, h)(np.exp(1j * w * h))))
    t = np.arange(int(20 / h) + 1) * h
    p = ((1 - np.cos(w * t)) / w)[:, None]  # momentum of tau_ext = sin(w t) with tau = beta = 0
    z = np.zeros_like(p)
    r = run_observer(GM(GMParams(K), 1), t, z, p, z)[:, 0]
    tail = t > 5
    amp = math.hypot(2 * np.mean(r[tail] * np.sin(w * t[tail])), 2 * np.mean(r[tail] * np.cos(w * t[tail])))
    assert amp == pytest.approx(mag, rel=2e-3)
    assert abs(amp - K / math.hypot(K, w)) > 0.03
