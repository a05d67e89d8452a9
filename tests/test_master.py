import numpy as np
import pytest

from nsomo_cosim.block import Block
from nsomo_cosim.master import Master


class Const(Block):
    outputs = ("y",)

    def __init__(self, name, c):
        super().__init__(name)
        self.c = c

    def evaluate(self, t):
        self.y["y"] = np.array(self.c)


class Integrator(Block):
    """x' = u (exact for a held input), no feedthrough."""

    inputs = ("u",)
    outputs = ("x",)

    def setup(self, t0):
        self.x = 0.0

    def evaluate(self, t):
        self.y["x"] = np.array(self.x)

    def do_step(self, t, h):
        self.x += h * float(self.u["u"])


class Gain(Const):
    """y = k u, with feedthrough (a Const whose constant multiplies its input)."""

    inputs = ("u",)
    feedthrough = True

    def evaluate(self, t):
        self.y["y"] = self.c * self.u["u"]


def test_chain_integrates_constant_exactly():
    m = Master(0.01)
    m.add(Const("c", 2.0), Integrator("i"))
    m.connect("c.y", "i.u")
    r = m.run(1.0, record=["i.x"])
    np.testing.assert_allclose(r["i.x"], 2.0 * r.t, atol=1e-12)


def test_feedback_loop_discrete_exponential():
    """x' = -a x through a feedthrough gain: the ZOH/Euler recursion x_{k+1} = (1 - a h) x_k."""
    class Init(Integrator):
        def setup(self, t0):
            self.x = 1.0

    m = Master(0.01)
    m.add(Gain("g", -3.0), Init("i"))  # gain added first: the order must still put i before g
    m.connect("i.x", "g.u")
    m.connect("g.y", "i.u")
    assert m.order() == ["i", "g"]
    r = m.run(1.0, record=["i.x", "g.y"])
    np.testing.assert_allclose(r["i.x"], (1 - 0.03) ** np.arange(101), rtol=1e-12)
    np.testing.assert_allclose(r["g.y"], -3.0 * r["i.x"], rtol=1e-15)


def test_algebraic_loop_refused():
    m = Master(0.01)
    m.add(Gain("a", 1.0), Gain("b", 1.0))
    m.connect("a.y", "b.u")
    m.connect("b.y", "a.u")
    with pytest.raises(ValueError, match="algebraic loop"):
        m.run(0.1)


def test_wiring_errors_named():
    m = Master(0.01)
    m.add(Const("c", 1.0), Integrator("i"))
    with pytest.raises(KeyError, match="no output 'z'"):
        m.connect("c.z", "i.u")
    with pytest.raises(KeyError, match="no block named 'nope'"):
        m.connect("nope.y", "i.u")
    with pytest.raises(ValueError, match="not connected"):
        m.run(0.1)
    m.connect("c.y", "i.u")
    with pytest.raises(ValueError, match="already connected"):
        m.connect("c.y", "i.u")
    with pytest.raises(ValueError, match="already in the master"):
        m.add(Const("c", 3.0))
    with pytest.raises(KeyError, match="not recorded"):
        m.run(0.1, record=["i.x"])["c.y"]
    with pytest.raises(ValueError, match="communication step"):
        Master(0.0)

    class NoOutputs(Block):  # a user's block that forgot evaluate: refused when added, not mid-run
        outputs = ("y",)

    with pytest.raises(TypeError, match=r"block 'x' \(NoOutputs\) does not define evaluate"):
        m.add(NoOutputs("x"))


def test_interconnect_joins_same_named_ports_and_refuses_ambiguity():
    """python-control's rule: explicit connections first, then an unconnected input takes the output of the
    same name of the one other block that has it; two candidates are an error; keep_default opts out."""
    from nsomo_cosim.block import Block

    class B(Block):
        def __init__(self, name, inputs, outputs):
            self.inputs, self.outputs = tuple(inputs), tuple(outputs)
            super().__init__(name)

        def setup(self, t0):
            for k in self.outputs:
                self.y[k] = np.zeros(1)

        def evaluate(self, t):
            pass

        def do_step(self, t, h):
            pass

    m = Master(1e-3)
    m.add(B("plant", ["tau"], ["q", "dq"]), B("ctrl", ["q", "dq", "ref"], ["tau"]), B("obs", ["q", "x"], ["r"]))
    m.interconnect([("plant.dq", "obs.x")], keep_default=["obs.q"])
    assert set(m.connections) == {("plant.dq", "obs.x"), ("plant.q", "ctrl.q"), ("plant.dq", "ctrl.dq"),
                                  ("ctrl.tau", "plant.tau")}  # ctrl.ref has no producer: default; obs.q kept
    m2 = Master(1e-3)
    m2.add(B("a", [], ["q"]), B("b", [], ["q"]), B("c", ["q"], []))
    with pytest.raises(ValueError, match="c.q could come from a.q, b.q"):
        m2.interconnect()
    m3 = Master(1e-3).add(B("plant", ["tau"], ["q"]), B("obs", ["q"], []))
    with pytest.raises(KeyError, match=r"pairs are \(output, input\).*write \('plant.q', 'obs.q'\)"):
        m3.interconnect([("obs.q", "plant.q")])  # python-control's [input, output] order


