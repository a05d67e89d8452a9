"""Test configuration: the checkout on sys.path, and skips made failures where they must not happen.

A test may skip only for an optional tool (the ``[test]`` extra installs every one). With
``NSOMO_FAIL_ON_SKIP=1`` (``.ci/run`` sets it) any skip fails the run.
"""

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def pytest_sessionfinish(session, exitstatus):
    if os.environ.get("NSOMO_FAIL_ON_SKIP") != "1":
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    skipped = reporter.stats.get("skipped", []) if reporter else []
    if skipped:
        for rep in skipped:
            reporter.write_line(f"NSOMO_FAIL_ON_SKIP: skipped {rep.nodeid}: {rep.longrepr}")
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


@pytest.fixture
def panda_contact_run(tmp_path):
    """``run(plant_cls, steps=1500, f_ext=None)``: a Panda plant block of ``plant_cls`` (PyBullet's or MuJoCo's) held
    at Q_HOME by PD + gravity while a ball is pressed into it (or, with ``f_ext(t)``, a force applied at the flange).
    Returns per step the semi-implicit Euler identity's residual ``M (v+ - v)/h - tau_link + c - tau_ext``, the
    momentum form's residual, the ground truth ``tau_ext`` and, where the plant has it, ``tau_ext - tau_ext_engine``
    (the engine's own reading), each ``(steps, 7)``."""
    import numpy as np
    import pinocchio as pin

    from nsomo_cosim.analysis import panda_scenarios as S
    from nsomo_cosim.plants.panda.gaz_log import gaz_dir
    from nsomo_cosim.plants.panda.plant import ContactObject
    from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf
    from nsomo_cosim.robot_model import URDFModel

    def run(plant_cls, steps=1500, f_ext=None):
        path = write_urdf(tmp_path / "p.urdf", load_parameters(gaz_dir() / "parameters.json"), collision="mesh")
        model = URDFModel(path)
        ball = ContactObject("ball", "sphere", 0.05, path=lambda t: (0.46, 0.25 - 0.2 * min(t, 1.0), 0.62),
                             stiffness=300.0, damping=20.0)
        pl = plant_cls("panda", path, S.Q_HOME, objects=[] if f_ext is not None else [ball])
        pl.setup(0.0)
        h = 1e-3
        disc, mom, ext, gap = [], [], [], []
        for k in range(steps):
            q, dq = pl.q.copy(), pl.dq.copy()
            pl.u["tau"] = model.gravity(q) + 50 * (S.Q_HOME - q) - 5 * dq
            pl.u["f_ext"] = np.zeros(3) if f_ext is None else f_ext(k * h)
            p0, b0 = model.terms(q, dq)
            pl.do_step(k * h, h)
            M = model.mass_matrix(q)
            c = pin.rnea(model.model, model.data, q, dq, np.zeros(7))
            disc.append(M @ (pl.dq - dq) / h - pl.y["tau_link"] + c - pl.y["tau_ext"])
            p1, _ = model.terms(pl.q, pl.dq)
            mom.append((p1 - p0) / h - (pl.y["tau_link"] - b0) - pl.y["tau_ext"])
            ext.append(pl.y["tau_ext"])
            gap.append(pl.y["tau_ext"] - pl.y.get("tau_ext_engine", pl.y["tau_ext"]))
        pl.terminate()
        return np.array(disc), np.array(mom), np.array(ext), np.array(gap)

    return run
