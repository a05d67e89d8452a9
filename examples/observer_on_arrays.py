"""Use an observer directly on recorded arrays (no master): the 2-DOF arm's
momentum under a constant external torque, estimated by all three observers.

    python examples/observer_on_arrays.py
"""

import numpy as np

from nsomo_cosim import make_observer, run_observer

h, N, tau_ext = 1e-3, 2000, np.array([1.0, -2.0])
t = h * np.arange(N)
p = np.cumsum(np.r_[np.zeros((1, 2)), np.tile(h * tau_ext, (N - 1, 1))], axis=0)  # dp/dt = tau_ext
zeros = np.zeros_like(p)
for kind in ("GM", "SOMO", "NSOMO"):
    r = run_observer(make_observer(kind, 2), t, zeros, p, zeros)
    print(f"{kind:6s} r at t = 0.1 s: {np.round(r[100], 3)}, at 2 s: {np.round(r[-1], 3)} N·m")
