"""CVODES and IDAS (SUNDIALS, through ``casadi.integrator``).

The right-hand side and its exact Jacobian are code-generated and compiled (cached by
:mod:`workbench.integrators.cache`) where a C compiler exists. After a failure the run is
redone output interval by output interval to keep the trajectory up to the failing one.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .base import Integration, IntegrationStatus, OdeProblem
from .cache import load_library
from .options import SolverOptions

__all__ = [
    "SundialsIntegrator",
    "casadi_options",
    "compiled_ode",
    "ode_source",
    "cvodes_options",
    "IDAS_OPTIONS",
    "make_cvodes",
    "make_idas",
]

_COMMON = frozenset({"rtol", "atol", "max_num_steps", "max_step", "compiled"})
IDAS_OPTIONS = _COMMON | {"linear_solver"}


def cvodes_options(options: SolverOptions) -> frozenset[str]:
    """The SolverOptions fields CVODES reads (the linear solver only with Newton)."""
    used = _COMMON | {"method", "nonlinear_iteration"}
    return used | {"linear_solver"} if options.nonlinear_iteration == "newton" else used


def casadi_options(options: SolverOptions, plugin: str) -> dict:
    """The ``casadi.integrator`` options of ``plugin`` ("cvodes" or "idas")."""
    opts = {
        "abstol": float(options.atol),
        "reltol": float(options.rtol),
        "max_num_steps": int(options.max_num_steps),
    }
    if plugin == "cvodes":
        opts["linear_multistep_method"] = options.method
        opts["nonlinear_solver_iteration"] = options.nonlinear_iteration
    if plugin == "idas" or options.nonlinear_iteration == "newton":
        opts["linear_solver"] = options.linear_solver
    if options.max_step is not None:
        opts["max_step_size"] = float(options.max_step)
    return opts


def _functions(t, x, p, ode):
    e = ca.SX(0, 1)
    nx = x.numel()
    dae = ca.Function("dae", [t, x, e, p, e], [ode, e, e, e], ca.dyn_in(), ca.dyn_out())
    dae_f = ca.Function("daeF", [t, x, e, p, e], [ode, e], ca.dyn_in(), ["ode", "alg"])
    jac_f = ca.Function(
        "jacF",
        [t, x, e, p, e],
        [ca.jacobian(ode, x), ca.SX(0, nx), ca.SX(nx, 0), ca.SX(0, 0)],
        ca.dyn_in(),
        ["jac_ode_x", "jac_alg_x", "jac_ode_z", "jac_alg_z"],
    )
    return dae, dae_f, jac_f


def compiled_ode(t, x, p, ode, *, name: str = "ode", compile: bool = True):
    """A DAE Function for ``casadi.integrator`` from an SX ODE, compiled where possible.

    The right-hand side (``daeF``) and its exact Jacobian (``jacF``) go into one C file
    compiled once into the cache and loaded with ``casadi.external``; the integrator's
    factory picks both by name, so both run as compiled C.

    Parameters
    ----------
    t, x, p : casadi.SX
        Symbolic time, state and parameters.
    ode : casadi.SX
        The state derivative.
    name : str
        Prefix of the cached library.
    compile : bool
        False returns the SX Function without compiling.

    Returns
    -------
    casadi.Function
        ``(t, x, z, p, u) -> (ode, alg, quad, zero)``, compiled (External) or SX; SX
        where compiling is impossible (one warning, same results, slower).
    """
    if not compile:
        return _functions(t, x, p, ode)[0]
    src = ode_source(t, x, p, ode, name=name)
    lib = load_library(src, name, lambda path: ca.external("dae", path))
    return _functions(t, x, p, ode)[0] if lib is None else lib


def ode_source(t, x, p, ode, *, name: str = "ode") -> str:
    """The C source of :func:`compiled_ode`: ``daeF``, ``jacF`` and ``dae``."""
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in _functions(t, x, p, ode):
        gen.add(f)
    return gen.dump()


class SundialsIntegrator:
    """CVODES or IDAS for one problem over a fixed relative output grid."""

    def __init__(
        self, problem: OdeProblem, options: SolverOptions, grid, plugin: str = "cvodes"
    ) -> None:
        if plugin not in ("cvodes", "idas"):
            raise ValueError(f"plugin must be 'cvodes' or 'idas', got {plugin!r}")
        self.name, self.problem, self.options = plugin, problem, options
        self.grid = np.asarray(grid, dtype=float).ravel()
        self.dae = compiled_ode(
            problem.t, problem.x, problem.p, problem.rhs, name=problem.name,
            compile=options.compiled,
        )  # fmt: skip
        self._opts = casadi_options(options, plugin)
        self.F = ca.integrator("sim", plugin, self.dae, 0.0, list(self.grid), self._opts)

    def integrate(self, x0, p) -> Integration:
        try:
            W = np.asarray(self.F(x0=x0, p=p)["xf"])
        except RuntimeError as err:
            return self._march_until_failure(x0, p, str(err))
        return Integration(
            W.T, IntegrationStatus.OK, "integrated to the final time", "", _stats(self.F)
        )

    def _march_until_failure(self, x0, p, first_error: str) -> Integration:
        """Integrate output interval by output interval up to the first failing one."""
        t0 = self.problem.time_offset(p)
        times = t0 + self.grid
        idx = self.problem.time_offset_index
        cols = [np.asarray(x0, dtype=float).ravel()]
        reason = _short(first_error)
        stats = {"nsteps": 0, "nfevals": 0}
        cache: dict = {}
        # a grid of two points has no intermediate output to keep: the call above was it
        for k in range(len(times) - 1 if len(times) > 2 else 0):
            if idx is None:  # absolute time: one integrator per interval
                step = ca.integrator(
                    "step", self.name, self.dae, self.grid[k], self.grid[k + 1], self._opts
                )
                pk = p
            else:  # restart at 0 with the offset moved to this output time
                h = round(float(times[k + 1] - times[k]), 12)
                if h not in cache:
                    cache[h] = ca.integrator("step", self.name, self.dae, 0.0, h, self._opts)
                step = cache[h]
                pk = np.array(p, dtype=float)
                pk[idx] = times[k]
            try:
                wn = np.asarray(step(x0=cols[-1], p=pk)["xf"]).ravel()
            except RuntimeError as err:
                reason = _short(str(err))
                break
            for key, v in _stats(step).items():
                if key in stats:
                    stats[key] += v
            cols.append(wn)
            if not np.all(np.isfinite(wn)):
                break
        t_fail = times[len(cols) - 1]
        message = (
            f"integrator failed after t = {t_fail:g} s: {reason}. "
            "The system may be diverging; check the controller gains and input limits, or "
            "loosen the tolerances / raise max_num_steps."
        )
        return Integration(np.vstack(cols), IntegrationStatus.FAILED, message, reason, stats)


def make_cvodes(problem: OdeProblem, options: SolverOptions, grid) -> SundialsIntegrator:
    """Registry factory of ``"cvodes"``."""
    return SundialsIntegrator(problem, options, grid, "cvodes")


def make_idas(problem: OdeProblem, options: SolverOptions, grid) -> SundialsIntegrator:
    """Registry factory of ``"idas"``."""
    return SundialsIntegrator(problem, options, grid, "idas")


def _stats(F) -> dict:
    s = F.stats()
    keep = ("nsteps", "nfevals", "nlinsetups", "netfails", "nniters", "nncfails")
    return {k: int(s[k]) for k in keep if k in s}


def _short(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    return lines[-1][:300] if lines else err[:300]
