"""The SSP package of the closed loop: valid against the SSP 1.0 schema fmpy ships, and libcosim runs it with
this master's numbers and those of the OSP description of the same system (two engines, two formats)."""

import zipfile

import numpy as np
import pytest

from analysis import osp, ssp


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    return ssp.write_ssp("paper-2dof", tmp_path_factory.mktemp("ssp") / "paper-2dof.ssp")


def test_ssd_is_valid_ssp_1_0(package):
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(package), validate=True)  # raises on a schema violation
    assert [c.name for c in ssd.system.elements] == ["plant", "gm", "somo", "nsomo"]
    assert len(ssd.system.connections) == len(osp.SYSTEM["connections"]) == 30
    names = set(zipfile.ZipFile(package).namelist())
    assert names == {"SystemStructure.ssd", "resources/plant2dof.fmu", "resources/observer.fmu"}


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
