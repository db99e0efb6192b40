"""A user's tunable controller: a PD on the beam angles with gravity feed-forward.

Used by tests/test_own_controller.py as ``pd_boom:PD`` (tuning a user's controller).
"""

from dataclasses import dataclass

import casadi as ca

import workbench as wb
from workbench.controllers.tunable import Tunable


@dataclass(frozen=True, eq=False)
class PD(wb.Controller):
    """``Q = hold + kp (q_d - q) + kd (dq_d - dq)`` on the two angles; no modal force."""

    TUNABLES = (
        Tunable("kp", 1e5, 1e7, log=True, description="angle gain (N m/rad)"),
        Tunable("kd", 1e4, 1e6, log=True, description="rate gain (N m s/rad)"),
    )
    kp: float = 1e6
    kd: float = 2e5
    nominal: wb.PlatformParams | None = None
    name: str = "pd"

    def law(self, t, x, z, ref):
        n = x.numel() // 2
        hold = wb.FlexibleBoom(self.nominal or wb.PlatformParams()).equilibrium(*wb.PAPER_JOINTS).u
        e = ref.xd[:2] - x[:2]
        de = ref.dxd[:2] - x[n : n + 2]
        q = ca.DM(hold[:2]) + self.kp * e + self.kd * de
        return ca.vertcat(q, ca.DM(hold[2:n])), ca.SX.zeros(0)
