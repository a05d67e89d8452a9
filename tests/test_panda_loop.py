"""The Panda's compiled closed loop (PandaLoop) against the stepped Python blocks it fuses (plant, PD + gravity
controller, bottle), and its ground truth against Pinocchio's Jacobian (a second implementation)."""

import ctypes

import numpy as np
import pytest

from nsomo_cosim.analysis import panda_scenarios as S
from nsomo_cosim.compiled_terms import compiled_gravity
from nsomo_cosim.friction import ViscousCoulomb
from nsomo_cosim.master import Master
from nsomo_cosim.plants.panda.loop import PandaLoop, key_gravity
from nsomo_cosim.plants.panda.plant import ContactObject
from nsomo_cosim.robot_model import URDFModel

REC = ["plant.q", "plant.dq", "plant.tau_meas", "plant.tau_link", "plant.tau_ext", "plant.flange_pos",
       "plant.flange_vel", "nsomo.tau_ext"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """panda-sine (circle, bottle, friction, noise, three observers) for 1.5 s: stepped blocks and compiled loop."""
    d = tmp_path_factory.mktemp("loop")
    out = {}
    for backend in ("python", "compiled"):
        m, _ = S.build("t", d, bottle=True, backend=backend)
        out[backend] = (m, m.run(1.5, record=REC, progress=False))
    return out


def test_compiled_loop_steps_the_same_world(runs):
    (_, py), (m, c) = runs["python"], runs["compiled"]
    assert m.deferred()[0] == "plant" and isinstance(m.blocks["plant"], PandaLoop)
    # the same Bullet commands: the trajectories part only through g(q) (CasADi vs Pinocchio) and exp round-off
    for key, tol in (("plant.q", 1e-12), ("plant.dq", 1e-10), ("plant.tau_meas", 1e-9), ("plant.tau_link", 1e-9),
                     ("plant.flange_pos", 1e-12), ("plant.flange_vel", 1e-10), ("nsomo.tau_ext", 1e-6)):
        assert c[key].shape == py[key].shape, key
        np.testing.assert_allclose(c[key], py[key], rtol=0, atol=tol, err_msg=key)
    assert np.ptp(py["plant.q"][:, 6]) > 0.1 and np.abs(py["plant.tau_ext"]).max() > 1.0  # it moved, the string pulled
    # the ground truth: Bullet's joint frames vs Pinocchio's; Bullet keeps the URDF's geometry to about float
    # precision (link origins 4e-9..4e-8 m from Pinocchio's on this arm), so 1e-5 N·m of a few N·m
    np.testing.assert_allclose(c["plant.tau_ext"], py["plant.tau_ext"], rtol=0, atol=1e-5)


def test_ground_truth_is_jacobian_transpose_of_the_string_force(runs, tmp_path):
    m, c = runs["compiled"]
    loop = m.blocks["plant"]
    truth = loop.plant.truth_model
    r = m.run(0.3, record=["plant.q", "plant.flange_pos", "plant.f_ext", "plant.tau_ext"], progress=False)
    jid = truth.model.njoints - 1
    ks = np.arange(0, 300, 23)
    ref = np.array([truth.contact_torques(r["plant.q"][k], jid, r["plant.flange_pos"][k][None],
                                          r["plant.f_ext"][k][None])[0] for k in ks])
    got = r["plant.tau_ext"][ks + 1]  # the torque of the step that ended at t_{k+1}
    assert np.abs(ref).max() > 1.0
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-5)
    assert (r["plant.tau_ext"][0] == 0).all()


def test_stepped_and_whole_run_agree(tmp_path):
    m1, _ = S.build("t", tmp_path, bottle=True, backend="compiled", noise=False)
    m2, _ = S.build("t", tmp_path, bottle=True, backend="compiled", noise=False)
    a = m1.run(0.2, record=["plant.q", "plant.tau_ext", "gm.tau_ext"], progress=False)
    b = m2.run(0.2, record=["plant.q", "plant.tau_ext", "gm.tau_ext"], progress=False, defer=False)
    assert m1.deferred() and m2.blocks["plant"].steps == 200
    for k in ("plant.q", "plant.tau_ext", "gm.tau_ext"):
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-12, err_msg=k)


def _objects(which):
    """A ball pushed onto the flange (link 7), or a box lowered onto the elbow (link 4), from t = 0.74 / 1.0 s."""
    if which == "ball":
        return [ContactObject("ball", "sphere", 0.05, path=lambda t: (0.46, 0.25 - 0.2 * min(t, 1.0), 0.62),
                              stiffness=300.0, damping=20.0)]
    return [ContactObject("box", "box", [0.04, 0.04, 0.04], path=lambda t: (0.074, 0.0, 0.922 - 0.1 * min(t, 1.3)),
                          stiffness=800.0, damping=30.0)]


