"""FMUs generated from the Modelica source (pymoca -> CasADi C code -> the shared FMI glue) against the hand-written
observer FMU on the same inputs, and against both FMI checkers."""

import os
import subprocess
import sys

import fmpy
import numpy as np
import pytest
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from nsomo_cosim.fmu.block import make_callbacks
from nsomo_cosim.fmu.build import build_modelica_fmu, build_observer_fmu


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("mo")
    out = {k: build_modelica_fmu(k, d / f"mo_{k}.fmu", n=3) for k in ("GM", "SOMO", "NSOMO")}
    out["hand"] = build_observer_fmu(3, d / "observer3.fmu")
    return out


def _run(path, n, series, setup=None):
    md = fmpy.read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="t")
    s.instantiate(callbacks=make_callbacks([]))
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    if setup:
        setup(s, vr)
    s.exitInitializationMode()
    ins = {k: [vr[f"{k}[{i + 1}]"] for i in range(n)] for k in series}
    out = [vr[f"tau_ext[{i + 1}]"] for i in range(n)]
    N = next(iter(series.values())).shape[0]
    r = np.empty((N, n))
    for k in range(N):
        for name, arr in series.items():
            s.setReal(ins[name], arr[k].tolist())
        s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
        r[k] = s.getReal(out)
    s.terminate()
    s.freeInstance()
    return r


@pytest.mark.slow
@pytest.mark.parametrize("kind,number", [("GM", 1), ("SOMO", 2), ("NSOMO", 3)])
def test_modelica_fmu_equals_the_hand_written_fmu(fmus, kind, number):
    assert validate_fmu(str(fmus[kind])) == []
    n, N, h = 3, 2000, 1e-3
    rng = np.random.default_rng(number)
    t = h * np.arange(N)
    tau, beta, rho = rng.normal(0, 2, (N, n)), rng.normal(0, 2, (N, n)), rng.normal(0, 0.3, (N, n))
    p = np.cumsum(np.r_[np.zeros((1, n)), h * (tau - beta - rho + 3 * np.sin(3 * t)[:, None])[:-1]], 0) + 0.1
    series = {"tau": tau, "p": p, "beta": beta, "rho": rho}
    r_mo = _run(fmus[kind], n, series)
    r_hand = _run(fmus["hand"], n, series, lambda s, vr: s.setInteger([vr["observer"]], [number]))
    assert np.max(np.abs(r_mo - r_hand)) <= 1e-9
    assert np.abs(r_hand).max() > 0.5


@pytest.mark.slow
def test_fmutool_accepts_the_modelica_fmus(fmus):
    exe = os.path.join(os.path.dirname(sys.executable), "fmutool")
    if not os.path.exists(exe):
        pytest.skip("fmu-manipulation-toolbox not installed")
    for k in ("GM", "SOMO", "NSOMO"):
        p = subprocess.run([exe, "-input", str(fmus[k]), "-check"], capture_output=True, text=True, timeout=120)
        assert p.returncode == 0 and "No semantic error" in p.stdout + p.stderr, p.stdout + p.stderr


def test_only_observer_models_become_fmus(tmp_path):
    with pytest.raises(ValueError, match="observer models"):
        build_modelica_fmu("TwoLinkArm", tmp_path / "arm.fmu")
    with pytest.raises(ValueError, match="number of joints"):
        build_modelica_fmu("GM", tmp_path / "gm.fmu", n=0)


def test_fmu_build_from_modelica_on_the_command_line(tmp_path, capsys):
    from nsomo_cosim.analysis.cli import main

    out = tmp_path / "gm.fmu"
    assert main(["fmu", "build", "--from-modelica", "GM", "--joints", "2", "--out", str(out)]) == 0
    assert validate_fmu(str(out)) == [] and "built" in capsys.readouterr().out