class TrajGain(Gain):
    """A gain that can also run a whole trajectory at once (y_k = c u_k): a deferrable block."""

    calls = 0

    def run_trajectory(self, t, u):
        TrajGain.calls += 1
        return {"y": self.c * u["u"]}


class TrajIntegrator(Integrator):
    """The integrator with its whole-trajectory form: x_k = h * sum_{i<k} u_i."""

    def run_trajectory(self, t, u):
        x = np.concatenate([[0.0], np.cumsum(np.diff(t) * u["u"][:-1])])
        return {"x": x}


def _ramp_master():
    class Ramp(Integrator):  # x' = 1: the loop's own state, stepped
        inputs = ()

        def do_step(self, t, h):
            self.x += h

    m = Master(0.01)
    m.add(Ramp("r"), TrajGain("g", 3.0), TrajIntegrator("i"), TrajGain("unused", 0.5))
    m.connect("r.x", "g.u")
    m.connect("g.y", "i.u")
    m.connect("r.x", "unused.u")
    return m


def test_open_loop_tail_runs_after_the_loop_and_equals_stepping():
    """Blocks whose outputs reach no stepped block run once from their recorded inputs, in dependency order;
    the signals equal stepping every block (here exactly: the same float operations), and a closed form:
    g = 3 t, i = sum of 3 t_k h = 3 h^2 k (k - 1) / 2."""
    m = _ramp_master()
    tail = m.deferred()
    assert sorted(tail) == ["g", "i", "unused"] and tail.index("g") < tail.index("i")  # i reads g's output
    TrajGain.calls = 0
    a = m.run(1.0, record=["r.x", "g.y", "i.x"])
    assert TrajGain.calls == 2  # g and unused, once each: not stepped
    b = _ramp_master().run(1.0, record=["r.x", "g.y", "i.x"], defer=False)
    k = np.arange(101)
    np.testing.assert_allclose(a["i.x"], 3 * 1e-4 * k * (k - 1) / 2, atol=1e-12)
    for key in ("r.x", "g.y", "i.x"):
        np.testing.assert_allclose(a[key], b[key], rtol=0, atol=1e-15)
    assert set(a.signals) == {"r.x", "g.y", "i.x"}  # only what was asked for


def test_a_block_that_feeds_the_loop_is_stepped():
    """Feedback: a deferrable block whose output drives a stepped block (or another block of a cycle) is
    stepped, and so is a cycle made only of deferrable blocks."""
    class Init(Integrator):
        def setup(self, t0):
            self.x = 1.0

    m = Master(0.01)
    m.add(TrajGain("g", -3.0), Init("i"), TrajGain("tail", 2.0))
    m.connect("i.x", "g.u")
    m.connect("g.y", "i.u")
    m.connect("g.y", "tail.u")
    assert m.deferred() == ["tail"]
    r = m.run(1.0, record=["i.x", "tail.y"])
    np.testing.assert_allclose(r["i.x"], (1 - 0.03) ** np.arange(101), rtol=1e-12)
    np.testing.assert_allclose(r["tail.y"], 2 * -3.0 * r["i.x"], rtol=1e-15)
    loop = Master(0.01)  # integrator -> gain -> integrator, all deferrable: a feedback loop, stepped
    loop.add(TrajGain("g", -3.0), TrajIntegrator("i"))
    loop.connect("i.x", "g.u")
    loop.connect("g.y", "i.u")
    assert loop.deferred() == []


