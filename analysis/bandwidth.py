"""Observer bandwidth and noise sensitivity (python-control).

With an exact model, every observer's error ``p~`` obeys
``dp~/dt = tau_ext - u(p~)`` and estimates ``r``; so:

* **GM** is the linear filter ``r / tau_ext = K / (s + K)`` (bandwidth ``K`` rad/s).
  Its discrete form (explicit Euler, the update of :mod:`nsomo_cosim.observers`) is
  ``r_{k+1} = (1 - hK) r_k + hK tau_ext,k``, i.e. ``H(z) = hK / (z - 1 + hK)``;
  the exact zero-order-hold discretisation is ``(1 - e^{-Kh}) / (z - e^{-Kh})``.
* Noise: a momentum error ``n_p`` (e.g. from velocity noise, ``n_p = M n_dq``) reaches
  ``r`` through ``K (z - 1) / (z - 1 + hK)`` (high-pass, gain ``K`` at high
  frequency); torque noise ``n_tau`` through ``-hK / (z - 1 + hK)`` (low-pass).
* **NSOMO**'s correction is the static odd nonlinearity ``phi`` (the NRL); its
  describing function ``N(A)`` (python-control's ``describing_function``) is an
  amplitude-dependent GM gain. By harmonic balance for ``tau_ext = a sin(w t)``,
  ``p~ = tau_ext / (jw + N(A))`` with ``A = |p~|``: the gain ``|r/tau_ext| =
  N/|jw + N|`` is ``1/√2`` where ``N(A) = w`` with ``A = a / (√2 w)``.
* **SOMO** (``r = sigma``): ``u = T N_sqrt(A) p~ + sigma``, ``sigma = Q N_sgn(A) p~ / (jw)``,
  so ``r/tau_ext = (Q N_sgn/(jw)) / (jw + T N_sqrt + Q N_sgn/(jw))``, solved with ``A`` by
  fixed point. The equivalent bandwidth is where that gain is ``1/√2``.

The describing-function bandwidth is an approximation (first harmonic only); the
tuner's result is checked by simulating the discrete observers (reported beside it).
"""

from __future__ import annotations

import math
from functools import cache

import control as ct
import numpy as np
from scipy.optimize import brentq

from nsomo_cosim.errors import InputError
from nsomo_cosim.modelica import correction
from nsomo_cosim.observers import GMParams, NSOMOParams, SOMOParams

__all__ = [
    "gm_continuous",
    "gm_discrete_euler",
    "gm_discrete_zoh",
    "discrete_bandwidth",
    "gm_noise_transfers",
    "noise_gain_rms",
    "gm_noise_gains_closed_form",
    "nsomo_df",
    "somo_df",
    "nsomo_equivalent_bandwidth",
    "somo_equivalent_bandwidth",
    "tune_equal_bandwidth",
    "simulated_gain",
]


def gm_continuous(K: float) -> ct.TransferFunction:
    """``K / (s + K)``."""
    if not K > 0:
        raise InputError(f"gm.K must be > 0, got {K}")
    return ct.tf([K], [1.0, K])


def gm_discrete_euler(K: float, h: float) -> ct.TransferFunction:
    """The discrete GM of the package: ``hK / (z - 1 + hK)`` (stable iff ``0 < hK < 2``)."""
    if not (K > 0 and h > 0):
        raise InputError(f"need K > 0 and h > 0, got K = {K}, h = {h}")
    return ct.tf([h * K], [1.0, -1.0 + h * K], h)


def gm_discrete_zoh(K: float, h: float) -> ct.TransferFunction:
    """Exact ZOH discretisation of ``K/(s+K)`` (python-control ``sample_system``)."""
    return ct.sample_system(gm_continuous(K), h, method="zoh")


def discrete_bandwidth(sys: ct.TransferFunction, dbdrop: float = -3.0103) -> float:
    """First frequency (rad/s) where the gain of a discrete system falls ``dbdrop`` below DC."""
    h = sys.dt
    dc = abs(complex(sys(1.0)))
    target = dc * 10 ** (dbdrop / 20)
    w = np.geomspace(1e-3, math.pi / h, 20000)
    mag = np.abs(sys(np.exp(1j * w * h)))
    idx = np.nonzero(mag < target)[0]
    if idx.size == 0:
        return float("inf")
    i = idx[0]
    f = lambda x: abs(complex(sys(np.exp(1j * x * h)))) - target  # noqa: E731
    return brentq(f, w[i - 1], w[i]) if i > 0 else float(w[0])


