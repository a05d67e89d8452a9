"""A bottle on an elastic string from the flange: a point mass whose string force acts on the robot's flange
(``panda-sine``, the paper's scenario B)."""

from __future__ import annotations

import math

import numpy as np

from nsomo_cosim.block import Block
from nsomo_cosim.errors import InputError

__all__ = ["BottleSpring"]


class BottleSpring(Block):
    """A bottle (point mass) on an elastic string from the flange; output ``f_ext`` on the flange (N, world).

    The string pulls with ``F = (k s + c (v_b - v_f) . u [s > 0]) u``, ``u = (x_b - x_f) / |x_b - x_f|``,
    ``s = max(|x_b - x_f| - rest, 0)`` (slack: no force); the bottle moves by semi-implicit Euler under
    ``-F / mass`` and gravity. It starts at rest ``rest + mass g / k + pull`` below the flange (the static
    stretch plus a pull, so it bounces).

    Parameters
    ----------
    mass : kg; k : N/m; c : N·s/m; rest, pull : m; g : m/s² along -z.
    """

    inputs = ("flange_pos", "flange_vel")
    outputs = ("f_ext",)
    feedthrough = True  # the string force depends on the flange position at the same instant

    def __init__(self, name, mass=0.5, k=40.0, c=0.4, rest=0.2, pull=0.08, g=9.81):
        super().__init__(name)
        vals = {"mass": mass, "k": k, "c": c, "rest": rest, "pull": pull, "g": g}
        bad = [f"{key} = {v!r}" for key, v in vals.items() if not (
            isinstance(v, (int, float)) and math.isfinite(v) and (v > 0 if key in ("mass", "k") else v >= 0))]
        if bad:
            raise InputError("bottle string needs finite mass > 0, k > 0 and c, rest, pull, g >= 0; got "
                             + ", ".join(bad))
        self.m, self.k, self.c, self.rest, self.pull, self.g = (float(v) for v in vals.values())

    def setup(self, t0):
        self.x = None
        self.y["f_ext"] = np.zeros(3)

    def _force(self, xf, vf):
        d = self.x - xf
        L = math.sqrt(float(d @ d))  # np.linalg.norm's own formula for a vector, without its call overhead
        u = d / L if L > 0 else np.array([0, 0, -1.0])
        stretch = max(L - self.rest, 0.0)
        rate = float(np.dot(self.v - vf, u))
        return (self.k * stretch + (self.c * rate if stretch > 0 else 0.0)) * u  # string pulls the flange

    def evaluate(self, t):
        xf, vf = np.asarray(self.u["flange_pos"]), np.asarray(self.u["flange_vel"])
        if self.x is None:
            self.x = xf + np.array([0.0, 0.0, -(self.rest + self.m * self.g / self.k + self.pull)])
            self.v = np.zeros(3)
        self.y["f_ext"] = self._force(xf, vf)

    def do_step(self, t, h):
        F = self.y["f_ext"]
        acc = -F / self.m + np.array([0.0, 0.0, -self.g])
        self.v = self.v + h * acc
        self.x = self.x + h * self.v
