"""The native FMUs: validity, equality with the Python observers, a second FMI engine, hostile calls."""

import dataclasses
import os
import subprocess
import sys

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from nsomo_cosim import detection, thresholds  # noqa: E402
from nsomo_cosim.fmu.block import make_callbacks  # noqa: E402
from nsomo_cosim.fmu.build import build_observer_fmu, build_plant2dof_fmu  # noqa: E402
from nsomo_cosim.fmu.cache import DISCRETIZATION_NUMBER, QUADRATURE_NUMBER
from nsomo_cosim.fmu.spec import observer_spec  # noqa: E402
from nsomo_cosim.observers import PAPER_TABLE1, observer_from_params  # noqa: E402


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("fmus")
    os.environ["NSOMO_FMU_CACHE"] = str(d / "cache")
    return {"obs2": build_observer_fmu(2, d / "obs2.fmu"), "obs7": build_observer_fmu(7, d / "obs7.fmu"),
            "plant": build_plant2dof_fmu(d / "plant.fmu")}


def test_fmpy_validate(fmus):
    for f in fmus.values():
        assert validate_fmu(str(f)) == []


@pytest.mark.slow
def test_second_checker_fmutool(fmus):
    exe = os.path.join(os.path.dirname(sys.executable), "fmutool")
    if not os.path.exists(exe):
        pytest.skip("fmu-manipulation-toolbox not installed")
    for f in fmus.values():
        p = subprocess.run([exe, "-input", str(f), "-check"], capture_output=True, text=True, timeout=120)
        out = p.stdout + p.stderr
        assert p.returncode == 0, out
        assert "No semantic error" in out and "compliant with FMI-2.0" in out, out


class Driver:
    """Drive an FMU directly through fmpy, collecting its log."""

    def __init__(self, path, n=None):
        self.md = fmpy.read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.msgs = []
        self.cb = make_callbacks(self.msgs)
        self.s = FMU2Slave(guid=self.md.guid, unzipDirectory=fmpy.extract(str(path)),
                           modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="t")
        self.s.instantiate(callbacks=self.cb)

    def vrs(self, base, n):
        return [self.vr[f"{base}[{i + 1}]"] for i in range(n)]

    def last(self):
        return self.msgs[-1][2] if self.msgs else ""

    def close(self):
        self.s.freeInstance()


def _python_reference(kind, disc, t, tau, p, beta, rho, q, dq, ddq, tvdt, quad="rectangle"):
    obs = observer_from_params(dataclasses.replace(PAPER_TABLE1[kind], discretization=disc, quadrature=quad),
                               p.shape[1])
    r = np.empty_like(p)
    obs.reset(p[0])
    for k in range(len(t)):
        r[k] = obs.residual(p[k], tau[k], beta[k], rho[k])
        if k + 1 < len(t):
            obs.advance(tau[k], beta[k], 1e-3, rho[k])  # the step the FMU is given
    lo, up = tvdt.envelope(q, dq, ddq)
    flags = detection.indicator(r, lo, up)
    return r, flags, detection.isolate(flags)


@pytest.mark.parametrize("kind,number,disc,quad", [
    ("GM", 1, "euler", "rectangle"), ("GM", 1, "exact", "rectangle"), ("GM", 1, "tustin", "rectangle"),
    ("SOMO", 2, "euler", "rectangle"), ("SOMO", 2, "implicit", "rectangle"),
    ("NSOMO", 3, "euler", "rectangle"), ("NSOMO", 3, "implicit", "rectangle"), ("NSOMO", 3, "exact", "rectangle"),
    ("NSOMO", 3, "exact", "held-torque"),
    ("GM", 1, "exact", "held-torque"), ("SOMO", 2, "implicit", "held-torque"), ("NSOMO", 3, "implicit", "held-torque"),
    ("GM", 1, "euler", "trapezoid"), ("SOMO", 2, "euler", "trapezoid"), ("NSOMO", 3, "euler", "trapezoid")])