def gm_noise_transfers(K: float, h: float) -> dict:
    """Discrete transfers from momentum noise ``n_p`` and torque noise ``n_tau`` to ``r``."""
    return {
        "p_to_r": ct.tf([K, -K], [1.0, -1.0 + h * K], h),
        "tau_to_r": ct.tf([-h * K], [1.0, -1.0 + h * K], h),
    }


def noise_gain_rms(sys: ct.TransferFunction, n: int = 20000) -> float:
    """RMS output per unit-RMS white input: the l2 norm of the unit-pulse response.

    python-control's discrete ``impulse_response`` applies a pulse of area 1 (height
    ``1/dt``), so its output is scaled back by ``dt`` here.
    """
    T, y = ct.impulse_response(sys, T=np.arange(n) * sys.dt)
    return float(math.sqrt(np.sum((np.squeeze(y) * sys.dt) ** 2)))


def gm_noise_gains_closed_form(K: float, h: float) -> dict:
    """l2 gains of :func:`gm_noise_transfers` in closed form: ``K sqrt(2/(2 - hK))`` from
    momentum noise and ``sqrt(hK/(2 - hK))`` from torque noise."""
    return {"p_to_r": K * math.sqrt(2 / (2 - h * K)), "tau_to_r": math.sqrt(h * K / (2 - h * K))}


# --- describing functions -------------------------------------------------------------------------
# The nonlinearities are the corrections of the Modelica blocks (fmus/modelica/NsomoCosim.mo through pymoca,
# nsomo_cosim.modelica.correction), not a copy written here.
def _nsomo_phi(P: NSOMOParams):
    gains = [float(np.asarray(v).reshape(-1)[0]) for v in (P.k, P.mu, P.alpha, P.beta, P.k2)]
    f = correction("NSOMO")

    def phi(x):  # the NSOMO correction -NRL(x), eq. (17)-(18)
        return float(f(x, *gains))

    return phi


def nsomo_df(A, P: NSOMOParams = NSOMOParams()):
    """Describing function of the NSOMO correction at amplitude(s) ``A`` (N·m·s) -> gain (1/s)."""
    out = np.real(np.asarray(ct.describing_function(_nsomo_phi(P), np.atleast_1d(A))))
    return float(out[0]) if np.ndim(A) == 0 else out


@cache
def _somo_unit_df() -> tuple[float, float]:
    """Describing functions at ``A = 1`` of the SOMO's two terms, ``|x|^(1/2) sgn x`` and ``sgn x`` (the
    Modelica SOMO's ``u`` and ``der(sigma)`` with ``T = Q = 1``)."""
    f = correction("SOMO")
    return tuple(float(np.real(np.ravel(ct.describing_function(lambda x, i=i: float(f(x, 1.0, 1.0)[i]), 1.0))[0]))
                 for i in (0, 1))


def somo_df(A):
    """``(N_sqrt(A), N_sgn(A))``: describing functions of ``|x|^(1/2) sgn x`` and ``sgn x``. Both are
    homogeneous (``F(A x) = A^g F(x)``, g = 1/2 and 0), so ``N(A) = A^(g-1) N(1)``: one evaluation each."""
    ns1, ng1 = _somo_unit_df()
    A1 = np.atleast_1d(np.asarray(A, float))
    ns, ng = ns1 * A1 ** -0.5, ng1 / A1
    return (float(ns[0]), float(ng[0])) if np.ndim(A) == 0 else (ns, ng)


def nsomo_equivalent_bandwidth(a: float, P: NSOMOParams = NSOMOParams()) -> float:
    """Equivalent bandwidth (rad/s) for a sinusoidal ``tau_ext`` of amplitude ``a`` (N·m):
    the ``w`` solving ``N(a / (√2 w)) = w``."""
    if not a > 0:
        raise InputError(f"amplitude a must be > 0, got {a}")
    g = lambda lw: math.log(nsomo_df(a / (math.sqrt(2) * math.exp(lw)), P)) - lw  # noqa: E731
    return math.exp(brentq(g, math.log(1e-6), math.log(1e9), xtol=1e-12))


