"""Whole-log observer runs in compiled code (run_observer(..., backend="c")): the FMU's C update over a series
and a batch, checked against the Python observers (a second implementation) and for its refusals."""

import dataclasses

import numpy as np
import pytest

from nsomo_cosim.cbuild import build_library
from nsomo_cosim.fmu import native
from nsomo_cosim.observers import PAPER_TABLE1, observer_from_params, run_observer

PAIRS = [("GM", "euler"), ("GM", "exact"), ("GM", "tustin"), ("SOMO", "euler"), ("SOMO", "implicit"),
         ("NSOMO", "euler"), ("NSOMO", "implicit"), ("NSOMO", "exact")]
#: every pair with the quadratures other than the rectangle (GM tustin takes none)
QUAD_CASES = [(k, d, q) for k, d in PAIRS if d != "tustin" for q in ("held-torque", "trapezoid")]


def _log(N=3000, batch=(), n=3, seed=0, gaps=True):
    rng = np.random.default_rng(seed)
    dt = np.full(N - 1, 1e-3)
    if gaps:
        dt[[500, 1700]] = [4.2e-3, 9.9e-3]  # dropped samples: crossed in sub-steps
    t = np.r_[0.0, np.cumsum(dt)]
    shape = (N, *batch, n)
    tau, beta, rho = rng.normal(0, 2, shape), rng.normal(0, 2, shape), rng.normal(0, 0.3, shape)
    ext = 3 * np.sin(3 * t).reshape(N, *([1] * (len(batch) + 1)))
    p = np.cumsum(np.concatenate([np.zeros((1, *batch, n)), dt.reshape(-1, *([1] * (len(batch) + 1)))
                                  * (tau - beta - rho + ext)[:-1]]), 0)
    return t, tau, p, beta, rho


@pytest.mark.parametrize("kind,disc", PAIRS)
def test_c_backend_equals_python_with_gaps_rho_and_a_batch_of_gains(kind, disc):
    t, tau, p, beta, rho = _log(batch=(2, 2))
    base = dataclasses.replace(PAPER_TABLE1[kind], discretization=disc)
    gain = {"GM": "K", "SOMO": "Q", "NSOMO": "k"}[kind]
    par = dataclasses.replace(base, **{gain: np.array([[0.5], [2.0]])[:, None] * getattr(base, gain)})  # (2,1,1)
    kw = dict(rho=rho, max_step=2.5e-3)
    r_py = run_observer(observer_from_params(par, 3), t, tau, p, beta, **kw)
    r_c = run_observer(observer_from_params(par, 3), t, tau, p, beta, backend="c", **kw)
    assert r_c.shape == r_py.shape == p.shape
    assert np.max(np.abs(r_c - r_py)) <= 1e-12 * max(1.0, np.abs(r_py).max())
    assert np.abs(r_py).max() > 0.1  # the residuals are not trivially zero


@pytest.mark.slow
@pytest.mark.parametrize("kind,disc,quad", QUAD_CASES)
def test_c_backend_quadratures_equal_python_with_gaps_and_rho(kind, disc, quad):
    t, tau, p, beta, rho = _log(batch=(2,))
    par = dataclasses.replace(PAPER_TABLE1[kind], discretization=disc, quadrature=quad)
    kw = dict(rho=rho, max_step=2.5e-3)
    r_py = run_observer(observer_from_params(par, 3), t, tau, p, beta, **kw)
    r_c = run_observer(observer_from_params(par, 3), t, tau, p, beta, backend="c", **kw)
    r_rect = run_observer(observer_from_params(dataclasses.replace(par, quadrature="rectangle"), 3), t, tau, p, beta,
                          **kw)
    assert np.max(np.abs(r_c - r_py)) <= 1e-12 * max(1.0, np.abs(r_py).max())
    assert np.abs(r_py - r_rect).max() > 1e-3  # the quadrature is in effect


def test_c_backend_refusals_are_one_line_errors():
    t, tau, p, beta, _ = _log(N=200, gaps=False)
    obs = observer_from_params(PAPER_TABLE1["NSOMO"], 3)
    bad = p.copy()
    bad[57, 1] = np.nan
    with pytest.raises(ValueError, match=r"p contains NaN or inf \(first at index \(57, 1\)\)"):
        run_observer(obs, t, tau, bad, beta, backend="c")
    gm = observer_from_params(dataclasses.replace(PAPER_TABLE1["GM"], K=2500.0), 3)  # h K = 2.5: unstable
    with pytest.raises(ValueError, match="unstable"):
        run_observer(gm, t, tau, p, beta, backend="c")
    with pytest.raises(ValueError, match="backend must be"):
        run_observer(obs, t, tau, p, beta, backend="cuda")


