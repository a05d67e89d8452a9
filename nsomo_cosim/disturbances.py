"""External joint torque profiles: known functions of time, with their jumps.

A profile gives ``tau_ext(t)`` (shape ``(n,)``) and the times of its
discontinuities, so that a plant integrator can split its step there and be
exact at a jump (as a variable-step Simulink solver with zero-crossing
detection is). ``value(t, tref)`` evaluates the smooth piece that contains
``tref`` (default ``t``): an integrator passes the midpoint of its substep
as ``tref`` so that an RK stage on the end point of a substep still uses the
piece of that substep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validation import check_finite
from .errors import InputError, InputTypeError

__all__ = [
    "Profile",
    "Zero",
    "Sine",
    "SignOfSine",
    "Pulse",
    "JointProfiles",
    "paper_2dof_disturbance",
]


class Profile:
    """A scalar external-torque profile (N·m) of time (s)."""

    def value(self, t: float, tref: float | None = None) -> float:
        raise NotImplementedError

    def breakpoints(self, t0: float, t1: float) -> list[float]:
        """Discontinuity times in the open interval ``(t0, t1)``, sorted."""
        return []


@dataclass
class Zero(Profile):
    def value(self, t, tref=None):
        return 0.0


@dataclass
class Sine(Profile):
    """``amplitude * sin(omega t + phase) + offset``."""

    amplitude: float = 5.0
    omega: float = 1.0
    phase: float = 0.0
    offset: float = 0.0

    def __post_init__(self):
        for k in ("amplitude", "omega", "phase", "offset"):
            check_finite(f"sine.{k}", getattr(self, k))

    def value(self, t, tref=None):
        return self.amplitude * math.sin(self.omega * t + self.phase) + self.offset


@dataclass
class SignOfSine(Profile):
    """``amplitude * sgn(sin(omega t))``: a square wave that jumps at ``t = m pi/omega``."""

    amplitude: float = 5.0
    omega: float = 1.0

    def __post_init__(self):
        check_finite("sign_of_sine.amplitude", self.amplitude)
        check_finite("sign_of_sine.omega", self.omega)
        if self.omega <= 0:
            raise InputError(f"sign_of_sine.omega must be > 0, got {self.omega}")

    def value(self, t, tref=None):
        x = math.sin(self.omega * (t if tref is None else tref))
        return self.amplitude * ((x > 0) - (x < 0))

    def breakpoints(self, t0, t1):
        period = math.pi / self.omega
        m0 = math.floor(t0 / period) + 1
        out = []
        m = m0
        while m * period < t1:
            if m * period > t0:
                out.append(m * period)
            m += 1
        return out

    def step_times(self, t0, t1):
        """Jump times in ``[t0, t1)`` including ``t = 0`` if inside."""
        return ([0.0] if t0 <= 0.0 < t1 else []) + self.breakpoints(t0, t1)


@dataclass
class Pulse(Profile):
    """A pulse of ``amplitude`` on ``[t_on, t_off)``; ``shape`` 'rect' or 'hann' (smooth)."""

    t_on: float
    t_off: float
    amplitude: float
    shape: str = "rect"

    def __post_init__(self):
        if not (self.t_off > self.t_on):
            raise InputError(f"pulse needs t_off > t_on, got {self.t_on}, {self.t_off}")
        if self.shape not in ("rect", "hann"):
            raise InputError(f"pulse.shape must be 'rect' or 'hann', got {self.shape!r}")

    def value(self, t, tref=None):
        s = t if tref is None else tref
        if not (self.t_on <= s < self.t_off):
            return 0.0
        if self.shape == "rect":
            return self.amplitude
        x = (t - self.t_on) / (self.t_off - self.t_on)
        return self.amplitude * 0.5 * (1.0 - math.cos(2.0 * math.pi * x))

    def breakpoints(self, t0, t1):
        if self.shape != "rect":
            return []
        return [b for b in (self.t_on, self.t_off) if t0 < b < t1]


class JointProfiles:
    """One :class:`Profile` per joint; ``value`` returns an array of shape ``(n,)``."""

    def __init__(self, profiles):
        self.profiles = list(profiles)
        if not self.profiles:
            raise InputError("JointProfiles needs at least one joint profile")
        for i, p in enumerate(self.profiles):
            if not isinstance(p, Profile):
                raise InputTypeError(f"joint {i + 1} profile {p!r} is not a Profile")
        self.n = len(self.profiles)

    def value(self, t, tref=None) -> np.ndarray:
        return np.array([p.value(t, tref) for p in self.profiles])

    def breakpoints(self, t0, t1) -> list[float]:
        return sorted({b for p in self.profiles for b in p.breakpoints(t0, t1)})

    def sample(self, t) -> np.ndarray:
        """Values at the sample times ``t`` (array), shape ``(len(t), n)``."""
        return np.array([self.value(float(tk)) for tk in np.asarray(t)])


def paper_2dof_disturbance(amplitude: float = 5.0, omega: float = 1.0) -> JointProfiles:
    """Section 5: ``tau_ext1 = 5 sin t``, ``tau_ext2 = 5 sgn(sin t)`` (N·m)."""
    return JointProfiles([Sine(amplitude, omega), SignOfSine(amplitude, omega)])