def test_run_trajectory_must_give_every_output_row():
    class Bad(TrajGain):
        def run_trajectory(self, t, u):
            return {"y": u["u"][:-1]}

    m = Master(0.01)
    m.add(Const("c", 1.0), Bad("bad", 1.0))
    m.connect("c.y", "bad.u")
    with pytest.raises(ValueError, match="block 'bad': run_trajectory must give output 'y' with 11 rows"):
        m.run(0.1, record=["bad.y"])


@pytest.mark.parametrize("seed", [7, [3, 4, 5]])
def test_sensor_trajectory_is_bitwise_the_stepped_noise(seed):
    """The sensor run at once draws the same numbers as stepped (chunks of 1024 across the boundary: 2600 points),
    single and batched, with quantisation."""
    from nsomo_cosim.blocks import Sensor, SensorNoise

    batch = not np.isscalar(seed)
    N = 2600
    rng = np.random.default_rng(0)
    u = {k: rng.normal(size=(N, 3, 2) if batch else (N, 2)) for k in ("q", "dq", "tau")}
    s = Sensor("s", 2, q=SensorNoise(1e-3, 2e-3), dq=SensorNoise(np.array([1e-2, 2e-2])), tau=SensorNoise(0.1, 0.05),
               seed=seed)
    s.setup(0.0)
    stepped = {k: [] for k in s.outputs}
    for i in range(N):
        s.u = {k: v[i] for k, v in u.items()}
        s.evaluate(i * 1e-3)
        for k in s.outputs:
            stepped[k].append(s.y[k])
    s.setup(0.0)
    whole = s.run_trajectory(np.arange(N) * 1e-3, u)
    for k in s.outputs:
        np.testing.assert_array_equal(whole[k], np.array(stepped[k]), err_msg=k)
    assert np.all(np.abs(whole["dq_meas"] - u["dq"]) <= np.array([1e-2, 2e-2]))  # the noise bound holds


def test_an_error_after_the_loop_names_its_block():
    """An observer's refusal of a NaN, raised from the tail, names the block as a stepped block's error would."""
    from nsomo_cosim.blocks import ObserverBlock
    from nsomo_cosim.observers import make_observer

    class NanAt5(Const):
        def evaluate(self, t):
            self.y["y"] = np.array([np.nan, 0.0]) if abs(t - 0.05) < 1e-9 else np.zeros(2)

    m = Master(0.01)
    m.add(NanAt5("src", 0.0), ObserverBlock("nsomo", make_observer("NSOMO", 2)))
    m.interconnect([("src.y", "nsomo.p"), ("src.y", "nsomo.tau"), ("src.y", "nsomo.beta")])
    assert m.deferred() == ["nsomo"]
    with pytest.raises(ValueError, match=r"block 'nsomo' \(run after the loop\): signal tau contains NaN or inf "
                                         r"\(first at index \(5, 0\)\)"):
        m.run(0.1, record=["nsomo.tau_ext"])


def test_a_block_refuses_an_unknown_backend_by_name():
    from nsomo_cosim.blocks import ModelTerms, ObserverBlock
    from nsomo_cosim.observers import make_observer
    from nsomo_cosim.robot_model import TwoLinkArm

    with pytest.raises(ValueError, match="nsomo: backend must be 'python', 'c' or 'auto', got 'gpu'"):
        ObserverBlock("nsomo", make_observer("NSOMO", 2), backend="gpu")
    with pytest.raises(ValueError, match="model: backend must be 'python', 'c' or 'auto', got 'cuda'"):
        ModelTerms("model", TwoLinkArm(), backend="cuda")


def _observer_pair_master():
    from nsomo_cosim.blocks import ObserverBlock, Playback
    from nsomo_cosim.observers import make_observer

    t = np.arange(0.0, 1.0005, 1e-3)
    rng = np.random.default_rng(3)
    tau = rng.normal(0, 1, (t.size, 2))
    sig = {"tau": tau, "beta": np.zeros_like(tau), "p": np.cumsum(1e-3 * tau, 0) + 0.01 * t[:, None]}
    m = Master(h=1e-3)
    m.add(Playback("log", t, sig), ObserverBlock("gm", make_observer("GM", 2, K=25.0), backend="python"),
          ObserverBlock("nsomo", make_observer("NSOMO", 2), backend="python")).interconnect()
    return m


