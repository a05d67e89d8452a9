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


class Gain(Block):
    inputs = ("u",)
    outputs = ("y",)
    feedthrough = True

    def __init__(self, name, k):
        super().__init__(name)
        self.k = k

    def evaluate(self, t):
        self.y["y"] = self.k * self.u["u"]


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