def test_observer_fmu_equals_python_with_tvdt(fmus, kind, number, disc, quad):
    n, N, h = 7, 3000, 1e-3
    rng = np.random.default_rng(number)
    t = h * np.arange(N)
    tau = rng.normal(0, 2, (N, n))
    beta = rng.normal(0, 2, (N, n))
    rho = rng.normal(0, 0.3, (N, n))  # a known internal disturbance (friction compensation)
    ext = 3 * np.sin(3 * t)[:, None] * (np.arange(n) < 4)
    p = np.cumsum(np.r_[np.zeros((1, n)), h * (tau - beta - rho + ext)[:-1]], axis=0) + 0.1
    q, dq = np.sin(t)[:, None] * np.ones(n), np.cos(t)[:, None] * np.ones(n)
    ddq = -q
    W = thresholds.regressor(q, dq, ddq, 0.7)  # a feature range narrower than the signals, so clipping acts
    tvdt = thresholds.TVDT(rng.uniform(-0.5, 0.5, (n, 5)), np.full(n, 0.8), np.full(n, 1.1), 0.7,
                          w_min=np.percentile(W, 20, axis=0), w_max=np.percentile(W, 80, axis=0))
    r_py, flags_py, link_py = _python_reference(kind, disc, t, tau, p, beta, rho, q, dq, ddq, tvdt, quad)
    d = Driver(fmus["obs7"])
    s = d.s
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setInteger([d.vr["observer"], d.vr["discretization"], d.vr["quadrature"]],
                 [number, DISCRETIZATION_NUMBER[disc], QUADRATURE_NUMBER[quad]])
    s.setBoolean([d.vr["tvdt.enabled"]], [True])
    s.setReal([d.vr[f"tvdt.theta[{i + 1},{j + 1}]"] for i in range(n) for j in range(5)], tvdt.theta.ravel().tolist())
    s.setReal(d.vrs("tvdt.v_upper", n), tvdt.v_upper.tolist())
    s.setReal(d.vrs("tvdt.v_lower", n), tvdt.v_lower.tolist())
    s.setReal([d.vr["tvdt.gamma"]], [tvdt.gamma])
    for nm, x in (("w_min", tvdt.w_min), ("w_max", tvdt.w_max)):
        s.setReal([d.vr[f"tvdt.{nm}[{i + 1},{j + 1}]"] for i in range(n) for j in range(5)], x.ravel().tolist())
    s.exitInitializationMode()
    ins = {k: d.vrs(k, n) for k in ("tau", "p", "beta", "rho", "q", "dq", "ddq")}
    out_r, out_c = d.vrs("tau_ext", n), d.vrs("collision", n)
    r_fmu = np.empty_like(p)
    flags_fmu = np.zeros_like(flags_py)
    link_fmu = np.zeros(N, int)
    for k in range(N):
        for name, arr in (("tau", tau), ("p", p), ("beta", beta), ("rho", rho), ("q", q), ("dq", dq), ("ddq", ddq)):
            s.setReal(ins[name], arr[k].tolist())
        s.doStep(currentCommunicationPoint=t[k], communicationStepSize=h)
        r_fmu[k] = s.getReal(out_r)  # doStep outputs r_k of the sample just stepped
        flags_fmu[k] = s.getBoolean(out_c)
        link_fmu[k] = s.getInteger([d.vr["collided_link"]])[0]
    d.close()
    assert np.max(np.abs(r_fmu - r_py)) <= 1e-9
    np.testing.assert_array_equal(flags_fmu, flags_py)
    np.testing.assert_array_equal(link_fmu, link_py)
    assert flags_py.any() and not flags_py.all()  # the test exercises both outcomes


@pytest.mark.slow
def test_fmu_backend_reproduces_python_run():
    from nsomo_cosim.analysis.scenarios import two_dof

    cfg = two_dof.load_config()
    a = two_dof.run(cfg, progress=False)
    b = two_dof.run(cfg, progress=False, backend="fmu")
    for k in ("gm", "somo", "nsomo"):
        assert np.max(np.abs(a["result"][f"{k}.tau_ext"] - b["result"][f"{k}.tau_ext"])) <= 1e-9
    for k in ("GM", "SOMO", "NSOMO"):
        np.testing.assert_allclose(a["metrics"][k]["iae"], b["metrics"][k]["iae"], rtol=1e-12)
        assert a["metrics"][k]["j2_settle_s"] == pytest.approx(b["metrics"][k]["j2_settle_s"], abs=1e-12)


@pytest.mark.slow
def test_libcosim_matches_project_master(tmp_path):
    pytest.importorskip("libcosimpy")
    from nsomo_cosim.analysis import osp

    osp.write_system(tmp_path)
    assert (tmp_path / "OspSystemStructure.xml").is_file()
    a = osp.run_libcosim(tmp_path, 20.0)
    b = osp.run_master(tmp_path, 20.0)
    for k in ("gm", "somo", "nsomo"):
        assert a[k].shape == (20000, 2)
        assert np.max(np.abs(a[k] - b[k])) <= 1e-9
        assert np.max(np.abs(a[k])) > 1.0  # the observers saw the disturbance