def test_a_deferred_level_in_threads_gives_the_signals_of_one_by_one(monkeypatch):
    """The two observers read only the playback: one level, run side by side; the signals are bitwise those of
    running them one at a time and of stepping them in the loop."""
    from nsomo_cosim import master as M

    rec = ["gm.tau_ext", "nsomo.tau_ext"]
    monkeypatch.setattr(M, "TAIL_THREADS", 2)
    par = _observer_pair_master().run(1.0, record=rec, progress=False)
    monkeypatch.setattr(M, "TAIL_THREADS", 1)
    one = _observer_pair_master().run(1.0, record=rec, progress=False)
    stepped = _observer_pair_master().run(1.0, record=rec, progress=False, defer=False)
    for k in rec:
        assert np.array_equal(par[k], one[k]) and np.array_equal(par[k], stepped[k]), k


def test_a_deferred_level_raises_the_first_failing_block_in_order(monkeypatch):
    """Two failing blocks of one level: the error is the first one's in the tail's order, however the threads
    finish (the first sleeps)."""
    import time

    from nsomo_cosim import master as M
    from nsomo_cosim.blocks import Playback

    class Fails(Block):
        inputs, outputs, parallel_trajectory = ("x",), ("y",), True

        def __init__(self, name, pause):
            super().__init__(name)
            self.pause = pause

        def evaluate(self, t):
            self.y["y"] = self.u["x"]

        def run_trajectory(self, t, u):
            time.sleep(self.pause)
            raise ValueError(f"{self.name} fails")

    monkeypatch.setattr(M, "TAIL_THREADS", 2)
    t = np.arange(0.0, 0.0105, 1e-3)
    m = Master(h=1e-3)
    m.add(Playback("src", t, {"x": np.zeros((t.size, 1))}), Fails("a", 0.2), Fails("b", 0.0))
    m.interconnect([("src.x", "a.x"), ("src.x", "b.x")])
    with pytest.raises(ValueError, match="block 'a' \\(run after the loop\\): a fails"):
        m.run(0.01, record=["a.y", "b.y"], progress=False)


def test_batch_parts_in_threads_equal_the_whole_batch_bitwise():
    """run_batch_parts: a batch split over threads and joined gives fn of the whole batch, bitwise, for uneven parts
    and inputs held without a batch axis; the observer, model-terms and sensor blocks use it (their members are
    independent), so their trajectories equal one call over the whole batch."""
    from nsomo_cosim.block import run_batch_parts
    from nsomo_cosim.blocks import ModelTerms, ObserverBlock
    from nsomo_cosim.observers import make_observer, run_observer
    from nsomo_cosim.robot_model import TwoLinkArm

    rng = np.random.default_rng(7)
    N, B = 400, 5
    u = {"x": rng.normal(size=(N, B, 2)), "held": rng.normal(size=(N, 2))}

    def fn(v):
        return {"y": np.cumsum(v["x"], axis=0) * v["held"][:, None, :],
                "i": np.broadcast_to(np.arange(v["x"].shape[1])[None, :, None], v["x"].shape)}

    whole, parts = fn(u), run_batch_parts(fn, u, parts=3)
    np.testing.assert_array_equal(parts["y"], whole["y"])
    # each part numbers its members from 0: the parts are [0:1], [1:3], [3:5], joined in order
    np.testing.assert_array_equal(parts["i"][0], [[0, 0], [0, 0], [1, 1], [0, 0], [1, 1]])
    assert run_batch_parts(fn, {"x": u["x"][:, :1], "held": u["held"]}, parts=3)["y"].shape == (N, 1, 2)

    t = np.arange(N) * 1e-3
    tau = rng.normal(size=(N, B, 2))
    p = np.cumsum(1e-3 * tau, axis=0) + rng.normal(size=(1, B, 1))
    obs = ObserverBlock("nsomo", make_observer("NSOMO", 2, discretization="implicit"), backend="c")
    got = obs.run_trajectory(t, {"tau": tau, "p": p, "beta": np.zeros_like(p), "rho": np.zeros(())})["tau_ext"]
    ref = run_observer(make_observer("NSOMO", 2, discretization="implicit"), t, tau, p, np.zeros_like(p), backend="c")
    np.testing.assert_array_equal(got, ref)
    q, dq = rng.normal(size=(N, B, 2)), rng.normal(size=(N, B, 2))
    terms = ModelTerms("m", TwoLinkArm()).run_trajectory(t, {"q": q, "dq": dq})
    p_ref, beta_ref = TwoLinkArm().terms(q, dq)
    np.testing.assert_array_equal(terms["p"], p_ref)
    np.testing.assert_array_equal(terms["beta"], beta_ref)
