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
# :func:`workbench.controller_from_statespace` turns a :class:`control.StateSpace` that
# reads the tracking error ``e = x_ref - x`` into a controller, ``u = u0 + y``; the
# static gain ``K`` is ``control.ss([], [], [], K)`` and ``u0`` the holding input of the
# equilibrium (``x_ref = [x_d; dx_d]`` is the reference and its derivative; the
# reference of the modes is zero). A continuous system becomes a CasADi law: the
# workbench compiles the whole closed loop, so this runs at the speed of C, and the
# margins linearize it like a built-in controller.
lqr = wb.controller_from_statespace(control.ss([], [], [], K), u0=eq.u, name="lqr")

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

# %%
# A Monte Carlo sweep with the built-in controllers
# -------------------------------------------------
# :func:`workbench.register_controller` gives the controller a name, so studies take it
# like a built-in one (``"module:attribute"`` names it for a study's pool or Dask
# workers, which are fresh processes). Eight samples of the uncertain plant (load,
# beam stiffness and masses), serially:
wb.register_controller("lqr", lambda nominal=None: lqr)
study = wb.Study(
    scenarios=("paper",), controllers=("lqr", "nn-backstepping"), samples=8, t_final=3.0
)
result = study.run(None, executor="serial", progress=False)
errors = result.table[result.table.metric == "max_platform_error_m"]
print(errors.groupby("controller")["value"].describe()[["count", "50%", "max"]])

# %%
# Stability margins of the LQR loop
# ---------------------------------
# The loop broken at the plant input, linearized with the controller (here a static
# gain) at the paper's configuration and the true plant's parameters:
report = wb.margin_report(lqr, plant, wb.OperatingPoint.paper(params))
print(report.table())

# %%
# The loop in the frequency domain, drawn with python-control's plotting functions:
# the Bode plot of the loop of ``Q2`` (the other channels closed) with the report's
# margins marked, its Nyquist plot, and the singular values of ``S`` and ``T``.
pf = wb.analysis.plots_frequency
loop = pf.margin_loop(lqr, plant, wb.OperatingPoint.paper(params))
pf.plot_loop_bode(loop, 1, report)
pf.plot_loop_nyquist(loop, 1)
pf.plot_sensitivities(loop, report)