def _restart(s, initialised=False):
    """Leave the error state: reset, set up, enter (and optionally leave) initialisation."""
    s.reset()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    if initialised:
        s.exitInitializationMode()


def test_hostile_calls_are_refused_and_logged(fmus):
    d = Driver(fmus["obs2"])
    s = d.s
    with pytest.raises(FMICallException):
        s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
    assert "initialise first" in d.last()
    _restart(s)  # recovers from the error state
    with pytest.raises(FMICallException):
        s.setReal([99999], [1.0])
    assert "unknown Real value reference 99999" in d.last()
    with pytest.raises(FMICallException):  # in the error state everything but reset is refused
        s.setReal([d.vr["nsomo.mu[1]"]], [0.5])
    assert "error state" in d.last()
    _restart(s)
    for name, bad, why in (("nsomo.mu[1]", 1.5, "open interval"), ("nsomo.beta[2]", 0.0, "open interval"),
                           ("gm.K[1]", -1.0, "> 0"), ("somo.Q[2]", float("nan"), "NaN")):
        with pytest.raises(FMICallException):
            s.setReal([d.vr[name]], [bad])
        assert name in d.last() and why in d.last()
        _restart(s)
    with pytest.raises(FMICallException):
        s.setInteger([d.vr["observer"]], [4])
    assert "observer" in d.last()
    _restart(s)
    with pytest.raises(FMICallException):
        s.setInteger([d.vr["discretization"]], [4])
    assert "discretization" in d.last()
    _restart(s)
    s.setInteger([d.vr["observer"], d.vr["discretization"]], [1, 1])  # GM has no implicit update
    with pytest.raises(FMICallException):
        s.exitInitializationMode()
    assert "discretization 1 is not one of GM's (0 euler, 2 exact, 3 tustin)" in d.last()
    _restart(s)
    with pytest.raises(FMICallException):
        s.setInteger([d.vr["quadrature"]], [3])
    assert "quadrature" in d.last()
    _restart(s)
    s.setInteger([d.vr["observer"], d.vr["discretization"], d.vr["quadrature"]], [1, 3, 1])  # tustin: no other
    with pytest.raises(FMICallException):
        s.exitInitializationMode()
    assert "quadrature 1 is not one of GM tustin's" in d.last()
    _restart(s)
    s.setReal([d.vr["tvdt.w_min[1,3]"], d.vr["tvdt.w_max[1,3]"]], [0.5, 0.2])  # an empty feature range
    with pytest.raises(FMICallException):
        s.exitInitializationMode()
    assert "tvdt.w_min[1,3] > tvdt.w_max[1,3]" in d.last()
    for call, needle in ((lambda: s.setReal([d.vr["gm.K[1]"]], [3.0]), "fixed parameter"),
                         (lambda: s.setReal([d.vr["tau_ext[1]"]], [3.0]), "output"),
                         (lambda: s.setReal([d.vr["p[2]"]], [float("inf")]), "p[2]"),
                         (lambda: s.doStep(currentCommunicationPoint=0.0, communicationStepSize=-1e-3),
                          "communicationStepSize")):
        _restart(s, initialised=True)
        with pytest.raises(FMICallException):
            call()
        assert needle in d.last()
    d.close()


def test_fmu_state_save_and_restore(fmus):
    d = Driver(fmus["obs2"])
    s = d.s
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    p, out = d.vrs("p", 2), d.vrs("tau_ext", 2)
    for k in range(5):
        s.setReal(p, [0.01 * k, -0.02 * k])
        s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
    state = s.getFMUstate()
    seq = []
    for k in range(5, 10):
        s.setReal(p, [0.01 * k, -0.02 * k])
        s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
        seq.append(s.getReal(out))
    s.setFMUstate(state)
    for k in range(5, 10):
        s.setReal(p, [0.01 * k, -0.02 * k])
        s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
        assert s.getReal(out) == seq[k - 5]
    s.freeFMUstate(state)
    d.close()


