"""A Panda pushed by a ball, its closed loop built from blocks, then run twice: stepped in Python, and fused into one
compiled loop (PandaLoop) that drives Bullet from C. Prints both runs' wall time and how far they differ.

    python examples/panda_compiled_loop.py [t_final]
"""

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nsomo_cosim import Master, blocks, make_observer
from nsomo_cosim.plants.panda.gaz_log import gaz_dir
from nsomo_cosim.plants.panda.loop import PandaLoop
from nsomo_cosim.plants.panda.plant import ContactObject, PandaPlant
from nsomo_cosim.plants.panda.urdf import load_parameters, write_urdf
from nsomo_cosim.robot_model import URDFModel

t_final = float(sys.argv[1]) if len(sys.argv) > 1 else 3.0
q_home = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.7, 0.8])
folder = Path(tempfile.mkdtemp())
urdf = write_urdf(folder / "panda.urdf", load_parameters(gaz_dir() / "parameters.json"), collision="mesh")
model = URDFModel(urdf)  # the controller's and observer's model (here: exact)


def build(compiled: bool) -> Master:
    ball = ContactObject("ball", "sphere", 0.05, path=lambda t: (0.46, 0.25 - 0.2 * min(t, 1.0), 0.62),
                         stiffness=300.0, damping=20.0)  # reaches the flange at about 0.75 s and stays
    plant = PandaPlant("plant", urdf, q_home, objects=[ball])
    ctrl = blocks.PDGravityController("ctrl", model, lambda t: (q_home, np.zeros(7)),
                                      Kp=[400, 400, 300, 300, 100, 60, 30], Kd=[20, 20, 10, 10, 3, 3, 1.5])
    m = Master(h=1e-3)
    m.add(*([PandaLoop("plant", plant, ctrl)] if compiled else [plant, ctrl]))  # the fused block keeps the name
    m.add(blocks.ModelTerms("model", model), blocks.ObserverBlock("nsomo", make_observer("NSOMO", 7)))
    m.interconnect([("plant.q", "model.q"), ("plant.dq", "model.dq"), ("plant.tau_meas", "nsomo.tau"),
                    ("model.p", "nsomo.p"), ("model.beta", "nsomo.beta")])
    return m


runs = {}
for compiled in (False, True):
    m = build(compiled)
    t0 = time.perf_counter()
    runs[compiled] = m.run(t_final, record=["plant.q", "plant.tau_ext", "nsomo.tau_ext"], progress=False)
    print(f"{'compiled loop' if compiled else 'Python blocks'}: {time.perf_counter() - t0:.2f} s wall for "
          f"{t_final:g} s simulated; blocks run after the loop: {m.deferred()}")
py, c = runs[False], runs[True]
print("peak contact torque, joint 2 (N·m):", round(float(np.abs(py["plant.tau_ext"][:, 1]).max()), 3))
dr = np.abs(c["nsomo.tau_ext"] - py["nsomo.tau_ext"]).max(axis=1)
print("largest difference, compiled vs Python: q", f"{np.abs(c['plant.q'] - py['plant.q']).max():.1e} rad;",
      f"NSOMO residual {dr[20:].max():.1e} N·m after 20 ms, {dr[:20].max():.1e} N·m before")
# In the first milliseconds the exact model leaves NSOMO's sliding variable at round-off level, where the NRL's
# explicit step amplifies its seed (1e-10 N·m, different in the two runs) into a short transient; then both agree.