def test_without_a_compiler_c_says_so_and_auto_falls_back(monkeypatch):
    t, tau, p, beta, _ = _log(N=300, gaps=False)
    obs = observer_from_params(PAPER_TABLE1["SOMO"], 3)
    ref = run_observer(obs, t, tau, p, beta)
    monkeypatch.setattr(native, "available", lambda: False)
    with pytest.raises(FileNotFoundError, match="needs a C compiler"):
        run_observer(obs, t, tau, p, beta, backend="c")
    np.testing.assert_array_equal(run_observer(obs, t, tau, p, beta, backend="auto"), ref)


def test_a_subclass_is_not_run_as_the_compiled_update():
    """A user's subclass of NSOMO (here one that adds a fixed bias to the residual) is not what the C update
    computes: backend 'auto' runs it in Python (its override shows), 'c' refuses it."""
    from nsomo_cosim.observers import NSOMO

    class Biased(NSOMO):
        def residual(self, p, tau=None, beta=None, rho=None):
            return super().residual(p, tau, beta, rho) + 0.25

    t, tau, p, beta, _ = _log(N=300, gaps=False)
    plain = run_observer(observer_from_params(PAPER_TABLE1["NSOMO"], 3), t, tau, p, beta, backend="c")
    biased = Biased(PAPER_TABLE1["NSOMO"], 3)
    np.testing.assert_allclose(run_observer(biased, t, tau, p, beta, backend="auto"), plain + 0.25, atol=1e-9)
    with pytest.raises(ValueError, match="Biased is a subclass"):
        run_observer(biased, t, tau, p, beta, backend="c")


def test_a_library_that_compiles_with_warnings_is_refused(tmp_path, monkeypatch):
    """build_library holds the C sources to the FMUs' rule (-Wall -Wextra, a warning is an error): every library
    the package builds passes it (the tests build them all), and a source with a warning does not. A cache of its
    own, so no library cached by another run can stand in for the compile."""
    monkeypatch.setenv("NSOMO_FMU_CACHE", str(tmp_path / "cache"))
    src = tmp_path / "warn.c"
    src.write_text("int nsomo_warn(void) { int unused_variable; return 0; }\n")
    with pytest.raises(RuntimeError, match=r"gave warnings \(treated as errors\):(?s:.*)unused_variable"):
        build_library("nsomo_test_warn", [src], [])
    src.write_text("int nsomo_warn(void) { return 0; }\n")
    assert build_library("nsomo_test_warn", [src], []).is_file()


def test_nsomo_implicit_c_follows_a_changing_step():
    """Steps of 1 and 20 ms at random (no gap sub-stepping): the C update, which keeps ln(h k) per step and ln mu,
    ln k2 per instance, equals the Python one to round-off (a logarithm kept from another step would bracket the
    root wrongly: 0.17 N·m off)."""
    from nsomo_cosim.observers import NSOMOParams

    rng = np.random.default_rng(3)
    n, N = 7, 4000
    t = np.r_[0.0, np.cumsum(np.where(rng.random(N - 1) < 0.5, 1e-3, 2e-2))]
    tau, beta = rng.normal(0, 5, (N, n)), rng.normal(0, 1, (N, n))
    p = np.cumsum(rng.normal(0, 0.5, (N, n)), 0)
    obs = observer_from_params(NSOMOParams(discretization="implicit", mu=[0.3, 0.6, 0.9, 0.6, 0.6, 0.6, 0.6],
                                           k2=[1.0, 2.0, 0.5, 1.0, 1.0, 1.0, 1.0]), n)
    a = run_observer(obs, t, tau, p, beta, backend="python", max_step=1.0)
    b = run_observer(obs, t, tau, p, beta, backend="c", max_step=1.0)
    assert np.abs(a).max() > 10.0
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)