@pytest.mark.parametrize("disc", ["exact", "implicit"])
def test_fmu_state_of_another_instance_carries_its_nsomo_gains(fmus, disc):
    """The exact update's reaching-time table follows the parameters, not the instance: a state taken from an
    instance with other NRL gains and set into this one steps as that instance does (the table is rebuilt), and the
    implicit update's warm start travels with the state."""
    def start(mu):
        d = Driver(fmus["obs2"])
        d.s.setupExperiment(startTime=0.0)
        d.s.enterInitializationMode()
        d.s.setInteger([d.vr["observer"], d.vr["discretization"]], [3, DISCRETIZATION_NUMBER[disc]])
        d.s.setReal(d.vrs("nsomo.mu", 2), [mu, mu])
        d.s.exitInitializationMode()
        return d

    a, b = start(0.6), start(0.2)
    p, out = b.vrs("p", 2), b.vrs("tau_ext", 2)
    for k in range(5):
        for d in (a, b):
            d.s.setReal(p, [0.3 * k, -0.2 * k])
            d.s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
    state = b.s.getFMUstate()
    a.s.setFMUstate(state)  # an FMU state is the whole instance state: b's gains come with it
    diverse = False
    for k in range(5, 12):
        for d in (a, b):
            d.s.setReal(p, [0.3 * k * (-1) ** k, -0.2 * k])
            d.s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
        assert a.s.getReal(out) == b.s.getReal(out)
        diverse |= a.s.getReal(out)[0] != 0.0
    assert diverse
    b.s.freeFMUstate(state)
    a.close()
    b.close()


@pytest.mark.parametrize("tvdt", [False, True])
def test_a_correction_that_overflows_is_refused_by_name(fmus, tvdt):
    """NSOMO's explicit correction of a momentum error of 1e300 N·m·s overflows (|e|^(1+beta)): the update refuses it,
    naming the joint, on the paper's path (fixed thresholds: a loop of its own) and on the general one (TVDT)."""
    d = Driver(fmus["obs2"])
    s = d.s
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setInteger([d.vr["observer"]], [3])
    s.setBoolean([d.vr["tvdt.enabled"]], [tvdt])
    s.exitInitializationMode()
    p = d.vrs("p", 2)
    s.setReal(p, [0.0, 0.0])
    s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
    s.setReal(p, [0.5, 1e300])
    with pytest.raises(FMICallException):
        s.getReal(d.vrs("tau_ext", 2))
    assert "tau_ext[2] is not finite (p[2] = 1e+300, p_hat = " in d.last()
    d.close()


def test_exact_nsomo_refuses_a_beta_below_its_table(fmus):
    """Below beta = 0.01 the tabulated reaching time no longer holds 1e-9: the FMU refuses the exact update there
    when initialisation ends, naming the gain, as NSOMOParams does (tests/test_discretization.py)."""
    d = Driver(fmus["obs2"])
    s = d.s
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setInteger([d.vr["observer"], d.vr["discretization"]], [3, DISCRETIZATION_NUMBER["exact"]])
    s.setReal(d.vrs("nsomo.beta", 2), [0.4, 0.005])
    with pytest.raises(FMICallException):
        s.exitInitializationMode()
    assert "discretization exact needs nsomo.beta[2] >= 0.01" in d.last()
    d.close()


