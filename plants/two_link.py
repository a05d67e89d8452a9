"""The paper's 2-DOF arm (eqs. 51-52) as a co-simulation plant block."""

from __future__ import annotations

import math

import numpy as np

from nsomo_cosim._validation import check_backend, check_finite
from nsomo_cosim.block import Block
from nsomo_cosim.disturbances import JointProfiles, SignOfSine, Sine
from nsomo_cosim.errors import DivergedError, InputError
from nsomo_cosim.robot_model import TwoLinkArm, TwoLinkParams

__all__ = ["TwoLinkPlant", "two_link_urdf"]


class TwoLinkPlant(Block):
    """2-DOF arm of eq. (51), integrated by classical RK4 with substeps.

    Inputs
        ``tau`` (N·m), held over each communication step;
        ``tau_ext_in`` (N·m, default 0), an external torque held over the step.
    Outputs (at the communication point ``t_k``)
        ``q`` (rad), ``dq`` (rad/s), ``p = M dq`` (N·m·s), ``beta`` (N·m) of the
        true arm; ``tau_ext`` (N·m), the value at ``t_k`` of the plant's own
        disturbance profile; ``ddq`` (rad/s²), the acceleration at ``t_k`` with
        the inputs of the step that ended there (the left limit: the plant has
        no direct feedthrough).

    Parameters
    ----------
    name : str
    params : TwoLinkParams
        The *true* arm (the observer's model is a separate object).
    disturbance : JointProfiles, optional
        External torque applied inside the integrator; each step is split at the
        profile's discontinuities so that a jump is integrated exactly.
    substeps : int
        RK4 substeps per communication step (default 4: 0.25 ms at 1 kHz).
    q0, dq0 : array_like, shape (2,) or (B, 2)
        Initial state; a leading batch axis runs B arms at once.
    backend : {"auto", "python", "c"}
        Who integrates: the Python RK4 below, or the plant FMU's ``model.c`` (the same RK4, substeps and
        splitting at the jumps, equal to round-off; ``tests/test_plant_two_link.py``) through ctypes, which
        takes no disturbance or the Section 5 one (``paper_2dof_disturbance``). ``"auto"``: C where it applies
        and a compiler is present, else Python.
    """

    inputs = ("tau", "tau_ext_in")
    outputs = ("q", "dq", "ddq", "p", "beta", "tau_ext")
    input_defaults = {"tau_ext_in": 0.0}

    def __init__(self, name="plant", params: TwoLinkParams | None = None,
                 disturbance: JointProfiles | None = None, substeps: int = 4,
                 q0=(0.0, 0.0), dq0=(0.0, 0.0), backend: str = "auto"):
        super().__init__(name)
        self.backend = check_backend(backend, name)
        self.arm = TwoLinkArm(params)
        if disturbance is not None and getattr(disturbance, "n", 2) != 2:
            raise InputError(f"disturbance has {disturbance.n} joints, the 2-DOF plant has 2")
        self.disturbance = disturbance
        if not isinstance(substeps, int) or substeps < 1:
            raise InputError(f"substeps must be a positive integer, got {substeps!r}")
        self.substeps = substeps
        self.q0 = check_finite("q0", q0)
        self.dq0 = check_finite("dq0", dq0)
        if self.q0.shape[-1:] != (2,) or self.dq0.shape != self.q0.shape:
            raise InputError(
                f"q0 and dq0 must both have shape (..., 2), got {self.q0.shape}, {self.dq0.shape}")

    def _section5(self):
        """``(amplitude, omega, applied)`` when the disturbance is none or Section 5's profile, else None."""
        d = self.disturbance
        if d is None:
            return 5.0, 1.0, False
        ps = getattr(d, "profiles", [])
        if (len(ps) == 2 and type(ps[0]) is Sine and type(ps[1]) is SignOfSine and ps[0].phase == 0.0
                and ps[0].offset == 0.0 and ps[0].amplitude == ps[1].amplitude and ps[0].omega == ps[1].omega):
            return ps[0].amplitude, ps[0].omega, True
        return None

    def setup(self, t0):
        self.t = float(t0)
        self.q = self.q0.astype(float).copy()
        self.dq = self.dq0.astype(float).copy()
        self._last_tau = np.zeros_like(self.q)
        self._native = None
        s5 = self._section5() if self.backend != "python" else None
        if self.backend == "c" and s5 is None:
            raise InputError(f"{self.name}: backend 'c' takes no disturbance or Section 5's; use 'python' or 'auto'")
        if s5 is not None:
            from nsomo_cosim.fmu import native

            if self.backend == "c" or native.available():
                P = self.arm.params
                self._native = native.PlantStepper([P.m1, P.m2, P.rc1, P.rc2, P.r1, P.g, s5[0], s5[1]],
                                                   self.substeps, s5[2], self.q.reshape(-1, 2).shape[0])
                self._native.x[:, :2], self._native.x[:, 2:] = self.q.reshape(-1, 2), self.dq.reshape(-1, 2)
        self._update_outputs()

    def _dist(self, t, tref):
        if self.disturbance is None:
            return 0.0
        return self.disturbance.value(t, tref)

    def _update_outputs(self):
        q, dq, arm = self.q, self.dq, self.arm
        self.y["q"] = q.copy()
        self.y["dq"] = dq.copy()
        self.y["p"], self.y["beta"] = arm.terms(q, dq)
        ext = self._dist(self.t, None)
        self.y["tau_ext"] = np.broadcast_to(np.asarray(ext, float), q.shape).copy()
        self.y["ddq"] = arm.forward_dynamics(q, dq, self._last_tau + ext)

    def evaluate(self, t):
        pass  # outputs were set at setup or at the end of the last step

    def do_step(self, t, h):
        tau = np.asarray(self.u["tau"], float) + np.asarray(self.u["tau_ext_in"], float)
        if not np.isfinite(tau).all():
            raise InputError(f"{self.name}: input tau or tau_ext_in contains NaN or inf at t = {t}")
        t_end = t + h
        if self._native is not None:
            self._step_native(t, h, tau)
            return
        # substep grid, with the disturbance's jumps inserted
        grid = list(np.linspace(t, t_end, self.substeps + 1))
        if self.disturbance is not None:
            grid = sorted(set(grid) | set(self.disturbance.breakpoints(t, t_end)))
        scalar = self.q.ndim == 1
        mth = math if scalar else np
        q1, q2, v1, v2 = (float(x) for x in (*self.q, *self.dq)) if scalar else (
            self.q[..., 0], self.q[..., 1], self.dq[..., 0], self.dq[..., 1])
        tau1, tau2 = (float(tau[0]), float(tau[1])) if scalar and tau.ndim == 1 else (
            tau[..., 0], tau[..., 1])
        f = self.arm.accelerations  # eq. (51) in components
        for a, b in zip(grid[:-1], grid[1:], strict=True):
            dt = b - a
            if dt <= 1e-15:
                continue
            mid = 0.5 * (a + b)
            d0, dm, d1 = self._dist(a, mid), self._dist(mid, mid), self._dist(b, mid)
            if self.disturbance is None:
                e0 = em = e1 = (tau1, tau2)
            else:
                e0 = (tau1 + d0[0], tau2 + d0[1])
                em = (tau1 + dm[0], tau2 + dm[1])
                e1 = (tau1 + d1[0], tau2 + d1[1])
            hd = 0.5 * dt
            a1, a2 = f(q1, q2, v1, v2, *e0, mth)
            b1, b2 = f(q1 + hd * v1, q2 + hd * v2, v1 + hd * a1, v2 + hd * a2, *em, mth)
            c1, c2 = f(q1 + hd * (v1 + hd * a1), q2 + hd * (v2 + hd * a2),
                       v1 + hd * b1, v2 + hd * b2, *em, mth)
            w1, w2 = v1 + hd * b1, v2 + hd * b2  # velocity at stage 3
            d1_, d2_ = f(q1 + dt * w1, q2 + dt * w2, v1 + dt * c1, v2 + dt * c2, *e1, mth)
            s6 = dt / 6.0
            q1 = q1 + s6 * (v1 + 2 * (v1 + hd * a1) + 2 * w1 + (v1 + dt * c1))
            q2 = q2 + s6 * (v2 + 2 * (v2 + hd * a2) + 2 * w2 + (v2 + dt * c2))
            v1 = v1 + s6 * (a1 + 2 * b1 + 2 * c1 + d1_)
            v2 = v2 + s6 * (a2 + 2 * b2 + 2 * c2 + d2_)
        if scalar:
            q, dq = np.array([q1, q2]), np.array([v1, v2])
        else:
            q, dq = np.stack([q1, q2], -1), np.stack([v1, v2], -1)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
            raise DivergedError(f"{self.name}: the state diverged at t = {t_end:.6g} s")
        self.q, self.dq, self.t = q, dq, t_end
        self._last_tau = np.asarray(self.u["tau"], float) + np.asarray(self.u["tau_ext_in"], float)
        self._update_outputs()

    def _step_native(self, t, h, tau):
        # the stepper holds the state (st.x, set at setup); one copy of its outputs per step, which every
        # output and self.q, self.dq view
        st, shape = self._native, self.q.shape
        st.tau[:] = np.broadcast_to(tau, shape).reshape(-1, 2)
        try:
            st.step(t, h)
        except FloatingPointError as exc:
            raise DivergedError(f"{self.name}: {exc}") from None
        o = st.out.reshape(shape[:-1] + (12,)).copy()
        self.t, self._last_tau = t + h, tau
        y = self.y
        y["q"], y["dq"], y["ddq"], y["p"], y["beta"], y["tau_ext"] = (o[..., a:a + 2] for a in range(0, 12, 2))
        self.q, self.dq = y["q"], y["dq"]


def two_link_urdf(params: TwoLinkParams | None = None, name: str = "two_link_eq52") -> str:
    """The arm of eq. (52) as a URDF: point masses (inertia 1e-9 kg·m²) at ``rc1``, ``rc2``,
    joints about -y so that ``q = 0`` is horizontal and gravity (-z) gives ``g cos q`` as in eq. (52)."""
    P = params or TwoLinkParams()
    tiny = 'ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"'
    return f"""<?xml version="1.0"?>
<robot name="{name}">
  <link name="base"/>
  <link name="link1">
    <inertial><origin xyz="{P.rc1!r} 0 0" rpy="0 0 0"/><mass value="{P.m1!r}"/><inertia {tiny}/></inertial>
  </link>
  <link name="link2">
    <inertial><origin xyz="{P.rc2!r} 0 0" rpy="0 0 0"/><mass value="{P.m2!r}"/><inertia {tiny}/></inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base"/><child link="link1"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-10" upper="10" velocity="100" effort="100"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/><origin xyz="{P.r1!r} 0 0" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-10" upper="10" velocity="100" effort="100"/>
  </joint>
</robot>
"""
