"""A user's controller module, as a control engineer writes one: an LQR from python-control.

Used by tests/test_own_controller.py as ``lqr_boom:lqr`` (a factory) and
``lqr_boom:sampled_lqr`` (a plain function law).
"""

import control
import numpy as np

import workbench as wb


def design(nominal=None):
    """Gain, holding input and closed-loop eigenvalues at the paper's configuration."""
    plant = wb.FlexibleBoom(nominal or wb.PlatformParams())
    eq = plant.equilibrium(*wb.PAPER_JOINTS)
    lin = wb.linearize(plant, eq.x, eq.u)
    Q = np.diag([1e4] * 6 + [1e2] * 6)
    R = 1e-8 * np.eye(6)
    K, _, E = control.lqr(lin.A, lin.B, Q, R)
    return K, eq.u, E


def lqr(nominal=None):
    """The LQR as a workbench controller: u = u_hold + K (x_d - x)."""
    K, hold, _ = design(nominal)
    return wb.controller_from_statespace(control.ss([], [], [], K), u0=hold, name="lqr")


_K, _HOLD, _ = design(wb.get_scenario("paper-exact").nominal)


def sampled_lqr(t, x, reference):
    """The same law as a plain function (sampled by the workbench)."""
    xd = np.concatenate([reference.xd, reference.dxd])
    return _HOLD + _K @ (xd - x)