FUZZ = r'''
import random, sys
import fmpy
from fmpy.fmi2 import FMU2Slave
from nsomo_cosim.fmu.block import make_callbacks
path, seed = sys.argv[1], int(sys.argv[2])
md = fmpy.read_model_description(path)
vrs = [v.valueReference for v in md.modelVariables]
msgs = []
cb = make_callbacks(msgs)
s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="fuzz")
s.instantiate(callbacks=cb)
rng = random.Random(seed)
vals = [0.0, 1.0, -1.0, 0.5, 1e300, -1e-300, float("nan"), float("inf"), 2.0, 3.0]
inputs = [v.valueReference for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
t = 0.0
calls = ["setupExperiment", "enterInitializationMode", "exitInitializationMode", "doStep", "setReal", "getReal",
         "setInteger", "getInteger", "setBoolean", "getBoolean", "reset", "terminate", "getFMUstate"]
ok = err = steps_ok = 0
phase = "reset"
for i in range(3000):
    legal = rng.random() < 0.7  # mostly a legal sequence, so doStep succeeds; hostile calls in between
    c = phase if legal else rng.choice(calls)
    try:
        if legal:
            if phase == "reset": s.reset(); t = 0.0; phase = "setup"
            elif phase == "setup": s.setupExperiment(startTime=0.0); phase = "enter"
            elif phase == "enter": s.enterInitializationMode(); phase = "exit"
            elif phase == "exit": s.exitInitializationMode(); phase = "step"
            else:
                if inputs:
                    s.setReal([rng.choice(inputs)], [rng.uniform(-2.0, 2.0)])
                s.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3); t += 1e-3; steps_ok += 1
        elif c == "setupExperiment": s.setupExperiment(startTime=0.0); t = 0.0
        elif c == "enterInitializationMode": s.enterInitializationMode()
        elif c == "exitInitializationMode": s.exitInitializationMode()
        elif c == "doStep":
            h = rng.choice([1e-3, 1e-3, 1e-3, 0.0, -1.0, 0.5])
            s.doStep(currentCommunicationPoint=rng.choice([t, t, t + 1.0]), communicationStepSize=h); t += h
        elif c == "setReal": s.setReal([rng.choice(vrs + [10**6])], [rng.choice(vals)])
        elif c == "getReal": s.getReal([rng.choice(vrs + [10**6])])
        elif c == "setInteger": s.setInteger([rng.choice(vrs + [10**6])], [rng.choice([0, 1, 2, 3, 4, -7])])
        elif c == "getInteger": s.getInteger([rng.choice(vrs)])
        elif c == "setBoolean": s.setBoolean([rng.choice(vrs)], [rng.choice([True, False])])
        elif c == "getBoolean": s.getBoolean([rng.choice(vrs)])
        elif c == "reset": s.reset(); t = 0.0; phase = "setup"
        elif c == "terminate": s.terminate()
        elif c == "getFMUstate": st = s.getFMUstate(); s.setFMUstate(st); s.freeFMUstate(st)
        ok += 1
    except Exception:
        err += 1
        phase = "reset"  # start the legal sequence over
s.freeInstance()
assert all(isinstance(m[2], str) and m[2] for m in msgs)
print("calls", ok + err, "ok", ok, "refused", err, "messages", len(msgs), "doStep_ok", steps_ok)
'''


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_randomised_hostile_sequences_never_crash(fmus, tmp_path, seed):
    script = tmp_path / "fuzz.py"
    script.write_text(FUZZ)
    for key in ("obs2", "plant"):
        p = subprocess.run([sys.executable, str(script), str(fmus[key]), str(seed)], capture_output=True,
                           text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-2000:]
        counts = dict(zip(p.stdout.split()[::2], map(int, p.stdout.split()[1::2]), strict=True))
        assert counts["doStep_ok"] >= 300 and counts["refused"] >= 100, counts  # both states are exercised


def test_unstable_step_is_discarded_and_the_state_kept(fmus):
    """h K >= 2 makes explicit GM unstable: fmi2Discard with the bound named; the instance stays usable."""
    d = Driver(fmus["obs2"])
    s = d.s
    s.setupExperiment(startTime=0.0)
    s.setInteger([d.vr["observer"]], [1])  # GM, K = 7.5 1/s (default)
    s.enterInitializationMode()
    s.exitInitializationMode()
    p, out = d.vrs("p", 2), d.vrs("tau_ext", 2)
    s.setReal(p, [0.3, -0.1])
    with pytest.raises(FMICallException) as exc:
        s.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.5)
    assert exc.value.status == 2  # fmi2Discard
    assert "unstable" in d.last() and "below 0.266667 s" in d.last()
    s.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.2)  # h K = 1.5 < 2: accepted
    s.setReal(p, [0.3, -0.1])
    s.doStep(currentCommunicationPoint=0.2, communicationStepSize=0.2)
    assert np.all(np.isfinite(s.getReal(out)))
    d.close()


@pytest.mark.parametrize("kind, gains", [
    (1, {"gm.K": 4.0}),  # h K = 0.5 * 4 = 2 exactly
    (3, {"nsomo.k": 0.6, "nsomo.k2": 1.0, "nsomo.mu": 0.6}),  # h k (1 + k2) / mu = 0.5 * 0.6 * 2 / 0.6 = 1 at 0.5 s
])
def test_the_stability_bound_is_refused_at_equality(fmus, kind, gains):
    """h·gain = 2 puts the explicit update's pole on the unit circle (|1 - h gain| = 1): refused, as the docs say
    (>= 2); just below it is accepted."""
    d = Driver(fmus["obs2"])
    s = d.s
    s.setupExperiment(startTime=0.0)
    s.setInteger([d.vr["observer"]], [kind])
    for k, v in gains.items():
        s.setReal(d.vrs(k, 2), [v, v])
    s.enterInitializationMode()
    s.exitInitializationMode()
    h = 0.5 if kind == 1 else 1.0  # NSOMO: 1.0 * 0.6 * 2 / 0.6 = 2 exactly
    with pytest.raises(FMICallException) as exc:
        s.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
    assert exc.value.status == 2 and "is 2 >= 2" in d.last(), d.last()
    s.doStep(currentCommunicationPoint=0.0, communicationStepSize=h * (1 - 1e-9))  # just inside: accepted
    d.close()


