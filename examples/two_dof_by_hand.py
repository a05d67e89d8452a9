"""Build the paper's 2-DOF loop by hand from blocks, run it, and print the IAE.

    python examples/two_dof_by_hand.py [t_final]
"""

import sys

import numpy as np

from nsomo_cosim import Master, TwoLinkArm, blocks, make_observer
from nsomo_cosim.disturbances import paper_2dof_disturbance
from nsomo_cosim.metrics import iae
from nsomo_cosim.plants.two_link import TwoLinkPlant

t_final = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
arm = TwoLinkArm()                       # the observer's (and controller's) model
dist = paper_2dof_disturbance()          # tau_ext = [5 sin t, 5 sgn(sin t)]
noise = blocks.SensorNoise(bound=6.0e-4)

m = Master(h=1e-3)
m.add(
    TwoLinkPlant("plant", disturbance=dist),
    blocks.PDGravityController("ctrl", arm, blocks.SineTrajectory(1.0, 1.0), Kp=[100.0, 50.0], Kd=[8.0, 1.3]),
    blocks.Sensor("sensor", 2, q=noise, dq=noise, tau=noise, seed=0),
    blocks.ModelTerms("model", arm),
    blocks.ObserverBlock("nsomo", make_observer("NSOMO", 2, k=15, mu=0.6, alpha=10, beta=0.4)),
)
# the measured signals feed the model and the observer; the observer's p and beta come from the model (the
# plant outputs a true p too: an input two blocks could feed is refused until it is named); the rest joins by
# name: plant.q -> ctrl.q and sensor.q, plant.dq -> ctrl.dq and sensor.dq, ctrl.tau -> plant.tau and sensor.tau
m.interconnect([("sensor.q_meas", "model.q"), ("sensor.dq_meas", "model.dq"), ("sensor.tau_meas", "nsomo.tau"),
                ("model.p", "nsomo.p"), ("model.beta", "nsomo.beta")])

res = m.run(t_final, record=["plant.tau_ext", "nsomo.tau_ext"])
print("evaluation order:", m.order())
print("NSOMO IAE per joint (N·m·s):", np.round(iae(res["nsomo.tau_ext"], res["plant.tau_ext"], m.h), 3))
