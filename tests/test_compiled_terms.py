"""Model terms of a URDF robot for whole logs in one compiled call (adam-robotics -> CasADi C code) against the
Pinocchio path, a second implementation of the same rigid-body algorithms."""

import numpy as np
import pytest

from nsomo_cosim.plants.panda.gaz_log import gaz_dir
from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf
from nsomo_cosim.resources import data_path
from nsomo_cosim.robot_model import URDFModel


@pytest.fixture(scope="module")
def panda_urdf(tmp_path_factory):
    return write_urdf(tmp_path_factory.mktemp("u") / "panda.urdf", load_parameters(gaz_dir() / "parameters.json"),
                      collision="none")


@pytest.mark.parametrize("robot", ["panda", "m0609"])
def test_compiled_terms_equal_pinocchio(robot, panda_urdf):
    urdf = panda_urdf if robot == "panda" else data_path("doosan_m0609") / "m0609.urdf"
    rng = np.random.default_rng(0)
    n = URDFModel(urdf).n
    model = URDFModel(urdf, armature=rng.uniform(0, 0.5, n), gravity=9.80)
    q, dq = rng.uniform(-2, 2, (2, 2600, n)), rng.normal(0, 2, (2, 2600, n))  # a batch; not a multiple of the block
    p_c, b_c = model.terms(q, dq, backend="c")
    p, b = model.terms(q, dq)
    assert p_c.shape == p.shape == q.shape
    np.testing.assert_allclose(p_c, p, rtol=0, atol=1e-10)
    np.testing.assert_allclose(b_c, b, rtol=0, atol=1e-10)
    assert np.abs(b).max() > 1.0


def test_a_payload_keeps_the_pinocchio_path(panda_urdf):
    rng = np.random.default_rng(1)
    model = URDFModel(panda_urdf, payload=(2.0, (0.0, 0.0, 0.1)))
    q, dq = rng.uniform(-1, 1, (50, 7)), rng.normal(0, 1, (50, 7))
    with pytest.raises(ValueError, match="without a payload"):
        model.terms(q, dq, backend="c")
    for a, b in zip(model.terms(q, dq, backend="auto"), model.terms(q, dq), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="backend must be"):
        model.terms(q, dq, backend="gpu")


@pytest.mark.parametrize("backend", ["python", "c"])
def test_samples_that_do_not_pair_are_refused(panda_urdf, backend):
    """q and dq of different lengths are one line naming both shapes: never truncated to the shorter (the
    per-sample path had cut a longer dq to q's rows), on every path that takes a log."""
    model = URDFModel(panda_urdf)
    with pytest.raises(ValueError, match=r"q \(9, 7\) and dq \(10, 7\) do not match"):
        model.terms(np.zeros((9, 7)), np.zeros((10, 7)), backend=backend)
    with pytest.raises(ValueError, match=r"q \(9, 7\) and dq \(1, 7\) do not match"):  # not broadcast either
        model.terms(np.zeros((9, 7)), np.zeros((1, 7)), backend=backend)
    with pytest.raises(ValueError, match=r"q \(9, 7\), dq \(10, 7\) and ddq \(9, 7\) do not match"):
        model.inverse_dynamics(np.zeros((9, 7)), np.zeros((10, 7)), np.zeros((9, 7)))
