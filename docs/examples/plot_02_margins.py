"""
Stability margins at the paper's configuration
==============================================

Linearize a controller with its own states about the closed-loop operating point at the
paper's configuration (``theta1 = 2 pi / 3``, ``theta2 = 0``) and report its margins at
the plant input: loop-at-a-time gain, phase and delay margins, the MIMO disk margin, the
peak sensitivity and the closed-loop poles (python-control underneath).
``workbench margins --controller nn-backstepping`` prints the same report.
"""

# %%
# The report
# ----------
# :class:`workbench.OperatingPoint` ``.paper(params)`` is the paper's configuration with
# the design's true parameters (the 200 kg load the controller does not know).
import matplotlib.pyplot as plt
import numpy as np

import workbench as wb

d = wb.compose("paper", "nn-backstepping")
report = wb.margin_report(d.controller, d.plant, wb.OperatingPoint.paper(d.params))
print(report.table())

# %%
# The disk margin
# ---------------
# ``alpha`` is the smallest simultaneous gain and phase perturbation at all inputs that
# destabilizes the loop; the NN backstepping loop's is small because a lightly damped
# pole near 5.8 Hz sits close to the imaginary axis (docs: design/margins).
dm = report.disk_margin
print(f"disk margin alpha = {dm.alpha:.3f} at {dm.frequency_rad_s / (2 * np.pi):.2f} Hz")

# %%
# The closed-loop poles
# ---------------------
# The poles of the linearized loop (plant, controller and its adaptive states); the
# zero poles are the adaptive weights' integrators.
poles = np.asarray(report.poles)
fig, ax = plt.subplots(figsize=(6, 4))
ax.plot(poles.real, poles.imag / (2 * np.pi), "x")
ax.set_xlabel("real part (1/s)")
ax.set_ylabel("imaginary part (Hz)")
ax.set_title("closed-loop poles, NN backstepping at the paper's configuration")
ax.grid(True)
fig.tight_layout()