@pytest.mark.parametrize("which, link", [("ball", 7), ("box", 4)])
def test_contacts_in_the_compiled_loop(tmp_path, which, link):
    rec = ["plant.q", "plant.f_contact", "plant.contact_link", "plant.tau_ext", "nsomo.tau_ext"]
    out = {}
    for backend in ("python", "compiled"):
        m, _ = S.build("t", tmp_path, objects=_objects(which), trajectory=S.HoldTrajectory(), backend=backend)
        out[backend] = m.run(1.5, record=rec, progress=False)
    py, c = out["python"], out["compiled"]
    assert py["plant.f_contact"].max() > 5.0  # it pressed (N)
    assert set(np.unique(py["plant.contact_link"])) == {0.0, float(link)}
    np.testing.assert_array_equal(c["plant.contact_link"], py["plant.contact_link"])
    for key, tol in (("plant.q", 1e-12), ("plant.f_contact", 1e-9), ("nsomo.tau_ext", 1e-9),
                     ("plant.tau_ext", 1e-5)):  # the ground truth: Bullet's frames vs Pinocchio's (above)
        np.testing.assert_allclose(c[key], py[key], rtol=0, atol=tol, err_msg=key)
    if link == 4:  # a touch on link 4 loads joints 1-4 only
        assert np.abs(c["plant.tau_ext"][:, 4:]).max() == 0.0 and np.abs(c["plant.tau_ext"][:, :4]).max() > 1.0


@pytest.mark.parametrize("backend", ["python", "compiled"])
def test_an_object_touching_at_the_start_is_refused(tmp_path, backend):
    inside = ContactObject("cushion", "sphere", 0.05, path=lambda t: (0.465, 0.0, 0.692))  # around the flange
    m, _ = S.build("t", tmp_path, objects=[inside], backend=backend)
    with pytest.raises(ValueError, match="contact object 'cushion' touches the robot at the start"):
        m.run(0.1, record=["plant.q"], progress=False)


def test_generated_gravity_equals_pinocchio(tmp_path):
    _, nominal, _ = S.panda_urdfs(tmp_path)
    model = URDFModel(nominal)
    lib, address, sizes = compiled_gravity(*key_gravity(model))
    fn = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                          ctypes.c_int)(address)
    rng = np.random.default_rng(3)
    for q in rng.uniform(-2, 2, (20, 7)):
        q = np.ascontiguousarray(q)
        g = np.empty(7)
        arg = (ctypes.c_void_p * sizes[0])(q.ctypes.data)
        res = (ctypes.c_void_p * sizes[1])(g.ctypes.data)
        iw, w = np.zeros(sizes[2], np.int64), np.zeros(sizes[3])
        assert fn(arg, res, iw.ctypes.data, w.ctypes.data, 0) == 0
        np.testing.assert_allclose(g, model.gravity(q), rtol=0, atol=1e-10)


def test_circle_sample_is_the_call_vectorised():
    tr = S.CircleTrajectory(1.5)
    t = np.linspace(0, 5, 777)
    qd, dqd = tr.sample(t)
    ref = [tr(float(x)) for x in t]
    np.testing.assert_allclose(qd, [r[0] for r in ref], rtol=0, atol=1e-14)
    np.testing.assert_allclose(dqd, [r[1] for r in ref], rtol=0, atol=1e-14)
    q, dq = S.HoldAt([0.1] * 7).sample(t[:3])
    assert q.shape == (3, 7) and np.allclose(q, S.Q_HOME + 0.1) and not dq.any()


def test_refuses_what_it_cannot_compile(tmp_path):
    from nsomo_cosim.blocks import Detector

    class _Envelope:  # a TVDT's stand-in: the compiled reaction takes fixed thresholds only
        def envelope(self, q, dq, ddq):
            return -np.ones(7), np.ones(7)

    with pytest.raises(ValueError, match="takes a Detector with fixed thresholds"):
        S.build("t", tmp_path, backend="compiled", detector=Detector("det", 7, tvdt=_Envelope()))
    with pytest.raises(ValueError, match="observers have no NSOMO"):
        S.build("t", tmp_path, backend="compiled", detector=Detector("det", 7, threshold=np.ones(7)),
                observers={"GM": S.PAPER_TABLE1["GM"]})
    with pytest.raises(ValueError, match="backend 'python' or 'compiled'"):
        S.build("t", tmp_path, backend="fmu")
    m, _ = S.build("t", tmp_path)
    plant, ctrl = m.blocks["plant"], m.blocks["ctrl"]
    plant.friction = ViscousCoulomb(np.ones(7), np.ones(7), np.zeros(7))
    with pytest.raises(ValueError, match="Sigmoid joint friction only"):
        PandaLoop("plant", plant, ctrl)
    with pytest.raises(TypeError, match="controller must be a PDGravityController"):
        PandaLoop("plant", plant, plant)
    plant.friction = None
    ctrl.reaction = "zero_gravity"
    with pytest.raises(ValueError, match="holds the position; the controller's reaction is 'zero_gravity'"):
        PandaLoop("plant", plant, ctrl).react(m.blocks["sensor"], ctrl.model, m.blocks["nsomo"].observer, None,
                                               Detector("det", 7, threshold=np.ones(7)))