def _somo_gain(a, w, T, Q):
    def den(A):
        ns, ng = somo_df(A)
        return 1j * w + T * ns + Q * ng / (1j * w)

    f = lambda lA: math.log(a / abs(den(math.exp(lA)))) - lA  # noqa: E731
    grid = np.linspace(math.log(1e-12), math.log(10 * a / w + 1e-9), 120)
    vals = np.array([f(x) for x in grid])
    change = np.nonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0]
    if change.size == 0:
        # no harmonic balance with A > 0: sigma follows exactly (sliding, |d tau_ext/dt| = a w < Q 4/pi)
        return 1.0
    i = change[-1]
    A = math.exp(brentq(f, grid[i], grid[i + 1], xtol=1e-12))
    ns, ng = somo_df(A)
    return abs(Q * ng / (1j * w)) / abs(den(A))


def somo_equivalent_bandwidth(a: float, P: SOMOParams = SOMOParams()) -> float:
    """Equivalent bandwidth (rad/s) of SOMO (``r = sigma``) for amplitude ``a`` (N·m)."""
    T, Q = (float(np.asarray(v).reshape(-1)[0]) for v in (P.T, P.Q))
    g = lambda lw: _somo_gain(a, math.exp(lw), T, Q) - 1 / math.sqrt(2)  # noqa: E731
    return math.exp(brentq(g, math.log(1e-6), math.log(1e8), xtol=1e-10))


def tune_equal_bandwidth(w_target: float, a: float, nsomo: NSOMOParams = NSOMOParams(),
                         somo_ratio: float = 1.6) -> dict:
    """Gains that give GM, SOMO and NSOMO the equivalent bandwidth ``w_target`` (rad/s) at
    the amplitude ``a`` (N·m): GM ``K = w``; NSOMO scales ``k`` (mu, alpha, beta kept);
    SOMO scales ``Q`` with ``T = somo_ratio √Q`` (the paper's tuning rule from its ref. [38])."""
    if not (w_target > 0 and a > 0):
        raise InputError(f"need w_target > 0 and a > 0, got {w_target}, {a}")

    def nsomo_with(k):
        return NSOMOParams(k=k, mu=nsomo.mu, alpha=nsomo.alpha, beta=nsomo.beta, k2=nsomo.k2)

    lk = brentq(lambda lk: math.log(nsomo_equivalent_bandwidth(a, nsomo_with(math.exp(lk)))) - math.log(w_target),
                math.log(1e-3), math.log(1e4), xtol=1e-10)
    lq = brentq(lambda lq: math.log(somo_equivalent_bandwidth(
        a, SOMOParams(T=somo_ratio * math.sqrt(math.exp(lq)), Q=math.exp(lq)))) - math.log(w_target),
        math.log(1e-2), math.log(1e5), xtol=1e-10)
    Q = math.exp(lq)
    return {"GM": GMParams(K=w_target), "SOMO": SOMOParams(T=somo_ratio * math.sqrt(Q), Q=Q),
            "NSOMO": nsomo_with(math.exp(lk))}


def simulated_gain(params, a: float, w: float, h: float = 1e-3, periods: int = 6) -> float:
    """Gain ``|r| / a`` at the fundamental, from the discrete observer fed the exact momentum of
    ``tau_ext = a sin(w t)`` (last half of the run, projected on sin and cos). The observer is the Modelica
    block of ``fmus/modelica/NsomoCosim.mo`` compiled through pymoca, integrated by explicit Euler (equal to the
    Python observer to 1e-12, ``tests/test_modelica.py``)."""
    from nsomo_cosim.modelica import observer_model

    T_end = periods * 2 * math.pi / w
    t = np.arange(0.0, T_end, h)
    tau_ext = a * np.sin(w * t)
    p = np.concatenate([[0.0], np.cumsum(h * tau_ext[:-1])])[:, None]
    z = np.zeros_like(p)
    model = observer_model(params, 1)
    x0 = np.zeros(len(model.states))  # p_hat_0 = p_0 = 0 (and sigma_0 = 0)
    r = model.euler(t, np.concatenate([z, p, z, z], 1), x0)[:, 0]
    sel = t >= T_end / 2
    c = 2 * np.mean(r[sel] * np.sin(w * t[sel]))
    s = 2 * np.mean(r[sel] * np.cos(w * t[sel]))
    return float(math.hypot(c, s) / a)
