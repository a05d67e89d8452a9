"""The compiled co-simulation engine (fmus/engine/engine.c) against this project's master (fmpy, Python) and
libcosim on the same FMU system, and its refusals."""

import numpy as np
import pytest

from nsomo_cosim.analysis import osp, ssp
from nsomo_cosim.fmu.cache import cached_fmu
from nsomo_cosim.fmu.engine import run_system

T = 2.0


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    d = tmp_path_factory.mktemp("osp")
    osp.write_system(d)
    return d


def test_compiled_engine_equals_the_master_bitwise(system):
    a = osp.run_compiled(system, T)
    b = osp.run_master(system, T)
    for k in ("gm", "somo", "nsomo"):
        np.testing.assert_array_equal(a[k], b[k])
        assert a[k].shape == (int(round(T / osp.H)), 2)
    np.testing.assert_allclose(a["t"], b["t"], rtol=0, atol=1e-15)
    assert np.abs(a["nsomo"]).max() > 1.0 and not np.allclose(a["gm"], a["nsomo"])  # the parameters act


def test_compiled_engine_equals_libcosim_on_the_ssp_package(tmp_path):
    pytest.importorskip("libcosimpy")
    package = ssp.write_ssp("paper-2dof", tmp_path / "p.ssp")
    a = ssp.run_master_ssp(package, 1.0, engine="compiled")
    c = ssp.run_libcosim_ssp(package, 1.0)
    for k in ("gm", "somo", "nsomo"):
        np.testing.assert_array_equal(a[k], c[k])


def test_plant_alone_matches_its_closed_form_at_rest():
    """With the controller off, no disturbance and q0 = 0, the arm falls from rest: after one step of h the
    velocity is ddq(0) h to first order (ddq(0) from eq. (51) with tau = 0), recorded every step."""
    from nsomo_cosim.robot_model import TwoLinkArm

    plant = cached_fmu("plant2dof")
    r = run_system({"plant": (plant, {"controller.enabled": False, "disturbance.paper": False})}, [],
                   [("plant", "dq[1]"), ("plant", "dq[2]")], 1e-4, 1e-3)
    ddq0 = TwoLinkArm().forward_dynamics(np.zeros(2), np.zeros(2), np.zeros(2))
    np.testing.assert_allclose([r[("plant", "dq[1]")][0], r[("plant", "dq[2]")][0]], ddq0 * 1e-4, rtol=1e-3)
    assert r["t"].shape == (10,)


def test_refusals_name_the_problem(system):
    sims = {"plant": (system / "plant2dof.fmu", {}), "gm": (system / "observer.fmu", {})}
    with pytest.raises(KeyError, match="gm has no variable 'tau_x"):
        run_system(sims, [(("plant", "tau_cmd[1]"), ("gm", "tau_x[1]"))], [], 1e-3, 0.01)
    with pytest.raises(KeyError, match="no instance 'nope'"):
        run_system(sims, [], [("nope", "q[1]")], 1e-3, 0.01)
    with pytest.raises(ValueError, match="is Integer"):
        run_system(sims, [], [("gm", "observer")], 1e-3, 0.01)
    with pytest.raises(KeyError, match="has no variable K_x"):
        run_system({"gm": (system / "observer.fmu", {"K_x": 1.0})}, [], [], 1e-3, 0.01)
    with pytest.raises(ValueError, match="step > 0"):
        run_system(sims, [], [], 0.0, 1.0)
    # an FMU that refuses a value: the FMU's own message, one line, at setup
    with pytest.raises(RuntimeError, match="setting up the system.*gm.K"):
        run_system({"gm": (system / "observer.fmu", {"gm.K": -1.0})}, [], [], 1e-3, 0.01)


def test_any_ssp_package_runs_in_the_compiled_engine(tmp_path):
    """The package read back through fmpy's SSD parser (components, inline parameter sets, connections) and run
    in the compiled engine equals this master's run of the same system; refusals name the problem."""
    import zipfile

    from nsomo_cosim.analysis.cli import main
    from nsomo_cosim.fmu.ssp_run import run_ssp

    package = ssp.write_ssp("paper-2dof", tmp_path / "p.ssp")
    r = run_ssp(package, 1.0, osp.H)
    b = ssp.run_master_ssp(package, 1.0)
    for k in ("gm", "somo", "nsomo"):
        np.testing.assert_array_equal(np.column_stack([r[(k, f"tau_ext[{i + 1}]")] for i in range(2)]), b[k])
    assert main(["ssp", "simulate", str(package), "--t-final", "0.5", "--step", "1e-3", "--out",
                 str(tmp_path / "sim")]) == 0
    data = np.loadtxt(tmp_path / "sim" / "results.csv", delimiter=",", skiprows=1)
    assert data.shape[0] == 500 and data[0, 0] == pytest.approx(1e-3) and data[-1, 0] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="not an SSP package"):
        run_ssp(tmp_path / "sim" / "results.csv", 1.0, 1e-3)
    broken = tmp_path / "broken.ssp"  # the FMU the SSD names is missing
    with zipfile.ZipFile(package) as z, zipfile.ZipFile(broken, "w") as out:
        for name in z.namelist():
            if name != "resources/observer.fmu":
                out.writestr(name, z.read(name))
    with pytest.raises(FileNotFoundError, match="resources/observer.fmu is not in the package"):
        run_ssp(broken, 1.0, 1e-3)
    ns = "http://ssp-standard.org/SSP1/SystemStructureDescription"
    for ssd, needle in (("<not xml", "is not valid SSP 1.0 (Specification mandates"),
                        (f'<ssd:SystemStructureDescription xmlns:ssd="{ns}" version="1.0" name="x"><ssd:Bogus/>'
                         "</ssd:SystemStructureDescription>", "is not valid SSP 1.0: ERROR (line 1")):
        bad = tmp_path / "bad.ssp"
        with zipfile.ZipFile(bad, "w") as out:
            out.writestr("SystemStructure.ssd", ssd)
        with pytest.raises(ValueError, match="SystemStructure.ssd") as err:
            run_ssp(bad, 1.0, 1e-3)
        assert needle in str(err.value) and "\n" not in str(err.value)