def test_observe_2dof_equals_the_sensor_model_and_observer_blocks_with_quantisation():
    """The one-pass chain of ``run paper-2dof --backend compiled`` (fmus/plant2dof/observe_run.c) against the
    blocks it replaces, stepped by the master over the same recorded run: a noisy, quantised sensor of three
    seeds (every signal a different step), the 2-link model terms, GM, SOMO (implicit) and NSOMO (exact), all
    bit for bit; a NaN in the run is refused in one line naming the observer and the sample."""
    from nsomo_cosim.blocks import ModelTerms, ObserverBlock, Playback, Sensor, SensorNoise
    from nsomo_cosim.master import Master
    from nsomo_cosim.robot_model import TwoLinkArm

    h, N = 1e-3, 1501
    m = Master(h)
    t = 1_000_000 * np.arange(N, dtype=np.int64) / 1e9  # the master's integer-nanosecond clock
    rng = np.random.default_rng(3)
    q = np.cumsum(rng.normal(0, 1e-3, (N, 2)), 0) + [0.3, -0.4]
    dq, tau = np.gradient(q, h, axis=0), np.sin(7 * t)[:, None] * [2.0, -1.5] + rng.normal(0, 0.01, (N, 2))
    noise = (SensorNoise(1e-3, 2.5e-4), SensorNoise(2e-3, 1e-3), SensorNoise(5e-3, 2e-3))
    params = {"GM": PAPER_TABLE1["GM"], "SOMO": dataclasses.replace(PAPER_TABLE1["SOMO"], discretization="implicit"),
              "NSOMO": dataclasses.replace(PAPER_TABLE1["NSOMO"], discretization="exact")}
    seeds = [4, 5, 6]
    arm = TwoLinkArm()
    got = native.observe_2dof(arm, t, q, dq, tau, Sensor("s", 2, *noise, seed=seeds), params)
    B = len(seeds)
    m.add(Playback("plant", t, {k: np.broadcast_to(v[:, None], (N, B, 2)) for k, v in (("q", q), ("dq", dq),
                                                                                       ("tau", tau))}),
          Sensor("sensor", 2, *noise, seed=seeds), ModelTerms("model", arm),
          *[ObserverBlock(k.lower(), observer_from_params(p, 2)) for k, p in params.items()])
    wires = [("plant.q", "sensor.q"), ("plant.dq", "sensor.dq"), ("plant.tau", "sensor.tau"),
             ("sensor.q_meas", "model.q"), ("sensor.dq_meas", "model.dq")]
    for k in params:
        wires += [("sensor.tau_meas", f"{k.lower()}.tau"), ("model.p", f"{k.lower()}.p"),
                  ("model.beta", f"{k.lower()}.beta")]
    res = m.interconnect(wires).run(t[-1], record=["sensor.tau_meas"] + [f"{k.lower()}.tau_ext" for k in params],
                                    progress=False)
    assert np.all(np.abs(res["sensor.tau_meas"] / 2e-3 - np.round(res["sensor.tau_meas"] / 2e-3)) < 1e-9)
    for k in params:
        assert got[k].shape == (N, B, 2)
        np.testing.assert_array_equal(got[k], res[f"{k.lower()}.tau_ext"], err_msg=k)
    assert np.ptp(got["GM"]) > 0.1
    bad = tau.copy()
    bad[700, 1] = np.nan
    with pytest.raises(native.InputError, match=r"^signal tau contains NaN or inf \(first at index \(700, 1\)\)$"):
        native.observe_2dof(arm, t, q, dq, bad, Sensor("s", 2, *noise, seed=seeds), params)
    gap = t.copy()
    gap[900:] += 10.0  # a 10-s step: the explicit GM update refuses it, in the C pass, naming the sample
    with pytest.raises(native.InputError, match=r"^GM \(C\): .*unstable.*\(at sample 899\)$"):
        native.observe_2dof(arm, gap, q, dq, tau, Sensor("s", 2, *noise, seed=seeds), params)
    with pytest.raises(native.InputError, match="a sensor of 2 joints, got 3"):
        native.observe_2dof(arm, t, q, dq, tau, Sensor("s", 3, seed=seeds), params)
    with pytest.raises(native.InputError, match=r"^signal q must have shape \(\.\.\., 2\), got \(1501, 1\)$"):
        native.observe_2dof(arm, t, q[:, :1], dq, tau, Sensor("s", 2, *noise, seed=seeds), params)
