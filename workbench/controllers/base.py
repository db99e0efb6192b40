"""The controller interface shared by every controller of the workbench.

A controller is configuration (gains, its own nominal model); its state (NN weights,
integrators, an NMPC's warm start) is passed in and returned, never hidden on the
object. Two kinds exist:

* a **continuous** controller writes its law with CasADi operations in
  :meth:`Controller.law`; :func:`workbench.simulate` then builds one closed-loop ODE over
  ``[x; z]`` (plant and controller states) and hands it to one SUNDIALS integrator. The
  same law runs sampled-data (zero-order hold on ``u``, forward Euler on ``z``) at a
  chosen period through :meth:`Controller.discrete_step`.
* a natively **sampled** controller (NMPC) sets ``sample_period`` and overrides
  :meth:`Controller.discrete_step`; it is stepped once per period with a zero-order
  hold and the plant is integrated in between.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["Controller", "ReferenceSignals", "StepInfo"]


@dataclass(frozen=True)
class ReferenceSignals:
    """Reference ``x_d`` and its derivatives at one instant (CasADi or numeric)."""

    xd: object
    dxd: object
    ddxd: object


@dataclass(frozen=True)
class StepInfo:
    """What a sampled controller reports about one step (NMPC solves, fallbacks)."""

    success: bool = True
    solve_time_s: float = 0.0
    status: str = "ok"


class Controller:
    """Base class of all controllers.

    Subclasses set :attr:`name`, and either implement :meth:`law` (continuous, in
    CasADi) or set :attr:`sample_period` and implement :meth:`discrete_step`.
    """

    #: short name used by the CLI and in tables
    name: str = "controller"
    #: None for a continuous controller; the period in s of a natively sampled one
    sample_period: float | None = None

    # ------------------------------------------------------------------ state
    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the controller's own states ``z`` (empty if it has none)."""
        return ()

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    def initial_state(self, x0: np.ndarray) -> np.ndarray:
        """Initial controller state for plant state ``x0`` (zeros by default)."""
        return np.zeros(self.n_states)

    # ------------------------------------------------------------------ laws
    @property
    def is_continuous(self) -> bool:
        """True if the controller has a continuous law in CasADi."""
        return type(self).law is not Controller.law

    def law(self, t, x, z, ref: ReferenceSignals):
        """Continuous control law in CasADi operations.

        Parameters
        ----------
        t : casadi.SX
            Time.
        x : casadi.SX
            Measured plant state (12).
        z : casadi.SX
            Controller state.
        ref : ReferenceSignals
            Reference and its derivatives at ``t``.

        Returns
        -------
        u : casadi.SX
            Generalized forces (6).
        dz : casadi.SX
            Controller state derivative (same size as ``z``).
        """
        raise NotImplementedError(f"{type(self).__name__} has no continuous law")

    def monitors(self, t, x, z, ref: ReferenceSignals) -> dict:
        """Extra named signals to record (CasADi expressions), e.g. the NN output."""
        return {}

    def discrete_step(self, t: float, x: np.ndarray, z: np.ndarray, reference, period: float):
        """One sampled-data step: ``(u_k, z_{k+1}, StepInfo)``.

        Parameters
        ----------
        t : float
            Sample instant.
        x, z : numpy.ndarray
            Measured plant state and controller state at ``t``.
        reference : workbench.reference.Reference
        period : float
            Sample period in s.

        The default holds the continuous law's ``u`` over the period and advances the
        controller state by forward Euler (a digital implementation of :meth:`law`).
        """
        u, zn = self._discrete_fn(reference, period)(t, x, z)
        return np.asarray(u).ravel(), np.asarray(zn).ravel(), StepInfo()

    def _discrete_fn(self, reference, period: float):
        cache = self.__dict__.setdefault("_discrete_cache", {})
        key = (reference, float(period))
        if key not in cache:
            if not self.is_continuous:
                raise NotImplementedError(f"{type(self).__name__} must define discrete_step")
            ts = ca.SX.sym("t")
            xs = ca.SX.sym("x", 12)
            zs = ca.SX.sym("z", self.n_states)
            u, dz = self.law(ts, xs, zs, ReferenceSignals(*reference.signals(ts)))
            cache[key] = ca.Function("discrete_step", [ts, xs, zs], [u, zs + period * dz])
        return cache[key]

    def reset(self) -> None:
        """Forget any cached compiled functions (configuration is unchanged)."""
        self.__dict__.pop("_discrete_cache", None)