def test_spec_refuses_bad_joint_count():
    with pytest.raises(ValueError, match="number of joints"):
        observer_spec(0)


def test_docs_variable_table_is_generated_from_the_spec():
    """docs/fmu-variables.md is what 'nsomo-cosim fmu variables' writes: regenerate it when the spec changes."""
    from pathlib import Path

    from nsomo_cosim.fmu.spec import plant2dof_spec, variables_markdown

    page = (Path(__file__).resolve().parents[1] / "docs" / "fmu-variables.md").read_text()
    assert page == "\n".join([variables_markdown(observer_spec(2)), variables_markdown(plant2dof_spec())])
    assert "| `nsomo.mu[i]` | Real | parameter |  | 0.6 |" in page and "`tau_ext_in[i]`" in page


def test_fmu_block_errors_name_the_call_and_the_time():
    """FMUBlock turns an FMU's refusal into one FMUError naming the block, the call, the time and the FMU's
    own message; a feedthrough block's do_step resends inputs changed after evaluate (here a NaN, refused)."""
    from nsomo_cosim.fmu.block import FMUBlock, FMUError
    from nsomo_cosim.fmu.cache import cached_fmu

    b = FMUBlock("obs", cached_fmu("observer", 2), parameters={"observer": 3})
    b.setup(0.0)
    for k in b.inputs:
        b.u[k] = np.zeros(2)
    b.evaluate(0.0)
    b.do_step(0.0, 1e-3)
    b.u["p"] = np.array([np.nan, 0.0])
    with pytest.raises(FMUError, match=r"FMU block 'obs' \(nsomo_observer\) failed in evaluate at t = 0.5 s: .*"
                                       r"p\[1\] = nan is NaN or infinite"):
        b.evaluate(0.5)
    b.setup(0.0)
    for k in b.inputs:
        b.u[k] = np.zeros(2)
    b.evaluate(0.001)
    b.u["tau"] = np.array([0.0, np.inf])  # changed after evaluate: do_step must send it
    with pytest.raises(FMUError, match=r"failed in doStep at t = 0.001 s: .*tau\[2\] = inf is NaN or infinite"):
        b.do_step(0.001, 1e-3)
    b.terminate()


@pytest.mark.parametrize("params, needle", [
    ({"observer": "GM"}, "parameter observer must be a number, got 'GM'"),
    ({"observer": 1.5}, "parameter observer is an Integer, got 1.5"),  # fmi2SetInteger would take it as 1
    ({"observer": True}, "not booleans"),
    ({"gm.K": float("nan")}, "parameter gm.K must be finite numbers"),
])
def test_fmu_block_refuses_parameter_values_the_variable_cannot_hold(params, needle):
    from nsomo_cosim.fmu.block import FMUBlock
    from nsomo_cosim.fmu.cache import cached_fmu

    with pytest.raises(ValueError, match="FMU block 'obs'") as err:
        FMUBlock("obs", cached_fmu("observer", 2), parameters=params)
    assert needle in str(err.value)


def test_fmu_block_refuses_what_is_not_an_fmu_and_inputs_of_the_wrong_size(tmp_path):
    import zipfile

    from nsomo_cosim.fmu.block import FMUBlock
    from nsomo_cosim.fmu.cache import cached_fmu

    (tmp_path / "junk.fmu").write_bytes(b"not a zip")
    with zipfile.ZipFile(tmp_path / "empty.fmu", "w") as z:
        z.writestr("a.txt", "x")
    for f in ("junk.fmu", "empty.fmu"):
        with pytest.raises(ValueError, match="is not an FMU"):
            FMUBlock("x", tmp_path / f)
    with pytest.raises(FileNotFoundError, match="FMU not found"):
        FMUBlock("x", tmp_path / "none.fmu")
    b = FMUBlock("obs", cached_fmu("observer", 2))
    b.setup(0.0)
    for k in b.inputs:
        b.u[k] = np.zeros(2)
    b.u["tau"] = np.zeros(3)
    with pytest.raises(ValueError, match=r"FMU block 'obs': input tau must have 2 value\(s\), got shape \(3,\)"):
        b.evaluate(0.0)
    b.terminate()
