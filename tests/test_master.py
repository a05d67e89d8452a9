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
