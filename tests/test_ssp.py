"""The SSP package of the closed loop: valid against the SSP 1.0 schema fmpy ships, and three SSP tools the
package does not use to step it (libcosim, Ecos, fmpy's simulate_ssp) run it as the same system as this master,
to the difference each one's master algorithm makes (stated per tool)."""

import sys
import zipfile

import numpy as np
import pytest

from nsomo_cosim.analysis import osp, ssp


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    return ssp.write_ssp("paper-2dof", tmp_path_factory.mktemp("ssp") / "paper-2dof.ssp")


def test_ssd_is_valid_ssp_1_0(package):
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(package), validate=True)  # raises on a schema violation
    assert [c.name for c in ssd.system.elements] == ["plant", "gm", "somo", "nsomo"]
    assert len(ssd.system.connections) == len(osp.SYSTEM["connections"]) == 30
    names = set(zipfile.ZipFile(package).namelist())
    assert names == {"SystemStructure.ssd", "resources/plant2dof.fmu", "resources/observer.fmu",
                     "resources/paper-2dof.ssv"}
    # one parameter-set name in every component: the name a tool that selects sets by name is given
    sets = {ps.name for c in ssd.system.elements for b in c.parameterBindings for ps in b.parameterValues}
    assert sets == {"paper-2dof"}
    from fmpy.ssp.ssd import read_ssv

    flat = read_ssv(str(package), ssp.SSV("paper-2dof"), validate=True)
    assert {p.name for p in flat.parameters} >= {"plant.controller.enabled", "gm.observer", "somo.observer"}


def _ecos():
    try:
        import ecospy  # noqa: F401
    except (ImportError, OSError) as exc:  # OSError: its libtbb.so.12 (Debian's libtbb12) is missing
        pytest.skip(f"Ecos (ecospy) not loadable: {exc}")


def test_ecos_runs_the_package_as_this_master_one_step_ahead(package):
    """Ecos applies every component's set when given the one name; its algorithm passes the plant's outputs on
    within the step, so its observers are exactly one step ahead of this master's (and libcosim's)."""
    _ecos()
    e = ssp.run_ecos_ssp(package, 1.0)
    b = ssp.run_master_ssp(package, 1.0)
    for k in ("gm", "somo", "nsomo"):
        assert np.max(np.abs(e[k][:-1] - b[k][1:])) <= 1e-12, k
    assert np.abs(e["nsomo"]).max() > 1.0 and not np.allclose(e["gm"], e["nsomo"])  # observers differ: bound


def test_fmpy_runs_the_package_with_its_shipped_parameter_set(package):
    """fmpy applies no SSD binding; with the shipped .ssv it runs the same system, converging from its
    zero-initialised connectors onto this master's run (at each observer's own rate); without it, another."""
    f = ssp.run_fmpy_ssp(package, 2.0)
    b = ssp.run_master_ssp(package, 2.0)
    tail = slice(1500, None)  # the last 0.5 s
    assert np.max(np.abs(f["somo"][tail] - b["somo"][tail])) <= 1e-12
    assert np.max(np.abs(f["nsomo"][tail] - b["nsomo"][tail])) <= 1e-12
    gm = np.abs(f["gm"] - b["gm"]).max(axis=1)  # GM (K = 7.5 /s) forgets the zero start as exp(-K t)
    assert gm[tail].max() <= 1e-5 and gm[1900:].max() < gm[1000:1100].max() / 20
    from fmpy.ssp.simulation import simulate_ssp

    bare = simulate_ssp(str(package), stop_time=0.5, step_size=1e-3)  # no parameter set: another system
    assert abs(bare["nsomo.tau_ext[1]"][499] - b["nsomo"][499, 0]) > 0.1


def test_ssp_run_without_libcosim_is_one_line(package, monkeypatch, capsys):
    from nsomo_cosim.analysis.cli import main

    monkeypatch.setitem(sys.modules, "libcosimpy", None)  # import libcosimpy now raises ImportError
    assert main(["ssp", "run", str(package), "--t-final", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nsomo-cosim[libcosim]" in err[0], err


def test_libcosim_runs_the_package_with_this_masters_numbers(package, tmp_path):
    pytest.importorskip("libcosimpy")
    a = ssp.run_libcosim_ssp(package, 1.0)
    b = ssp.run_master_ssp(package, 1.0)
    osp.write_system(tmp_path / "osp")
    c = osp.run_libcosim(tmp_path / "osp", 1.0)
    for k in ("gm", "somo", "nsomo"):
        assert np.max(np.abs(a[k] - b[k])) <= 1e-12
        np.testing.assert_array_equal(a[k], c[k])  # the parameter bindings act as the OSP initial values do
    assert np.abs(a["nsomo"]).max() > 1.0 and not np.allclose(a["gm"], a["nsomo"])  # observers differ: bound


def test_bad_outputs_are_refused(tmp_path, package):
    with pytest.raises(ValueError, match="must end in .ssp"):
        ssp.write_ssp("paper-2dof", tmp_path / "x.zip")
    with pytest.raises(FileExistsError, match="--overwrite"):
        ssp.write_ssp("paper-2dof", package)
    with pytest.raises(ValueError, match="unknown system"):
        ssp.write_ssp("panda", tmp_path / "x.ssp")
