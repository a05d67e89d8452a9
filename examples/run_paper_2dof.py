"""Run the paper-2dof scenario from Python, exactly as the CLI does.

    python examples/run_paper_2dof.py OUT_DIR [t_final]
"""

import sys

from nsomo_cosim.analysis.scenarios import run_scenario

out = sys.argv[1] if len(sys.argv) > 1 else "runs/paper-2dof-example"
t_final = float(sys.argv[2]) if len(sys.argv) > 2 else None
r = run_scenario("paper-2dof", out, overwrite=True, t_final=t_final, progress=False)
print(r["table"])
print("NSOMO J2 IAE:", round(r["metrics"]["NSOMO"]["iae"][1], 3), "N·m·s")
