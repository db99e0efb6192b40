"""
A first simulation
==================

The paper's scenario (a 200 kg load that the controller does not know) with the RBF
neural-network backstepping controller: compose the design, run it, and plot the
tracking error of the second beam's angle ``theta2``.
"""

# %%
# Compose and run
# ---------------
# :func:`workbench.compose` builds everything from the scenario and controller names:
# the true plant, the controller with its nominal model, the reference and the solver.
# ``Design.run`` returns a :class:`workbench.SimResult`; it never raises for a failing
# run, so look at its status.
import matplotlib.pyplot as plt

import workbench as wb

design = wb.compose("paper", "nn-backstepping")
res = design.run(t_final=3.0)
print(res.status, "-", res.message)
print("wall time of the run:", round(res.wall_time_s, 3), "s")

# %%
# The theta2 tracking error
# -------------------------
# ``res.state(name)`` is one state over ``res.t``; ``res.reference`` holds the
# reference of the six coordinates ``theta1, theta2, delta11, delta12, delta21, delta22``
# (column 1 is theta2's).
error = res.state("theta2") - res.reference[:, 1]
print(f"max |theta2 error| after 1 s: {abs(error[res.t >= 1.0]).max():.2e} rad")

fig, ax = plt.subplots(figsize=(7, 3))
ax.plot(res.t, error)
ax.set_xlabel("t (s)")
ax.set_ylabel("theta2 error (rad)")
ax.set_title("NN backstepping, paper scenario")
ax.grid(True)
fig.tight_layout()

# %%
# The metrics the command line prints
# -----------------------------------
# ``workbench simulate --controller nn-backstepping --scenario paper --json`` prints
# this summary (for the scenario's 10 s).
metrics = design.summary(res)["metrics"]
print({k: round(v, 5) for k, v in metrics.items() if k.startswith("max_")})