def test_a_non_finite_reference_stops_with_the_step_named(tmp_path):
    m, _ = S.build("t", tmp_path, friction=False, noise=False)
    ctrl = m.blocks["ctrl"]
    ctrl.trajectory = lambda t: (S.Q_HOME * (np.nan if t > 0.05 else 1.0), np.zeros(7))  # no .sample: call by call
    loop = PandaLoop("plant", m.blocks["plant"], ctrl)
    m2 = Master(1e-3).add(loop)
    with pytest.raises(ValueError, match=r"torque of joint 1 is not finite at step 51 \(t = 0.051 s\)"):
        m2.run(0.2, record=["plant.q"], progress=False)
    ctrl.trajectory = lambda t: (S.Q_HOME[:6], np.zeros(7))
    with pytest.raises(ValueError, match=r"trajectory gave q_d \(1, 6\)"):
        m2.run(0.2, record=["plant.q"], progress=False)


def test_a_communication_step_other_than_bullets_is_refused(tmp_path):
    for backend in ("python", "compiled"):
        m, _ = S.build("t", tmp_path, noise=False, backend=backend)
        m.h, m._h_ns = 2e-3, 2_000_000  # a master stepping 2 ms while Bullet steps 1 ms
        with pytest.raises(ValueError, match="communication step 0.002 s is not the plant's Bullet step 0.001 s"):
            m.run(0.1, record=["plant.q"], progress=False)


@pytest.mark.parametrize("backend", ["python", "compiled"])
def test_a_bad_object_path_is_named(tmp_path, backend):
    cases = ((lambda t: (0.5, 0.3), r"got \(2,\) per time", r"got \(0.5, 0.3\) at t = 0 s"),
             (lambda t: (0.5, 0.3, np.nan if t > 0.01 else 0.9), r"got a non-finite value at t = 0.011 s",
              r"got \(0.5, 0.3, nan\) at t = 0.011 s"),
             (lambda t: "here", r"\(m\): could not convert", r"got 'here' at t = 0 s"))
    for path, compiled_words, python_words in cases:
        words = compiled_words if backend == "compiled" else python_words
        m, _ = S.build("t", tmp_path, objects=[ContactObject("hand", "sphere", 0.05, path=path)], backend=backend,
                       noise=False)
        with pytest.raises(ValueError, match=r"contact object 'hand': its path must give 3 .*" + words):
            m.run(0.05, record=["plant.q"], progress=False)


def _human_setup(tmp_path):
    """panda-human's upper-arm impact (3 kg, 30 N/mm), as the scenario builds it."""
    traj = S.CircleTrajectory(1.5)
    obj, det = S.human_setup("upper_arm", URDFModel(S.panda_urdfs(tmp_path)[1]), traj)
    return {"objects": [obj], "trajectory": traj, "detector": det}


@pytest.mark.slow
def test_the_reaction_stepped_and_whole_run_agree(tmp_path):
    rec = ["plant.q", "plant.stop", "plant.r_detect"]
    out = {}
    for defer in (True, False):
        m, _ = S.build("t", tmp_path, backend="compiled", **_human_setup(tmp_path))
        out[defer] = m.run(2.7, record=rec, progress=False, defer=defer)
    assert out[True]["plant.stop"][-1] == 1  # it stopped inside the horizon
    for key in rec:
        np.testing.assert_allclose(out[False][key], out[True][key], rtol=0, atol=1e-12, err_msg=key)


def test_the_reaction_in_the_compiled_loop_equals_the_stepped_one(tmp_path):
    """panda-human's upper-arm impact (the robot holds once NSOMO's residual crosses a fixed threshold three samples
    in a row): the compiled loop with the detection chain inside (PandaLoop.react) against the stepped blocks with
    the detector's stop wired to the controller; and, inside the compiled run, its own decisions against the
    detector block run after it on the recorded residual."""
    rec = ["plant.q", "plant.f_contact", "det.stop", "det.link", "nsomo.tau_ext"]
    out = {}
    for backend in ("python", "compiled"):
        m, _ = S.build("t", tmp_path, backend=backend, **_human_setup(tmp_path))
        extra = ["plant.stop", "plant.link", "plant.r_detect"] if backend == "compiled" else []
        out[backend] = m.run(4.0, record=rec + extra, progress=False)
    py, c = out["python"], out["compiled"]
    k = int(np.argmax(py["det.stop"] > 0))
    assert 2400 < k < 2600 and py["plant.f_contact"].max() > 10.0  # it hit, was detected, and held
    assert np.abs(np.diff(py["plant.q"][k + 500:], axis=0)).max() < 1e-3  # held still, 0.5 s after the stop
    for key in ("det.stop", "det.link"):
        np.testing.assert_array_equal(c[key], py[key], err_msg=key)
    np.testing.assert_array_equal(c["plant.stop"], c["det.stop"])  # inside the loop and after it
    np.testing.assert_array_equal(c["plant.link"], c["det.link"])
    np.testing.assert_allclose(c["plant.r_detect"], c["nsomo.tau_ext"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(c["plant.q"], py["plant.q"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(c["plant.f_contact"], py["plant.f_contact"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(c["nsomo.tau_ext"], py["nsomo.tau_ext"], rtol=0, atol=1e-6)
