"""
LQR from python-control on the nonlinear boom
=============================================

A tutorial: linearize the flexible boom at the paper's configuration with
:func:`workbench.linearize`, design a linear-quadratic regulator with
:func:`control.lqr`, and run it in closed loop on the nonlinear plant of the paper's
scenario (with the 200 kg load the design did not know about).
"""

# %%
# Linearize at an equilibrium
# ---------------------------
# ``plant.equilibrium(theta1, theta2)`` is the static state and holding input at the beam
# angles; :func:`workbench.linearize` returns a :class:`control.StateSpace` with named
# states and inputs (the 12 states, the 6 generalized forces ``Q1..Q6``).
import casadi as ca
import control
import matplotlib.pyplot as plt
import numpy as np

import workbench as wb

design = wb.compose("paper", "nn-backstepping")  # the paper's plant, reference, load
plant, params = design.plant, design.params
eq = plant.equilibrium(*wb.PAPER_JOINTS)
sys = wb.linearize(plant, eq.x, eq.u, params)
print(sys.nstates, "states,", sys.ninputs, "inputs")
print("open-loop poles (Hz):", np.round(np.sort(np.abs(sys.poles().imag)) / (2 * np.pi), 2))

# %%
# Design the regulator
# --------------------
# Heavy weights on the beam angles, lighter ones on the modal deflections and the
# rates; the forces are cheap (they are of the order of 1e4 N m).
Q = np.diag([1e8] * 2 + [1e6] * 4 + [1e4] * 2 + [1e2] * 4)
R = 1e-6 * np.eye(sys.ninputs)
K, S, E = control.lqr(sys, Q, R)
print("slowest closed-loop pole of the linear design:", round(float(np.max(E.real)), 3), "1/s")


# %%
# The law as a workbench controller
# ---------------------------------
# A continuous :class:`workbench.Controller` writes its law in CasADi: here
# ``u = u_eq - K (x - x_ref)``, with ``x_ref = [x_d; dx_d]`` the reference and its
# derivative (the reference of the modes is zero). The workbench compiles the whole
# closed loop, so this runs at the speed of C.
#
# .. note:: **A shorter way (planned).** Adapters that turn a function or a
#    :class:`control.StateSpace` gain into a controller (``wb.controller_from_function``,
#    ``wb.controller_from_statespace``) are being added. Once they are in, the class
#    below becomes one call; until then it is the way, and it runs as it stands.
class LQR(wb.Controller):
    """State feedback about an equilibrium, tracking the reference."""

    name = "lqr"

    def __init__(self, K, x_eq, u_eq):
        self.K, self.x_eq, self.u_eq = ca.DM(K), ca.DM(x_eq), ca.DM(u_eq)

    def law(self, t, x, z, ref):
        x_ref = ca.vertcat(ref.xd, ref.dxd)
        u = self.u_eq - ca.mtimes(self.K, x - x_ref)
        return u, ca.SX(0, 1)  # no controller state


lqr = LQR(K, eq.x, eq.u)

# %%
# Run it on the nonlinear boom
# ----------------------------
# :func:`workbench.run_scenario` runs a controller of one's own on a scenario: the
# paper's initial state, reference and true parameters.
res = wb.run_scenario(design.scenario, lqr, t_final=3.0)
print(res.status, "-", res.message)
ref = design.run(t_final=3.0)  # the NN backstepping controller on the same scenario

fig, ax = plt.subplots(figsize=(7, 3))
for r, label in ((res, "LQR (linear design)"), (ref, "NN backstepping")):
    err = r.state("theta2") - r.reference[:, 1]
    print(f"{label}: max |theta2 error| after 1 s = {abs(err[r.t >= 1.0]).max():.2e} rad")
    ax.plot(r.t, err, label=label)
ax.set_xlabel("t (s)")
ax.set_ylabel("theta2 error (rad)")
ax.legend()
ax.grid(True)
fig.tight_layout()
