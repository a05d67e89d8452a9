"""A Modelica user's model wires the package's blocks with ``connect()``, checked with an independent Modelica
toolchain (the ``modelica`` package: its own parser, flattener, causalizer and simulator; not pymoca), and the
simulated observers equal the closed form and the package's Python observers.

The toolchain needs Python >= 3.12, so it lives in an environment of its own (``.ci/run`` makes
``.venv-modelica``); ``NSOMO_MODELICA_PYTHON`` names its interpreter. Its flattener binds each element of a
vector parameter to the whole array literal of a modifier, so the user model sets the gains with ``each``.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nsomo_cosim import make_observer, run_observer
from nsomo_cosim.modelica import source_path

ROOT = Path(__file__).resolve().parents[1]
K = 7.5  # GM gain (1/s), Table 1
STEP_AT, STEP = 0.5, 2.0  # the external torque step (s, N.m)
P0 = 0.5  # initial momentum (N.m.s): a block that started p_hat at 0 would read tau_ext(0) = K p0 = 3.75

USER_MODEL = f"""
model UserLoop "a user's model: one joint's momentum source feeding two observers; the GM's estimate drives a gain"
  block Source "p integrates tau - beta + tau_ext; a torque step at {STEP_AT} s"
    NsomoCosim.RealOutput tau[1];
    NsomoCosim.RealOutput p[1];
    NsomoCosim.RealOutput beta[1];
    NsomoCosim.RealOutput rho[1];
    Real true_ext "the external torque (N.m)";
  initial equation
    p[1] = {P0};
  equation
    tau[1] = 1.0;
    beta[1] = 1.0;
    rho[1] = 0;
    true_ext = if time < {STEP_AT} then 0 else {STEP};
    der(p[1]) = tau[1] - beta[1] + true_ext;
  end Source;
  block Gain
    NsomoCosim.RealInput u;
    NsomoCosim.RealOutput y;
    parameter Real k = 3.0;
  equation
    y = k * u;
  end Gain;
  Source src;
  NsomoCosim.GM gm(n = 1, each K = {K});
  NsomoCosim.NSOMO nsomo(n = 1, each k = 15.0, each mu = 0.6, each alpha = 10.0, each beta_ = 0.4, each k2 = 1.0);
  Gain gain;
equation
  connect(src.tau, gm.tau);
  connect(src.p, gm.p);
  connect(src.beta, gm.beta);
  connect(src.rho, gm.rho);
  connect(src.tau, nsomo.tau);
  connect(src.p, nsomo.p);
  connect(src.beta, nsomo.beta);
  connect(src.rho, nsomo.rho);
  connect(gm.tau_ext[1], gain.u);
end UserLoop;
"""

DRIVER = """
import sys
import numpy as np
from modelica import sim
from modelica.lang.parse import parse

lib, user, out = sys.argv[1:4]
programs = [parse(open(f).read(), f) for f in (lib, user)]
flat = sim.flatten(programs, "UserLoop")
assert flat.is_balanced, "unbalanced"
system = sim.causalize(flat)
grid = np.arange(1501) * 1e-3
# RK45: the NRL's |e|^(1 - beta) has no derivative at e = 0, which an implicit solver's Jacobian needs
r = sim.simulate(system, stop=1.5, times=grid, tolerance=1e-10, method="RK45")
values = np.asarray(r.values)
np.savez(out, time=np.asarray(r.time), **{n: values[i] for i, n in enumerate(r.names)})  # (variables, times)
"""


def _interpreter():
    exe = os.environ.get("NSOMO_MODELICA_PYTHON") or str(ROOT / ".venv-modelica" / "bin" / "python")
    if not Path(exe).is_file():
        pytest.skip(f"the independent Modelica toolchain is not installed ({exe}; .ci/run makes it)")
    return exe


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    exe = _interpreter()
    d = tmp_path_factory.mktemp("mo")
    (d / "user.mo").write_text(USER_MODEL)
    (d / "driver.py").write_text(DRIVER)
    p = subprocess.run([exe, str(d / "driver.py"), str(source_path()), str(d / "user.mo"), str(d / "r.npz")],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    r = dict(np.load(d / "r.npz"))
    grid = np.round(np.arange(1501) * 1e-3, 12)  # the output grid (the result also holds the solver's steps)
    idx = np.array([np.flatnonzero(np.abs(r["time"] - g) <= 1e-12)[-1] for g in grid])
    return grid, {k: v[idx] for k, v in r.items()}


def test_connected_blocks_start_at_zero_and_follow_the_closed_form(run):
    t, r = run
    assert r["gain.u"][0] == 0.0 and r["nsomo.tau_ext[1]"][0] == 0.0  # p_hat(0) = p(0): tau_ext(0) = 0
    assert r["src.p[1]"][0] == P0
    # GM, eq. (14): e' = tau_ext - K e, so r = STEP (1 - exp(-K (t - t_s))) after the step
    closed = np.where(t < STEP_AT, 0.0, STEP * (1 - np.exp(-K * (t - STEP_AT))))
    assert np.max(np.abs(r["gain.u"] - closed)) <= 1e-8
    np.testing.assert_array_equal(r["gain.y"], 3.0 * r["gain.u"])  # connect(gm.tau_ext[1], gain.u)
    assert abs(r["nsomo.tau_ext[1]"][-1] - STEP) <= 1e-4


def test_connected_blocks_equal_the_python_observers(run):
    """The package's observers on the same momentum, sampled at 1 kHz: GM's exact discretisation is the continuous
    solution for this piecewise-linear p; NSOMO's exact flow differs only in the samples just after the jump (the
    step holds the jump inside it), by under 0.25 % of the step, and agrees to 1e-4 N·m 0.1 s later."""
    t, r = run
    p = r["src.p[1]"][:, None]
    one = np.ones_like(p)
    gm = np.asarray(run_observer(make_observer("GM", 1, K=K, discretization="exact"), t, one, p, one)).ravel()
    assert np.max(np.abs(gm - r["gain.u"])) <= 1e-8
    ns = np.asarray(run_observer(make_observer("NSOMO", 1, discretization="exact"), t, one, p, one)).ravel()
    err = np.abs(ns - r["nsomo.tau_ext[1]"])
    assert err.max() <= 0.0025 * STEP
    assert err[t >= STEP_AT + 0.1].max() <= 1e-4


def test_the_package_declares_msl_style_connectors():
    text = source_path().read_text()
    assert 'connector RealInput = input Real' in text and 'connector RealOutput = output Real' in text
    for model in ("GM", "SOMO", "NSOMO"):
        body = text[text.index(f"model {model} "):text.index(f"end {model};")]
        assert "RealInput tau[n]" in body and "RealOutput tau_ext[n]" in body, model
        assert "initial equation" in body and "p_hat[i] = p[i]" in body, model


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
