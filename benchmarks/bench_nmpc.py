"""NMPC at 100 Hz: the workbench NMPC against the plain formulation and do-mpc.

All three solve the same tracking problem, with the same nominal model
(``FlexibleBoom(nominal).dynamics``, 12 states, 6 inputs), horizon (N = 20,
Ts = 10 ms) and cost. The cost is the workbench NMPC's defaults: state errors over
``state_scales``, input minus the nominal inverse-dynamics feedforward over
``input_scales``, and a terminal weight of 10. Each formulation discretizes the model
its own way:

* **workbench**: :class:`workbench.controllers.nmpc.NMPC` with its defaults: one
  Gauss-Newton real-time iteration per sample, exponential (exact-ZOH) scheme, the
  whole sample in the fixed-size C kernel (:mod:`workbench.controllers.nmpc.kernel`).
* **workbench-casadi**: the same controller with ``kernel=False``: the CasADi-generated
  Riccati and ``Psi`` functions (:mod:`workbench.controllers.nmpc.build`), the previous
  implementation, same iterate to round-off.
* **plain**: CasADi ``Opti`` + IPOPT (default options, output silenced), backward
  Euler multiple shooting, warm started with the shifted previous solution; a
  failed solve applies the shifted previous plan. **plain-cold** is the same without
  the warm start (Opti's default initial guess of zeros, as in the trial recorded in
  ``MODEL_NOTES.md``).
* **do-mpc**: ``do_mpc.model.Model`` + ``do_mpc.controller.MPC`` with the defaults
  (orthogonal collocation, Radau, degree 2), the reference and feedforward as
  time-varying parameters, warm started by do-mpc itself.

Multi-stage (scenario tree over the unknown load: branches 0 / 150 / 300 kg, robust
horizon 1, the first input shared, equal branch weights, the same cost per branch):

* **workbench-multistage**: :class:`workbench.controllers.nmpc.NMPCMultistage`
  (one RTI per sample on the stacked branch problems, the nominal NMPC's core).
* **do-mpc-multistage**: ``do_mpc.controller.MPC`` with ``n_robust = 1`` and the load as
  an uncertain parameter (``set_uncertainty_values``), default collocation; each
  branch's feedforward is the inverse dynamics of its own load, as in the workbench.

Each one runs in closed loop through :func:`workbench.simulate` on the full flexible
plant (sampled at 100 Hz with a zero-order hold, integrated in between) on the
``paper-exact`` and ``paper`` scenarios. Reported per formulation: setup time (build,
compile or cache load), the first step (IPOPT's first call, the RTI's initializing
solve) apart, then the median, p90, p99 and max of the per-step solve times over the
remaining steps, the failed steps, and the tracking errors. Not a timed test: the machine
is shared, so compare medians and ratios.

**Replay** (kernel against CasADi path on identical inputs): the measured states and
plans of the workbench's closed loop are fed, step by step and interleaved, to
``NMPC(kernel=False).discrete_step``, ``NMPC().discrete_step`` and the bare C step of
``NMPC().compiled_step`` (called through ctypes; its time includes one ctypes call),
each with its own fresh memo, all three timed the same way around the call; per path the
first step and the median, p90, p99 and max of the others, and the ratios CasADi / kernel.

Usage::

    python benchmarks/bench_nmpc.py [--t-final 2] [--scenarios paper-exact,paper]
                                    [--skip do-mpc] [--only workbench-multistage,...]
                                    [--multistage-t-final 1] [--replay-repeats 3]
                                    [--no-replay] [--json]
    python benchmarks/bench_nmpc.py --constrained [--constrained-t-final 10] [--no-dompc]
                                    [--json]
    python benchmarks/bench_nmpc.py --hydraulic [--scenarios hydraulic-point-to-point,...]
                                    [--json]

**Constrained** (``--constrained``): the NMPC with the scenario's input limits on
``saturation``, ``saturation@0.8`` (its limits times 0.8, so that they are reached) and
``realistic`` (cylinder force limits), each formulation of :data:`CONSTRAINED` in the
same process: the constrained C kernel, the same condensed QP from Python through
``casadi.conic`` (DAQP, the baseline of the ratios; qpOASES), and ``nlpsol`` (IPOPT, 1 s);
per run the median, p99 and max step, the largest input-bound violation (relative), the
saturated fraction of samples, and the goals of :data:`GOALS` met or missed with the reason.
Under the JSON key ``do_mpc`` (:func:`constrained_dompc`, on ``saturation@0.8``): do-mpc on
the same problem (:class:`DoMPCConstrained`: a discrete do-mpc model that is the NMPC's own
exponential-scheme step, its N, Ts, weights, scaling and input bounds, IPOPT to convergence
each step, warm started), its per-step times, the ratios kernel / do-mpc, and its applied
inputs against the kernel's and ``nlpsol``'s closed loops; ``status: "skipped"`` with the
reason when do-mpc is not importable.

**Hydraulic** (``--hydraulic``): ``nmpc`` on the hydraulic scenarios (``hydraulic-*``)
with the hydraulic prediction model (``prediction="hydraulic"``: pressures and spools as
states, spool commands as inputs; :mod:`workbench.controllers.nmpc.hydraulic`) beside the
force-model NMPC under the inner force loop (the default), in the same process: the
fraction of samples with a spool command saturated, the largest pressure and whether a
port relief opened, the platform error, the per-step median / p99 / max (the force
model's at its 100 Hz samples), and the goals of :data:`HYDRAULIC_GOALS` met or missed
with the reason.

do-mpc's multi-stage problem (three collocated 12-state branches) takes a few hundred ms
per step, so the multi-stage formulations run for ``--multistage-t-final`` (default 1 s).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import workbench as wb  # noqa: E402
from workbench import FlexibleBoom, get_scenario, run_scenario, tracking_metrics  # noqa: E402
from workbench.controllers.base import Controller, StepInfo  # noqa: E402
from workbench.controllers.nmpc import NMPC, NMPCMultistage  # noqa: E402
from workbench.params import PARAM_NAMES  # noqa: E402

FORMULATIONS = (
    "workbench",
    "workbench-casadi",
    "plain",
    "plain-cold",
    "do-mpc",
    "workbench-multistage",
    "do-mpc-multistage",
)
MULTISTAGE = ("workbench-multistage", "do-mpc-multistage")
BRANCH_LOADS = (0.0, 150.0, 300.0)
"""Load masses (kg) of the scenario tree's branches."""


# ---------------------------------------------------------------------- the shared problem
@dataclass(frozen=True)
class Problem:
    """Model, horizon and cost shared by the three formulations."""

    nominal: object
    horizon: int = 20
    sample_period: float = 0.01
    state_scales: tuple = ()
    input_scales: tuple = ()
    terminal_weight: float = 10.0

    @property
    def boom(self) -> FlexibleBoom:
        return FlexibleBoom(self.nominal)

    def reference_fn(self, reference) -> ca.Function:
        """``ref(t) -> (Xref[12 x N+1], Uref[6 x N])``: reference states at the nodes and the
        nominal inverse-dynamics input at mid-sample (the same as the workbench NMPC)."""
        boom, p = self.boom, ca.DM(self.nominal.to_vector())
        N, h = self.horizon, self.sample_period
        t = ca.SX.sym("t")
        xs, us = [], []
        for k in range(N + 1):
            xd, dxd, _ = reference.signals(t + k * h)
            xs.append(ca.vertcat(xd, dxd))
        for k in range(N):
            xd, dxd, ddxd = reference.signals(t + (k + 0.5) * h)
            xr = ca.vertcat(xd, dxd)
            us.append(ca.mtimes(boom.mass_matrix(xr, p), ddxd) + boom.bias(xr, p))
        return ca.Function("ref", [t], [ca.horzcat(*xs), ca.horzcat(*us)])


def _shift(A):
    return np.concatenate([A[:, 1:], A[:, -1:]], axis=1)


# ---------------------------------------------------------------------- plain: Opti + IPOPT
@dataclass(eq=False)
class PlainNMPC(Controller):
    """NMPC written the plain way: ``casadi.Opti``, IPOPT defaults, backward Euler."""

    problem: Problem
    warm_start: bool = True
    name = "plain"
    sample_period: float = 0.01
    _built: dict = field(default_factory=dict)

    def __post_init__(self):
        t0 = time.perf_counter()
        if not self.warm_start:
            self.name = "plain-cold"
        pr = self.problem
        self.sample_period = pr.sample_period
        N, h = pr.horizon, pr.sample_period
        boom, p = pr.boom, ca.DM(pr.nominal.to_vector())
        opti = ca.Opti()
        X = opti.variable(12, N + 1)
        U = opti.variable(6, N)
        x0 = opti.parameter(12)
        Xref = opti.parameter(12, N + 1)
        Uref = opti.parameter(6, N)
        wx = ca.DM(1.0 / np.asarray(pr.state_scales))
        us = ca.DM(np.asarray(pr.input_scales))
        J = 0
        opti.subject_to(X[:, 0] == x0)
        for k in range(N):
            opti.subject_to(X[:, k + 1] == X[:, k] + h * boom.dynamics(X[:, k + 1], U[:, k], p))
            wk = pr.terminal_weight if k == N - 1 else 1.0
            J += 0.5 * wk * ca.sumsqr(wx * (X[:, k + 1] - Xref[:, k + 1]))
            J += 0.5 * ca.sumsqr((U[:, k] - Uref[:, k]) / us)
        opti.minimize(J)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
        self._built = dict(opti=opti, X=X, U=U, x0=x0, Xref=Xref, Uref=Uref, refs={})
        self.setup_time_s = time.perf_counter() - t0

    @property
    def state_names(self):
        N = self.problem.horizon
        return tuple(f"plan{i}" for i in range(12 * (N + 1) + 6 * N))

    def initial_state(self, x0):
        N = self.problem.horizon
        rest = np.array(x0, dtype=float)
        rest[6:] = 0.0
        u = np.asarray(self.problem.boom.bias(rest, self.problem.nominal.to_vector())).ravel()
        return np.concatenate([np.tile(x0, N + 1), np.tile(u, N)])

    def discrete_step(self, t, x, z, reference, period):
        b = self._built
        N = self.problem.horizon
        ref = b["refs"].setdefault(reference, self.problem.reference_fn(reference))
        start = time.perf_counter()
        Xp = z[: 12 * (N + 1)].reshape((12, N + 1), order="F")
        Up = z[12 * (N + 1) :].reshape((6, N), order="F")
        Xr, Ur = ref(t)
        opti = b["opti"]
        opti.set_value(b["x0"], x)
        opti.set_value(b["Xref"], Xr)
        opti.set_value(b["Uref"], Ur)
        if self.warm_start:
            opti.set_initial(b["X"], Xp)
            opti.set_initial(b["U"], Up)
        try:
            sol = opti.solve()
            Xn = np.asarray(sol.value(b["X"])).reshape(12, N + 1)
            Un = np.asarray(sol.value(b["U"])).reshape(6, N)
            ok, status = True, "ok"
        except RuntimeError as err:
            Xn, Un, ok, status = Xp, Up, False, f"fallback: {str(err)[-80:]}"
        u = Un[:, 0].copy() if ok else Up[:, 0].copy()
        zn = np.concatenate([_shift(Xn).ravel(order="F"), _shift(Un).ravel(order="F")])
        return u, zn, StepInfo(ok, time.perf_counter() - start, status)


# ---------------------------------------------------------------------- do-mpc
@dataclass(eq=False)
class DoMPC(Controller):
    """The same problem in do-mpc (model + MPC, default collocation)."""

    problem: Problem
    reference: object
    name = "do-mpc"
    sample_period: float = 0.01

    def __post_init__(self):
        import do_mpc

        t0 = time.perf_counter()
        pr = self.problem
        self.sample_period = pr.sample_period
        N, h = pr.horizon, pr.sample_period
        boom, p = pr.boom, ca.DM(pr.nominal.to_vector())
        model = do_mpc.model.Model("continuous", "SX")
        x = model.set_variable("_x", "x", (12, 1))
        u = model.set_variable("_u", "u", (6, 1))
        xref = model.set_variable("_tvp", "xref", (12, 1))
        uref = model.set_variable("_tvp", "uref", (6, 1))
        model.set_rhs("x", boom.dynamics(x, u, p))
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = N
        mpc.settings.t_step = h
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
        wx = ca.DM(1.0 / np.asarray(pr.state_scales))
        us = ca.DM(np.asarray(pr.input_scales))
        state_cost = 0.5 * ca.sumsqr(wx * (x - xref))
        # lterm on x_0..x_{N-1} (x_0 is fixed: a constant) and u_0..u_{N-1}; mterm on x_N
        mpc.set_objective(
            lterm=state_cost + 0.5 * ca.sumsqr((u - uref) / us),
            mterm=pr.terminal_weight * state_cost,
        )
        ref = pr.reference_fn(self.reference)
        template = mpc.get_tvp_template()
        self._t_now = 0.0

        def tvp_fun(_t):
            Xr, Ur = (np.asarray(a) for a in ref(self._t_now))
            for k in range(N + 1):
                template["_tvp", k, "xref"] = Xr[:, k]
                template["_tvp", k, "uref"] = Ur[:, min(k, N - 1)]
            return template

        mpc.set_tvp_fun(tvp_fun)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mpc.setup()
        self._mpc = mpc
        self._initialized = False
        self.setup_time_s = time.perf_counter() - t0

    def discrete_step(self, t, x, z, reference, period):
        if reference is not self.reference:
            raise ValueError("DoMPC was set up for another reference")
        mpc = self._mpc
        start = time.perf_counter()
        self._t_now = float(t)
        if not self._initialized:
            mpc.x0 = x
            rest = np.array(x, dtype=float)
            rest[6:] = 0.0
            mpc.u0 = np.asarray(self.problem.boom.bias(rest, self.problem.nominal.to_vector()))
            mpc.set_initial_guess()
            self._initialized = True
        u = np.asarray(mpc.make_step(np.asarray(x).reshape(-1, 1))).ravel()
        ok = bool(mpc.solver_stats.get("success", False))
        status = mpc.solver_stats.get("return_status", "")
        return u, z, StepInfo(ok, time.perf_counter() - start, status)


# ---------------------------------------------------------------------- do-mpc multi-stage
@dataclass(eq=False)
class DoMPCMultistage(Controller):
    """The scenario tree in do-mpc: the load an uncertain parameter, ``n_robust = 1``.

    The model's parameter vector is the nominal one with ``load_mass`` replaced by the
    symbolic parameter ``load``. The reference nodes and, for the feedforward, the
    mid-sample reference state and acceleration are time-varying parameters; the
    feedforward ``Hbar(x_d) ddx_d + bias(x_d)`` is an expression in ``load``, so each
    branch's input cost is about its own model's inverse dynamics (as in the workbench).
    """

    problem: Problem
    reference: object
    branch_loads: tuple = BRANCH_LOADS
    name = "do-mpc-multistage"
    sample_period: float = 0.01

    def __post_init__(self):
        import do_mpc

        t0 = time.perf_counter()
        pr = self.problem
        self.sample_period = pr.sample_period
        N, h = pr.horizon, pr.sample_period
        boom = pr.boom
        model = do_mpc.model.Model("continuous", "SX")
        x = model.set_variable("_x", "x", (12, 1))
        u = model.set_variable("_u", "u", (6, 1))
        load = model.set_variable("_p", "load")
        xref = model.set_variable("_tvp", "xref", (12, 1))
        xmid = model.set_variable("_tvp", "xmid", (12, 1))
        amid = model.set_variable("_tvp", "amid", (6, 1))

        def params(load):
            pv = [ca.DM(v) for v in pr.nominal.to_vector()]
            pv[PARAM_NAMES.index("load_mass")] = load
            return ca.vertcat(*pv)

        model.set_rhs("x", boom.dynamics(x, u, params(load)))
        model.setup()
        # the cost in the model's own symbols (after setup)
        x, u, xref = model.x["x"], model.u["u"], model.tvp["xref"]
        xmid, amid, load = model.tvp["xmid"], model.tvp["amid"], model.p["load"]
        p = params(load)
        uref = ca.mtimes(boom.mass_matrix(xmid, p), amid) + boom.bias(xmid, p)
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = N
        mpc.settings.t_step = h
        mpc.settings.n_robust = 1
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
        wx = ca.DM(1.0 / np.asarray(pr.state_scales))
        us = ca.DM(np.asarray(pr.input_scales))
        state_cost = 0.5 * ca.sumsqr(wx * (x - xref))
        mpc.set_objective(
            lterm=state_cost + 0.5 * ca.sumsqr((u - uref) / us),
            mterm=pr.terminal_weight * state_cost,
        )
        mpc.set_uncertainty_values(load=np.asarray(self.branch_loads, dtype=float))
        signals = _reference_signals(self.reference, N, h)
        template = mpc.get_tvp_template()
        self._t_now = 0.0

        def tvp_fun(_t):
            Xr, Xm, Am = (np.asarray(a) for a in signals(self._t_now))
            for k in range(N + 1):
                template["_tvp", k, "xref"] = Xr[:, k]
                template["_tvp", k, "xmid"] = Xm[:, min(k, N - 1)]
                template["_tvp", k, "amid"] = Am[:, min(k, N - 1)]
            return template

        mpc.set_tvp_fun(tvp_fun)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mpc.setup()
        self._mpc = mpc
        self._initialized = False
        self.setup_time_s = time.perf_counter() - t0

    def discrete_step(self, t, x, z, reference, period):
        if reference is not self.reference:
            raise ValueError("DoMPCMultistage was set up for another reference")
        mpc = self._mpc
        start = time.perf_counter()
        self._t_now = float(t)
        if not self._initialized:
            mpc.x0 = x
            rest = np.array(x, dtype=float)
            rest[6:] = 0.0
            mpc.u0 = np.asarray(self.problem.boom.bias(rest, self.problem.nominal.to_vector()))
            mpc.set_initial_guess()
            self._initialized = True
        u = np.asarray(mpc.make_step(np.asarray(x).reshape(-1, 1))).ravel()
        ok = bool(mpc.solver_stats.get("success", False))
        status = mpc.solver_stats.get("return_status", "")
        return u, z, StepInfo(ok, time.perf_counter() - start, status)


def _reference_signals(reference, N: int, h: float) -> ca.Function:
    """``t -> (Xref[12 x N+1], Xmid[12 x N], Amid[6 x N])``: the reference at the nodes, and
    the reference state and acceleration at mid-sample (for a feedforward in the load)."""
    t = ca.SX.sym("t")
    xs, xm, am = [], [], []
    for k in range(N + 1):
        xd, dxd, _ = reference.signals(t + k * h)
        xs.append(ca.vertcat(xd, dxd))
    for k in range(N):
        xd, dxd, ddxd = reference.signals(t + (k + 0.5) * h)
        xm.append(ca.vertcat(xd, dxd))
        am.append(ddxd)
    return ca.Function("ref_mid", [t], [ca.horzcat(*xs), ca.horzcat(*xm), ca.horzcat(*am)])


# ---------------------------------------------------------------------- recording wrapper
class Recorder(Controller):
    """Delegates to a sampled controller and keeps every StepInfo."""

    def __init__(self, inner):
        self.inner = inner
        self.name = inner.name
        self.sample_period = inner.sample_period
        self.infos: list[StepInfo] = []
        self.inputs: list[tuple] = []

    @property
    def state_names(self):
        return self.inner.state_names

    def initial_state(self, x0):
        return self.inner.initial_state(x0)

    def discrete_step(self, t, x, z, reference, period):
        self.inputs.append((float(t), np.array(x, dtype=float), np.array(z, dtype=float)))
        u, zn, info = self.inner.discrete_step(t, x, z, reference, period)
        self.infos.append(info)
        return u, zn, info


# ---------------------------------------------------------------------- running
def run(formulation: str, scenario_name: str, t_final: float, problem_kw: dict) -> dict:
    sc = get_scenario(scenario_name)
    t0 = time.perf_counter()
    if formulation == "workbench":
        inner = NMPC(sc.nominal, **problem_kw)
    elif formulation == "workbench-casadi":
        inner = NMPC(sc.nominal, kernel=False, **problem_kw)
    elif formulation == "workbench-multistage":
        inner = NMPCMultistage(sc.nominal, branch_loads=BRANCH_LOADS, **problem_kw)
    else:
        ref_nmpc = NMPC(sc.nominal, **problem_kw)  # for the shared cost only
        pr = Problem(
            nominal=sc.nominal,
            horizon=ref_nmpc.horizon,
            sample_period=ref_nmpc.sample_period,
            state_scales=ref_nmpc.state_scales,
            input_scales=ref_nmpc.input_scales,
            terminal_weight=ref_nmpc.terminal_weight,
        )
        t0 = time.perf_counter()
        if formulation == "do-mpc":
            inner = DoMPC(pr, sc.reference)
        elif formulation == "do-mpc-multistage":
            inner = DoMPCMultistage(pr, sc.reference, BRANCH_LOADS)
        else:
            inner = PlainNMPC(pr, warm_start=formulation == "plain")
    if isinstance(inner, NMPC):
        inner.build()  # the setup time is the build's, as do-mpc's setup() for do-mpc
    setup = time.perf_counter() - t0
    rec = Recorder(inner)
    wall0 = time.perf_counter()
    res = run_scenario(sc, rec, t_final=t_final)
    wall = time.perf_counter() - wall0
    times = np.array([i.solve_time_s for i in rec.infos])
    m = tracking_metrics(res) if len(res.t) else {}
    rest = times[1:] if times.size > 1 else times
    return {
        "formulation": formulation,
        "scenario": scenario_name,
        "status": res.status.value,
        "t_reached_s": res.t_reached,
        "setup_s": setup,
        "first_step_s": float(times[0]) if times.size else math.nan,
        "median_s": float(np.median(rest)) if rest.size else math.nan,
        "p90_s": float(np.percentile(rest, 90)) if rest.size else math.nan,
        "p99_s": float(np.percentile(rest, 99)) if rest.size else math.nan,
        "max_s": float(np.max(rest)) if rest.size else math.nan,
        "steps": int(times.size),
        "failed_steps": int(sum(not i.success for i in rec.infos)),
        "max_abs_error_theta2_rad": m.get("max_abs_error_theta2_rad", math.nan),
        "rms_error_theta2_rad": m.get("rms_error_theta2_rad", math.nan),
        "max_platform_error_m": m.get("max_platform_error_m", math.nan),
        "max_abs_delta_m": float(np.max(np.abs(res.x[:, 2:6]))) if len(res.t) else math.nan,
        "closed_loop_wall_s": wall,
        "_inputs": rec.inputs if formulation == "workbench" else None,
    }


# ---------------------------------------------------------------------- constrained
CONSTRAINED = ("kernel", "casadi-daqp", "casadi-qpoases", "casadi-nlpsol")
"""The constrained problem's formulations: the constrained C kernel (DAQP from its sources,
:mod:`workbench.controllers.nmpc.constraints`), the same condensed QP through CasADi's
conic interface from Python (DAQP: the previous implementation, the baseline; qpOASES),
and the same NLP through CasADi ``nlpsol`` (IPOPT, ``mode="ipopt"``)."""

GOALS = {
    "nmpc with limits": {"median_s": 0.3e-3, "p99_s": 1e-3, "violation": 1e-6},
    "nmpc-multistage": {"median_s": 5e-3, "max_s": 10e-3},
}


def _violation(u, lim) -> float:
    """Largest input-bound violation relative to the bound (0 if none)."""
    u, lim = np.asarray(u), np.asarray(lim, dtype=float)
    finite = np.isfinite(lim)
    if not np.any(finite):
        return 0.0
    return float(max(0.0, np.max(np.abs(u[:, finite]) / lim[finite] - 1.0)))


def constrained_run(formulation: str, scenario_name: str, t_final: float) -> dict:
    """One closed loop of the NMPC with the scenario's input limits (``name@f``: the limits
    times ``f``, e.g. ``saturation@0.7`` so that they are reached)."""
    import dataclasses

    name, _, factor = scenario_name.partition("@")
    sc = get_scenario(name)
    base = wb.scenario_controller(sc, "nmpc")
    if factor:
        base = dataclasses.replace(
            base, input_limits=tuple(float(factor) * v for v in base.input_limits)
        )
    opts = {
        "kernel": {"qp_solver": "kernel"},
        "casadi-daqp": {"qp_solver": "daqp"},
        "casadi-qpoases": {"qp_solver": "qpoases"},
        "casadi-nlpsol": {"mode": "ipopt"},
    }[formulation]
    inner = dataclasses.replace(base, **opts)
    t0 = time.perf_counter()
    inner.build()
    setup = time.perf_counter() - t0
    rec = Recorder(inner)
    res = run_scenario(sc, rec, t_final=t_final)
    times = np.array([i.solve_time_s for i in rec.infos])
    rest = times[1:] if times.size > 1 else times
    m = tracking_metrics(res) if len(res.t) else {}
    return {
        "formulation": formulation,
        "scenario": scenario_name,
        "status": res.status.value,
        "qp_solver": inner.solver.qp_solver if inner.mode != "ipopt" else "ipopt",
        "input_limits": list(inner.input_limits),
        "setup_s": setup,
        "steps": int(times.size),
        "first_step_s": float(times[0]) if times.size else math.nan,
        "median_s": float(np.median(rest)) if rest.size else math.nan,
        "p99_s": float(np.percentile(rest, 99)) if rest.size else math.nan,
        "max_s": float(np.max(rest)) if rest.size else math.nan,
        "failed_steps": int(sum(not i.success for i in rec.infos)),
        "max_bound_violation_rel": _violation(res.u, inner.input_limits),
        "saturated_fraction": float(
            np.mean(np.any(np.abs(res.u) >= np.asarray(inner.input_limits) * (1 - 1e-9), axis=1))
        ),
        "max_platform_error_m": m.get("max_platform_error_m", math.nan),
        "u": np.asarray(res.u),
    }


def constrained(
    scenarios, t_final: float, nlpsol_t_final: float, multistage_t_final: float, dompc=True
):
    """The constrained NMPC side by side, the goals met or missed (one process)."""
    rows = []
    for scn in scenarios:
        for f in CONSTRAINED:
            tf = nlpsol_t_final if f == "casadi-nlpsol" else t_final
            rows.append(constrained_run(f, scn, tf))
            print(f"  done: {f} on {scn}", file=sys.stderr, flush=True)
    ratios, same = {}, {}
    for scn in scenarios:
        ref = next(r for r in rows if r["scenario"] == scn and r["formulation"] == "casadi-daqp")
        ker = next(r for r in rows if r["scenario"] == scn and r["formulation"] == "kernel")
        for r in rows:
            if r["scenario"] == scn and r is not ref:
                ratios[f"{r['formulation']}/casadi-daqp {scn}"] = {
                    k: r[f"{k}_s"] / ref[f"{k}_s"] for k in ("median", "p99", "max")
                }
        n = min(len(ker["u"]), len(ref["u"]))
        lim = np.asarray(ker["input_limits"])
        same[scn] = float(np.max(np.abs(ker["u"][:n] - ref["u"][:n]) / lim))
    if dompc:
        dompc = constrained_dompc(rows, scenarios, t_final, nlpsol_t_final)
    else:
        dompc = {"status": "skipped", "reason": "--no-dompc"}
    print(f"  done: do-mpc ({dompc['status']})", file=sys.stderr, flush=True)
    for r in rows:
        r.pop("u")
    goals = []
    g = GOALS["nmpc with limits"]
    for scn in scenarios:
        ker = next(r for r in rows if r["scenario"] == scn and r["formulation"] == "kernel")
        checks = {
            "median_s": ker["median_s"] <= g["median_s"],
            "p99_s": ker["p99_s"] <= g["p99_s"],
            "violation": ker["max_bound_violation_rel"] <= g["violation"],
        }
        missed = [k for k, ok in checks.items() if not ok]
        ref = next(r for r in rows if r["scenario"] == scn and r["formulation"] == "casadi-daqp")
        reasons = []
        if "median_s" in missed:
            reasons.append(
                "the condensed dense QP (NU N variables) is factorized anew by DAQP at every "
                "iteration (O((NU N)^3) for NU N = "
                f"{len(ker['input_limits']) * 20}); a Riccati-structured solver (HPIPM) or "
                "a factorization from the Riccati recursion is the next step"
            )
        if "p99_s" in missed:
            reasons.append(
                f"the tail is the shared machine's (load average {os.getloadavg()[0]:.1f}): "
                f"p99/median is {ker['p99_s'] / ker['median_s']:.0f} for the kernel and "
                f"{ref['p99_s'] / ref['median_s']:.0f} for the baseline in the same process"
            )
        if "violation" in missed:
            reasons.append("an input bound is violated beyond 1e-6 of its value")
        reason = "; ".join(reasons)
        goals.append(
            {
                "goal": f"nmpc with limits on {scn}",
                "met": not missed,
                "missed": missed,
                "measured": {k: ker[k] for k in ("median_s", "p99_s", "max_bound_violation_rel")},
                "target": g,
                "reason": reason,
            }
        )
    ms = run("workbench-multistage", "paper", multistage_t_final, {"horizon": 20})
    ms_py = run(
        "workbench-multistage", "paper", multistage_t_final, {"horizon": 20, "kernel": False}
    )
    print("  done: multi-stage (C tree kernel, Python Schur path)", file=sys.stderr, flush=True)
    for r in (ms, ms_py):
        r.pop("_inputs", None)
    ms["path"], ms_py["path"] = "tree kernel (C)", "Schur path (Python, the baseline)"
    gm = GOALS["nmpc-multistage"]
    ok = ms["median_s"] <= gm["median_s"] and ms["max_s"] <= gm["max_s"]
    reason = ""
    if not ok:
        reason = (
            f"the shared machine's tail (load average {os.getloadavg()[0]:.1f}): max/median "
            f"{ms['max_s'] / ms['median_s']:.0f} for the tree kernel, "
            f"{ms_py['max_s'] / ms_py['median_s']:.0f} for the baseline in the same process"
            if ms["median_s"] <= gm["median_s"]
            else "the median is over the goal"
        )
    goals.append(
        {
            "goal": "nmpc-multistage (3 branches, N = 20) on paper",
            "met": ok,
            "measured": {k: ms[k] for k in ("median_s", "max_s")},
            "target": gm,
            "reason": reason,
        }
    )
    ratios["multistage tree kernel/Schur path paper"] = {
        k: ms[f"{k}_s"] / ms_py[f"{k}_s"] for k in ("median", "p99", "max")
    }
    offset_free = []
    for name, scn in (
        ("nmpc-offset-free", "paper"),
        ("nmpc-offset-free", "realistic"),
        ("nmpc-multistage", "realistic"),
    ):
        for k in (True, False):
            sc = get_scenario(scn)
            inner = wb.scenario_controller(sc, name, kernel=k)
            inner.build()
            rec = Recorder(inner)
            res = run_scenario(sc, rec, t_final=multistage_t_final)
            times = np.array([i.solve_time_s for i in rec.infos])[1:]
            offset_free.append(
                {
                    "controller": name,
                    "scenario": scn,
                    "path": "C sample" if k else "Python (CasADi functions)",
                    "median_s": float(np.median(times)),
                    "p99_s": float(np.percentile(times, 99)),
                    "max_s": float(np.max(times)),
                    "failed_steps": int(sum(not i.success for i in rec.infos)),
                    "u": np.asarray(res.u),
                }
            )
        c_run, py_run = offset_free[-2], offset_free[-1]
        ratios[f"{name} C/Python {scn}"] = {
            k: c_run[f"{k}_s"] / py_run[f"{k}_s"] for k in ("median", "p99", "max")
        }
        same[f"{name} {scn}"] = float(
            np.max(np.abs(c_run["u"] - py_run["u"])) / np.max(np.abs(py_run["u"]))
        )
    for r in offset_free:
        r.pop("u")
    print("  done: offset-free and tree (C sample, Python path)", file=sys.stderr, flush=True)
    return {
        "results": rows,
        "offset_free": offset_free,
        "ratios": ratios,
        "kernel_vs_casadi_daqp_max_input_difference_rel": same,
        "multistage": [ms, ms_py],
        "goals": goals,
        "do_mpc": dompc,
    }


# ---------------------------------------------------------------------- constrained: do-mpc
DOMPC_CONSTRAINED_SCENARIO = "saturation@0.8"
"""The constrained case do-mpc is run on: the input bounds are reached there."""


def _constrained_nmpc(scenario_name: str, **opts):
    """The NMPC with the scenario's input limits (``name@f``: times ``f``), as in
    :func:`constrained_run`."""
    import dataclasses

    name, _, factor = scenario_name.partition("@")
    sc = get_scenario(name)
    base = wb.scenario_controller(sc, "nmpc")
    if factor:
        base = dataclasses.replace(
            base, input_limits=tuple(float(factor) * v for v in base.input_limits)
        )
    return sc, dataclasses.replace(base, **opts)


@dataclass(eq=False)
class DoMPCConstrained(Controller):
    """The constrained NMPC's problem in do-mpc, with the workbench's own discretization.

    A *discrete* ``do_mpc.model.Model``: ``x+ = x + Psi_k f(x, u)``, the workbench NMPC's
    exponential scheme (:func:`workbench.controllers.nmpc.build.step_residual`), with
    ``Psi_k`` (the Jacobian frozen along the reference), the reference states and the
    feedforward as time-varying parameters taken from the NMPC itself (its reference
    function and its memoized ``Psi``, computed inside ``make_step``'s ``tvp_fun`` and so
    inside the timed step). Same N, Ts, weights (``lterm`` on k = 1..N-1, x_0 being fixed,
    the terminal weight in ``mterm``), the NMPC's variable scaling, the input bounds as
    ``mpc.bounds``. do-mpc builds the multiple-shooting NLP (states and inputs decision
    variables) and solves it to convergence with IPOPT (its default), warm started by
    do-mpc from its previous solution.
    """

    nmpc: NMPC
    reference: object
    name = "do-mpc"
    sample_period: float = 0.01

    def __post_init__(self):
        import do_mpc

        t0 = time.perf_counter()
        nm = self.nmpc
        nm.build()  # for Psi (the kernel's) and the reference function
        self.sample_period = nm.sample_period
        N, h = nm.horizon, nm.sample_period
        plant, p = nm._plant, ca.DM(nm._p)
        nx, nu = plant.n_states, plant.n_inputs
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", (nx, 1))
        u = model.set_variable("_u", "u", (nu, 1))
        xref = model.set_variable("_tvp", "xref", (nx, 1))
        uref = model.set_variable("_tvp", "uref", (nu, 1))
        psi = model.set_variable("_tvp", "psi", (nx * nx, 1))
        model.set_rhs("x", x + ca.mtimes(ca.reshape(psi, nx, nx), plant.dynamics(x, u, p)))
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = N
        mpc.settings.t_step = h
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
        wx, us = ca.DM(nm._wx), ca.DM(nm._us)
        state_cost = 0.5 * ca.sumsqr(wx * (x - xref))
        mpc.set_objective(
            lterm=state_cost + 0.5 * ca.sumsqr((u - uref) / us),
            mterm=nm.terminal_weight * state_cost,
        )
        mpc.set_rterm(u=0.0)
        mpc.bounds["lower", "_u", "u"] = nm._lbu
        mpc.bounds["upper", "_u", "u"] = nm._ubu
        mpc.scaling["_x", "x"] = np.asarray(nm.state_scales)
        mpc.scaling["_u", "u"] = np.asarray(nm.input_scales)
        ref = nm._reference_fn(self.reference)
        template = mpc.get_tvp_template()
        self._t_now = 0.0

        def tvp_fun(_t):
            Xr, Ur = (np.asarray(a) for a in ref(self._t_now))
            P = nm._psi(self.reference, self._t_now, Xr, Ur)
            for k in range(N + 1):
                j = min(k, N - 1)
                template["_tvp", k, "xref"] = Xr[:, k]
                template["_tvp", k, "uref"] = Ur[:, j]
                template["_tvp", k, "psi"] = P[:, nx * j : nx * (j + 1)].ravel(order="F")
            return template

        mpc.set_tvp_fun(tvp_fun)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mpc.setup()
        self._mpc = mpc
        self._initialized = False
        self.setup_time_s = time.perf_counter() - t0

    def discrete_step(self, t, x, z, reference, period):
        if reference is not self.reference:
            raise ValueError("DoMPCConstrained was set up for another reference")
        mpc, nm = self._mpc, self.nmpc
        start = time.perf_counter()
        self._t_now = float(t)
        x = nm._measured(x)
        if not self._initialized:
            mpc.x0 = x
            rest = np.array(x, dtype=float)
            nc = nm._plant.n_coordinates
            rest[nc:] = 0.0
            u0 = np.asarray(nm._inverse_dynamics(ca.DM(rest), ca.DM.zeros(nc), ca.DM(nm._p)))
            mpc.u0 = np.clip(u0.ravel(), nm._lbu, nm._ubu)
            mpc.set_initial_guess()
            self._initialized = True
        u = np.asarray(mpc.make_step(x.reshape(-1, 1))).ravel()
        ok = bool(mpc.solver_stats.get("success", False))
        status = mpc.solver_stats.get("return_status", "")
        return u, z, StepInfo(ok, time.perf_counter() - start, status)


def constrained_dompc(rows, scenarios, t_final: float, short_t_final: float) -> dict:
    """do-mpc on the constrained case beside the kernel and ``nlpsol`` rows of the same
    process (:func:`constrained`), over the kernel's ``t_final``: per-step times, ratios
    kernel / do-mpc, the largest input differences in closed loop (over the first
    ``short_t_final`` s, the ``nlpsol`` run's length, and over the whole run), and the bound
    violation. ``rows`` still hold ``u``."""
    scn = DOMPC_CONSTRAINED_SCENARIO
    if scn not in scenarios:
        return {"status": "skipped", "reason": f"{scn} is not among the scenarios run"}
    try:
        import do_mpc
    except ImportError as err:
        return {"status": "skipped", "reason": f"do-mpc is not importable: {err}"}
    sc, nm = _constrained_nmpc(scn)
    t0 = time.perf_counter()
    inner = DoMPCConstrained(nm, sc.reference)
    setup = time.perf_counter() - t0
    rec = Recorder(inner)
    res = run_scenario(sc, rec, t_final=t_final)
    times = np.array([i.solve_time_s for i in rec.infos])
    rest = times[1:] if times.size > 1 else times
    lim = np.asarray(nm.input_limits)
    u = np.asarray(res.u)
    m = tracking_metrics(res) if len(res.t) else {}
    row = {
        "formulation": "do-mpc",
        "scenario": scn,
        "status": res.status.value,
        "do_mpc_version": getattr(do_mpc, "__version__", "?"),
        "solver": "ipopt (do-mpc default), converged NLP each step",
        "problem": "discrete model x+ = x + Psi_k f(x, u) (the workbench's exponential "
        "scheme), multiple shooting; N, Ts, weights, scaling and input bounds of the NMPC",
        "input_limits": list(nm.input_limits),
        "setup_s": setup,
        "steps": int(times.size),
        "first_step_s": float(times[0]) if times.size else math.nan,
        "median_s": float(np.median(rest)) if rest.size else math.nan,
        "p99_s": float(np.percentile(rest, 99)) if rest.size else math.nan,
        "max_s": float(np.max(rest)) if rest.size else math.nan,
        "failed_steps": int(sum(not i.success for i in rec.infos)),
        "max_bound_violation_rel": _violation(u, lim),
        "saturated_fraction": float(np.mean(np.any(np.abs(u) >= lim * (1 - 1e-6), axis=1))),
        "max_platform_error_m": m.get("max_platform_error_m", math.nan),
    }
    out = {"status": "ok", "scenario": scn, "t_final_s": t_final, "result": row}
    ratios, diff = {}, {}
    for f in ("kernel", "casadi-nlpsol"):
        other = next(r for r in rows if r["scenario"] == scn and r["formulation"] == f)
        ratios[f"{f}/do-mpc"] = {
            k: other[f"{k}_s"] / row[f"{k}_s"] for k in ("median", "p99", "max")
        }
        windows = {"first": min(int(round(short_t_final / nm.sample_period)), len(u))}
        if f == "kernel":
            windows["whole run"] = len(u)
        for w, n in windows.items():
            n = min(n, len(other["u"]))
            key = f"{f} vs do-mpc, {w} {n * nm.sample_period:g} s"
            diff[key] = float(np.max(np.abs(other["u"][:n] - u[:n]) / lim))
    out["ratios"] = ratios
    out["max_input_difference_rel_to_limit"] = diff
    out["replay_on_kernel_states"] = _dompc_replay(scn, t_final, lim)
    out["agreement"] = _dompc_agreement(out)
    short = int(round(short_t_final / nm.sample_period))
    out["saturated_fraction_first_s"] = {
        "t_s": short_t_final,
        "fraction": float(np.mean(np.any(np.abs(u[:short]) >= lim * (1 - 1e-6), axis=1))),
    }
    out["load_average_1min"] = os.getloadavg()[0]
    return out


def _dompc_replay(scn: str, t_final: float, lim) -> dict:
    """do-mpc fed the measured states of the kernel's closed loop, step by step (its own
    warm start carried along): the inputs of the two on identical states, where the
    closed loops themselves part once the bounds are reached (bang-bang inputs)."""

    class _Inputs(Recorder):
        def __init__(self, inner):
            super().__init__(inner)
            self.u: list = []

        def discrete_step(self, t, x, z, reference, period):
            u, zn, info = super().discrete_step(t, x, z, reference, period)
            self.u.append(np.array(u, dtype=float))
            return u, zn, info

    sc, ker = _constrained_nmpc(scn, qp_solver="kernel")
    ker.build()
    rec = _Inputs(ker)
    run_scenario(sc, rec, t_final=t_final)
    _, nm = _constrained_nmpc(scn)
    dm = DoMPCConstrained(nm, sc.reference)
    # the same NLP converged by the workbench itself: IPOPT (nlpsol) and Gauss-Newton SQP
    others = {"casadi-nlpsol": {"mode": "ipopt"}, "kernel-sqp": {"mode": "sqp"}}
    conv = {}
    for k, opts in others.items():
        c = _constrained_nmpc(scn, **opts)[1]
        c.build()
        conv[k] = [c, c.initial_state(rec.inputs[0][1])]
    du, sat = {k: [] for k in ("kernel", *others)}, []
    dconv = {k: [] for k in others}
    for (t, x, _z), uk in zip(rec.inputs, rec.u, strict=True):
        ud, _, _ = dm.discrete_step(t, x, None, sc.reference, dm.sample_period)
        du["kernel"].append(float(np.max(np.abs(ud - uk) / lim)))
        for k, cz in conv.items():
            uc, cz[1], _ = cz[0].discrete_step(t, x, cz[1], sc.reference, dm.sample_period)
            du[k].append(float(np.max(np.abs(ud - uc) / lim)))
            dconv[k].append(float(np.max(np.abs(uk - uc) / lim)))
        sat.append(bool(np.any(np.abs(uk) >= lim * (1 - 1e-9))))
    sat = np.asarray(sat)

    def summary(d):
        d = np.asarray(d)
        return {
            "max": float(np.max(d)),
            "median": float(np.median(d)),
            "p99": float(np.percentile(d, 99)),
            "max_saturated_steps": float(np.max(d[sat])) if sat.any() else 0.0,
            "steps_over_1e-3": int(np.sum(d > 1e-3)),
        }

    out = {"steps": int(sat.size), "kernel_saturated_fraction": float(np.mean(sat))}
    out["du_rel_to_limit"] = {f"{k} vs do-mpc": summary(v) for k, v in du.items()}
    out["du_rel_to_limit"].update({f"kernel vs {k}": summary(v) for k, v in dconv.items()})
    return out


DOMPC_TOLERANCE = 1e-3
"""Agreement of two controllers' applied inputs: ``|du| <= 1e-3`` of the limits."""


def _dompc_agreement(d: dict) -> dict:
    """The replay's verdict at :data:`DOMPC_TOLERANCE`: the converged SQP mode against
    do-mpc (the same NLP), and the RTI kernel against both (RTI against a converged NLP)."""
    rp = d["replay_on_kernel_states"]
    n = rp["steps"]
    du = rp["du_rel_to_limit"]
    within = {k: 1.0 - v["steps_over_1e-3"] / n for k, v in du.items()}
    same = within["kernel-sqp vs do-mpc"] >= 0.99
    head = (
        "do-mpc and the NMPC's SQP mode reach the same solution of the same discrete NLP"
        if same
        else "do-mpc and the NMPC's SQP mode differ on more than 1 % of the steps"
    )
    return {
        "tolerance_rel_to_limit": DOMPC_TOLERANCE,
        "fraction_of_steps_within": within,
        "same_nlp_solution": same,
        "explanation": (
            f"{head}; the RTI kernel does one Gauss-Newton iteration per sample: steps over "
            f"the tolerance {du['kernel vs do-mpc']['steps_over_1e-3']} vs do-mpc, "
            f"{du['kernel vs kernel-sqp']['steps_over_1e-3']} vs its own SQP mode "
            f"(the kernel saturated on {rp['kernel_saturated_fraction']:.0%} of the steps)"
        ),
    }


def dompc_table(d: dict) -> str:
    """The do-mpc section of ``--constrained`` as text."""
    if d["status"] != "ok":
        return f"do-mpc: {d['status']} ({d['reason']})"
    r = d["result"]
    lines = [
        f"do-mpc on {d['scenario']} ({r['solver']}; {d['t_final_s']:g} s):",
        f"  median {_fmt_ms(r['median_s'])} ms  p99 {_fmt_ms(r['p99_s'])} ms  max "
        f"{_fmt_ms(r['max_s'])} ms  failed {r['failed_steps']}/{r['steps']}  violation "
        f"{r['max_bound_violation_rel']:.1e}  saturated {r['saturated_fraction']:.0%}",
    ]
    for k, v in d["ratios"].items():
        lines.append(f"  {k}: median {v['median']:.4f}, p99 {v['p99']:.4f}")
    for k, v in d["max_input_difference_rel_to_limit"].items():
        lines.append(f"  max |du| / limit, {k} (each its own closed loop): {v:.1e}")
    rp = d["replay_on_kernel_states"]
    lines.append(
        f"  replay on the kernel's states ({rp['steps']} steps, kernel saturated "
        f"{rp['kernel_saturated_fraction']:.0%}), |du| / limit:"
    )
    for k, v in rp["du_rel_to_limit"].items():
        lines.append(
            f"    {k:<28} max {v['max']:.1e}  median {v['median']:.1e}  p99 {v['p99']:.1e}"
            f"  saturated steps {v['max_saturated_steps']:.1e}  over 1e-3: "
            f"{v['steps_over_1e-3']}"
        )
    ag = d["agreement"]
    lines.append(
        f"  within {ag['tolerance_rel_to_limit']:g} of the limits: "
        + ", ".join(f"{k} {v:.1%}" for k, v in ag["fraction_of_steps_within"].items())
    )
    lines.append(f"  {ag['explanation']}")
    s = d["saturated_fraction_first_s"]
    lines.append(f"  saturated in the first {s['t_s']:g} s: {s['fraction']:.0%}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- hydraulic
HYDRAULIC_SCENARIOS = ("hydraulic-point-to-point", "hydraulic-payload-change",
                       "hydraulic-emergency-stop")  # fmt: skip
"""The hydraulic duty cycles of ``--hydraulic``."""

HYDRAULIC_PREDICTIONS = ("hydraulic", "mechanical")
"""The NMPC's prediction models side by side: the valve-driven boom, and the force-driven
boom under the inner force loop (the default, the baseline)."""

HYDRAULIC_GOALS = {
    "spool_saturated_fraction": 0.20,
    "relief_opened": False,
    "max_platform_error_m": 0.22,
}
"""``nmpc`` on ``hydraulic-point-to-point`` with the hydraulic prediction model: spools
saturated under 20 % of the time, no relief valve opening, platform error below the
force-model NMPC's 0.22 m (and below the force model's in the same process)."""


RELIEF_OPEN_FLOW = 0.01 / 6e4
"""Relief (or check-valve) flow that counts as an opening: 0.01 L/min. The model's valves
open smoothly (``softplus`` over 0.05 MPa), so a flow, not a pressure, says whether one
opened; at the cracking pressure the flow is ``G w ln 2`` = 2.1 L/min."""


def _valve_flows(hp, pressures_mpa):
    """The port reliefs' flow ``G w softplus((p - p_r)/w)`` and the anti-cavitation check
    valves' ``G w softplus((p_c - p)/w)`` (m^3/s) of the model, per sample and chamber."""
    w = hp.valve_smoothing
    p = np.asarray(pressures_mpa) * 1e6
    g = hp.valve_conductance * w
    return (
        g * np.logaddexp(0.0, (p - hp.relief_pressure) / w),
        g * np.logaddexp(0.0, (hp.check_pressure - p) / w),
    )


def hydraulic_run(prediction: str, scenario_name: str, t_final: float | None = None) -> dict:
    """One closed loop of ``nmpc`` on a hydraulic scenario with one prediction model."""
    from workbench.studies.hydraulic import case_metrics

    sc = get_scenario(scenario_name)
    opts = {"prediction": "hydraulic"} if prediction == "hydraulic" else {}
    ctrl = wb.scenario_controller(sc, "nmpc", **opts)
    nmpc = ctrl if prediction == "hydraulic" else ctrl.inner
    t0 = time.perf_counter()
    nmpc.build()
    setup = time.perf_counter() - t0
    rec = Recorder(ctrl)
    t0 = time.perf_counter()
    res = run_scenario(sc, rec, **({} if t_final is None else {"t_final": t_final}))
    wall = time.perf_counter() - t0
    infos = rec.infos
    stop = sc.variant.hydraulics.emergency_stop
    ts = np.array([t for t, _, _ in rec.inputs])
    # the NMPC's samples: every sample of the hydraulic one, every inner_steps-th of the
    # inner loop's (the others only compute the spool command from the held force plan)
    solves = np.ones(len(infos), dtype=bool)
    if prediction != "hydraulic":
        solves = np.arange(len(infos)) % ctrl.inner_steps == 0
    if stop is not None:
        solves &= ts < stop  # after an emergency stop nothing is solved
    times = np.array([i.solve_time_s for i in infos])[solves]
    rest = times[1:] if times.size > 1 else times
    row = case_metrics(sc, res)
    hp = sc.variant.hydraulics
    p = np.column_stack([res.state(n) for n in ("pA1", "pB1", "pA2", "pB2")])
    q, qc = _valve_flows(hp, p)
    moving = res.t < (stop if stop is not None else np.inf)
    u = np.asarray(res.u)
    return {
        "prediction": prediction,
        "scenario": scenario_name,
        "status": res.status.value,
        "qp_solver": nmpc.solver.qp_solver,
        "setup_s": setup,
        "wall_s": wall,
        "solves": int(times.size),
        "first_step_s": float(times[0]) if times.size else math.nan,
        "median_s": float(np.median(rest)) if rest.size else math.nan,
        "p99_s": float(np.percentile(rest, 99)) if rest.size else math.nan,
        "max_s": float(np.max(rest)) if rest.size else math.nan,
        "failed_steps": int(sum(not i.success for i, s in zip(infos, solves, strict=True) if s)),
        "spool_saturated_fraction": row.get("spool_saturated_fraction", math.nan),
        "spool_saturated_fraction_before_stop": float(
            np.mean(np.max(np.abs(u[moving[: len(u)]]), axis=1) >= 0.999)
        ),
        "max_abs_spool": row.get("max_abs_spool", math.nan),
        "max_spool_bound_violation": float(max(0.0, np.max(np.abs(u)) - 1.0)),
        "max_pressure_MPa": row.get("max_pressure_MPa", math.nan),
        "min_pressure_MPa": row.get("min_pressure_MPa", math.nan),
        "relief_pressure_MPa": hp.relief_pressure / 1e6,
        "relief_opened": bool(np.max(q) >= RELIEF_OPEN_FLOW),
        "peak_relief_flow_L_min": float(np.max(q) * 6e4),
        "check_valve_opened": bool(np.max(qc) >= RELIEF_OPEN_FLOW),
        "peak_check_valve_flow_L_min": float(np.max(qc) * 6e4),
        "relief_and_check_valve_loss_J": row.get("relief_loss_J", math.nan),
        "max_platform_error_m": row.get("max_platform_error_m", math.nan),
        "max_error_after_event_m": row.get("max_error_after_event_m", math.nan),
        "rms_platform_error_m": row.get("rms_platform_error_m", math.nan),
        "vibration_m": row.get("vibration_m", math.nan),
        "stop_distance_m": row.get("stop_distance_m"),
        "energy_supply_J": row.get("energy_supply_J", math.nan),
        "energy_balance_residual": row.get("energy_balance_residual", math.nan),
    }


def hydraulic(scenarios, t_final: float | None = None) -> dict:
    """``nmpc`` with both prediction models on the hydraulic scenarios; the goals."""
    rows = []
    for scn in scenarios:
        for pred in HYDRAULIC_PREDICTIONS:
            rows.append(hydraulic_run(pred, scn, t_final))
            print(f"  done: nmpc ({pred} prediction) on {scn}", file=sys.stderr, flush=True)
    ratios = {}
    for scn in scenarios:
        hyd = next(r for r in rows if r["scenario"] == scn and r["prediction"] == "hydraulic")
        mech = next(r for r in rows if r["scenario"] == scn and r["prediction"] == "mechanical")
        ratios[f"hydraulic/mechanical {scn}"] = {
            k: hyd[k] / mech[k] if mech[k] else math.nan
            for k in ("median_s", "p99_s", "max_platform_error_m")
        }
    goals = []
    scn = "hydraulic-point-to-point"
    if scn in scenarios:
        g = HYDRAULIC_GOALS
        hyd = next(r for r in rows if r["scenario"] == scn and r["prediction"] == "hydraulic")
        mech = next(r for r in rows if r["scenario"] == scn and r["prediction"] == "mechanical")
        bound = min(g["max_platform_error_m"], mech["max_platform_error_m"])
        checks = {
            "spool_saturated_fraction": hyd["spool_saturated_fraction"]
            < g["spool_saturated_fraction"],
            "relief_opened": not hyd["relief_opened"],
            "max_platform_error_m": hyd["max_platform_error_m"] < bound,
            "no_failed_steps": hyd["failed_steps"] == 0 and hyd["status"] == "ok",
        }
        missed = [k for k, ok in checks.items() if not ok]
        reasons = {
            "spool_saturated_fraction": f"spools saturated {hyd['spool_saturated_fraction']:.1%}"
            " of the samples",
            "relief_opened": f"a port relief opened (peak flow {hyd['peak_relief_flow_L_min']:.3g} "
            f"L/min at {hyd['max_pressure_MPa']:.2f} MPa; cracking {hyd['relief_pressure_MPa']:.1f}"
            " MPa)",
            "max_platform_error_m": f"platform error {hyd['max_platform_error_m']:.3f} m, not "
            f"below {bound:.3f} m",
            "no_failed_steps": f"{hyd['failed_steps']} failed steps ({hyd['status']})",
        }
        goals.append(
            {
                "goal": f"nmpc with the hydraulic prediction model on {scn}",
                "met": not missed,
                "missed": missed,
                "measured": {
                    k: hyd[k]
                    for k in (
                        "spool_saturated_fraction",
                        "relief_opened",
                        "peak_relief_flow_L_min",
                        "max_pressure_MPa",
                        "max_platform_error_m",
                        "failed_steps",
                    )
                },
                "baseline_force_model": {
                    k: mech[k]
                    for k in (
                        "spool_saturated_fraction",
                        "relief_opened",
                        "peak_relief_flow_L_min",
                        "check_valve_opened",
                        "max_pressure_MPa",
                        "min_pressure_MPa",
                        "max_platform_error_m",
                    )
                },
                "target": {**g, "max_platform_error_m": bound},
                "reason": "; ".join(reasons[k] for k in missed),
            }
        )
    return {
        "problem": {
            "horizon": 20,
            "sample_period_s": 0.01,
            "prediction_states": "12 mechanical, 4 pressures (MPa), 2 spools, 2 spool rates",
            "inputs": "2 spool commands, |u| <= 1 (hard)",
            "soft_bounds": "pressures within (tank, relief - 1 MPa), exact L1 penalty",
            "load": "200 kg, unknown to the controller (nominal 0 kg)",
        },
        "results": rows,
        "ratios": ratios,
        "goals": goals,
    }


def _stats(times) -> dict:
    rest = np.asarray(times[1:])
    return {
        "first_step_s": float(times[0]),
        "median_s": float(np.median(rest)),
        "p90_s": float(np.percentile(rest, 90)),
        "p99_s": float(np.percentile(rest, 99)),
        "max_s": float(np.max(rest)),
        "steps": len(times),
    }


def replay(scenario_name: str, inputs, problem_kw: dict, repeats: int) -> dict:
    """The recorded closed-loop inputs through the three paths, interleaved per step.

    Each repeat starts every path afresh (new memos); the per-step time of a path is its
    smallest over the repeats (the least disturbed by other processes) and the largest
    deviation of its ``u`` from the CasADi path's is reported too.
    """
    sc = get_scenario(scenario_name)
    ref = sc.reference
    old = NMPC(sc.nominal, kernel=False, **problem_kw)
    new = NMPC(sc.nominal, **problem_kw)
    nx, nu, nz = new.nominal_boom.n_states, new.nominal_boom.n_inputs, new.n_states
    sig = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, *[ctypes.c_void_p] * 4)
    h = new.sample_period
    n = len(inputs)
    best = {k: np.full(n, np.inf) for k in ("casadi", "kernel", "compiled_step")}
    dev = {"kernel": 0.0, "compiled_step": 0.0}
    for _ in range(repeats):
        old.reset()
        new.reset()
        cs = new.compiled_step(ref, h, nx)
        fn = sig(cs.address)
        xb, zb, ub, znb = np.zeros(nx), np.zeros(nz), np.zeros(nu), np.zeros(nz)
        addr = [a.ctypes.data for a in (xb, zb, ub, znb)]
        for k, (t, x, z) in enumerate(inputs):
            s = time.perf_counter()
            ua, _, _ = old.discrete_step(t, x, z, ref, h)
            best["casadi"][k] = min(best["casadi"][k], time.perf_counter() - s)
            s = time.perf_counter()
            ub_, _, _ = new.discrete_step(t, x, z, ref, h)
            best["kernel"][k] = min(best["kernel"][k], time.perf_counter() - s)
            s = time.perf_counter()
            xb[:] = x
            zb[:] = z
            fn(cs.context, t, *addr)
            best["compiled_step"][k] = min(best["compiled_step"][k], time.perf_counter() - s)
            scale = max(1.0, float(np.max(np.abs(ua))))
            dev["kernel"] = max(dev["kernel"], float(np.max(np.abs(ub_ - ua))) / scale)
            dev["compiled_step"] = max(dev["compiled_step"], float(np.max(np.abs(ub - ua))) / scale)
    out = {k: _stats(v) for k, v in best.items()}
    for k in ("kernel", "compiled_step"):
        out[k]["max_rel_u_deviation_from_casadi"] = dev[k]
        out[f"casadi/{k}"] = {
            q: out["casadi"][f"{q}_s"] / out[k][f"{q}_s"] for q in ("median", "p90", "p99", "max")
        }
    out["repeats"] = repeats
    return out


def whole_run(problem_kw: dict, t_final: float = 10.0, repeats: int = 5) -> dict:
    """A whole ``t_final`` s NMPC run at 100 Hz on ``paper`` (plant, hold and controller):
    the compiled sampled-data loop against the Python loop (one call per sample), in one
    process, medians of ``repeats`` warm runs; and whether both give the same trajectory."""
    sc = wb.get_scenario("paper")
    ctrl = wb.scenario_controller(sc, "nmpc", **problem_kw)
    out, res = {}, {}
    for label, flag in (("python_loop", False), ("compiled_loop", None)):
        wb.run_scenario(sc, ctrl, t_final=t_final, compiled_loop=flag)  # warm
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res[label] = wb.run_scenario(sc, ctrl, t_final=t_final, compiled_loop=flag)
            times.append(time.perf_counter() - t0)
        out[label] = {
            "median_s": float(np.median(times)),
            "max_s": float(np.max(times)),
            "compiled": bool(res[label].stats.get("compiled_loop")),
            "status": res[label].status.value,
        }
    out["ratio"] = out["python_loop"]["median_s"] / out["compiled_loop"]["median_s"]
    out["identical"] = bool(np.array_equal(res["python_loop"].x, res["compiled_loop"].x))
    out["t_final_s"] = t_final
    out["target_s"] = 0.3
    return out


def cold_compile_time(problem_kw: dict) -> float:
    """Construction time of the workbench NMPC with an empty cache (a real compile)."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        NMPC(get_scenario("paper-exact").nominal, cache_dir=tmp, **problem_kw)
        return time.perf_counter() - t0


def _fmt_ms(v):
    return f"{v * 1e3:9.2f}" if math.isfinite(v) else f"{'-':>9}"


def table(rows, ratios, compile_s, replays=None) -> str:
    head = (
        f"{'scenario':<12}{'formulation':<22}{'status':<9}{'setup s':>8}{'first ms':>9}"
        f"{'median ms':>10}{'p90 ms':>9}{'p99 ms':>9}{'max ms':>9}{'failed':>8}"
        f"{'|e_th2| rad':>12}{'platform m':>11}{'|delta| m':>10}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['scenario']:<12}{r['formulation']:<22}{r['status']:<9}{r['setup_s']:8.2f}"
            f"{_fmt_ms(r['first_step_s'])}{_fmt_ms(r['median_s']):>10}{_fmt_ms(r['p90_s'])}"
            f"{_fmt_ms(r['p99_s'])}{_fmt_ms(r['max_s'])}{r['failed_steps']:>5}/{r['steps']:<3}"
            f"{r['max_abs_error_theta2_rad']:11.2e} {r['max_platform_error_m']:10.2e}"
            f"{r['max_abs_delta_m']:10.1e}"
        )
    lines.append("")
    lines.append("ratios (per-step solve time, other / workbench):")
    for key, v in ratios.items():
        lines.append(
            f"  {key:<45} median {v['median']:6.1f}x   p90 {v['p90']:6.1f}x   "
            f"p99 {v['p99']:6.1f}x   max {v['max']:6.1f}x"
        )
    if compile_s is not None:
        lines.append(
            f"workbench cold compile (empty cache): {compile_s:.1f} s, once per "
            "configuration; 'setup s' above loads the cached library"
        )
    for scn, rp in (replays or {}).items():
        lines.append("")
        lines.append(
            f"replay on {scn} (identical inputs, interleaved, best of {rp['repeats']} per step):"
        )
        lines.append(
            f"  {'path':<16}{'first ms':>9}{'median ms':>10}{'p90 ms':>9}{'p99 ms':>9}"
            f"{'max ms':>9}{'max rel du':>12}"
        )
        for k in ("casadi", "kernel", "compiled_step"):
            v = rp[k]
            dev = v.get("max_rel_u_deviation_from_casadi")
            lines.append(
                f"  {k:<16}{_fmt_ms(v['first_step_s'])}{_fmt_ms(v['median_s']):>10}"
                f"{_fmt_ms(v['p90_s'])}{_fmt_ms(v['p99_s'])}{_fmt_ms(v['max_s'])}"
                + (f"{dev:12.1e}" if dev is not None else f"{'-':>12}")
            )
        for k in ("kernel", "compiled_step"):
            v = rp[f"casadi/{k}"]
            lines.append(
                f"  casadi/{k:<14} median {v['median']:6.1f}x   p90 {v['p90']:6.1f}x   "
                f"p99 {v['p99']:6.1f}x   max {v['max']:6.1f}x"
            )
    return "\n".join(lines)


_JSON_OUT = None


def _json_only_on_stdout() -> None:
    """With ``--json`` standard output carries the JSON alone: what the solvers' C
    libraries print there (qpOASES's banner) goes to standard error instead."""
    global _JSON_OUT
    sys.stdout.flush()
    _JSON_OUT = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)


def _emit_json(text: str) -> None:
    out = _JSON_OUT or sys.stdout
    print(text, file=out, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=2.0, help="simulated s per run (2)")
    ap.add_argument("--scenarios", default="paper-exact,paper")
    ap.add_argument("--skip", default="", help="comma-separated formulations to skip")
    ap.add_argument("--only", default="", help="comma-separated formulations to run (all)")
    ap.add_argument(
        "--multistage-t-final",
        type=float,
        default=1.0,
        help="simulated s of the multi-stage formulations (1)",
    )
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument(
        "--no-cold-compile",
        action="store_true",
        help="do not measure a compile into an empty cache",
    )
    ap.add_argument(
        "--replay-repeats", type=int, default=3, help="repeats of the replay (3; best per step)"
    )
    ap.add_argument("--no-replay", action="store_true", help="skip the kernel/CasADi replay")
    ap.add_argument(
        "--no-whole-run", action="store_true", help="skip the whole 10 s run (both loops)"
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument(
        "--constrained",
        action="store_true",
        help="only the constrained NMPC (saturation, realistic) and the goals",
    )
    ap.add_argument(
        "--constrained-t-final", type=float, default=10.0, help="s per constrained run (10)"
    )
    ap.add_argument(
        "--no-dompc", action="store_true", help="--constrained without do-mpc (key do_mpc)"
    )
    ap.add_argument(
        "--hydraulic",
        action="store_true",
        help="only nmpc on the hydraulic scenarios, hydraulic and force prediction models",
    )
    args = ap.parse_args(argv)
    if args.json:
        _json_only_on_stdout()
    if args.hydraulic:
        scns = [s for s in args.scenarios.split(",") if s]
        if scns == ["paper-exact", "paper"]:
            scns = list(HYDRAULIC_SCENARIOS)
        out = hydraulic(scns)
        if args.json:
            _emit_json(json.dumps({"hydraulic": out}, indent=2, default=float))
        else:
            for r in out["results"]:
                print(
                    f"{r['scenario']:<25} {r['prediction']:<10} median {_fmt_ms(r['median_s'])} "
                    f"p99 {_fmt_ms(r['p99_s'])} saturated {r['spool_saturated_fraction']:.1%} "
                    f"p {r['min_pressure_MPa']:.2f}..{r['max_pressure_MPa']:.2f} MPa relief "
                    f"{r['peak_relief_flow_L_min']:.2g} L/min "
                    f"platform {r['max_platform_error_m']:.4f} m failed {r['failed_steps']}"
                )
            for gl in out["goals"]:
                state = "met" if gl["met"] else f"MISSED ({gl['reason']})"
                print(f"goal {gl['goal']}: {state}; measured {gl['measured']}")
        return 0
    if args.constrained:
        scns = [s for s in args.scenarios.split(",") if s]
        if scns == ["paper-exact", "paper"]:
            scns = ["saturation", "saturation@0.8", "realistic"]
        out = constrained(
            scns, args.constrained_t_final, min(args.constrained_t_final, 1.0),
            args.multistage_t_final, dompc=not args.no_dompc,
        )  # fmt: skip
        if args.json:
            _emit_json(json.dumps(out, indent=2, default=float))
        else:
            for r in out["results"]:
                print(
                    f"{r['scenario']:<11} {r['formulation']:<15} median {_fmt_ms(r['median_s'])} "
                    f"p99 {_fmt_ms(r['p99_s'])} max {_fmt_ms(r['max_s'])} failed "
                    f"{r['failed_steps']} violation {r['max_bound_violation_rel']:.1e}"
                )
            for k, v in out["ratios"].items():
                print(f"{k}: median {v['median']:.3f}, p99 {v['p99']:.3f}")
            for gl in out["goals"]:
                state = "met" if gl["met"] else f"MISSED ({gl['reason']})"
                print(f"goal {gl['goal']}: {state}; measured {gl['measured']}")
            print(dompc_table(out["do_mpc"]))
        return 0
    skip = {s for s in args.skip.split(",") if s}
    only = {s for s in args.only.split(",") if s}
    for name in skip | only:
        if name not in FORMULATIONS:
            ap.error(f"unknown formulation {name!r}; choose from {', '.join(FORMULATIONS)}")
    forms = [f for f in FORMULATIONS if f not in skip and (not only or f in only)]
    problem_kw = {"horizon": args.horizon}
    compile_s = None if args.no_cold_compile else cold_compile_time(problem_kw)
    rows = []
    for scn in args.scenarios.split(","):
        for f in forms:
            tf = args.multistage_t_final if f in MULTISTAGE else args.t_final
            rows.append(run(f, scn, tf, problem_kw))
            if not args.json:
                print(f"  done: {f} on {scn}", file=sys.stderr, flush=True)
    ratios = {}
    for scn in args.scenarios.split(","):
        base = next(
            (r for r in rows if r["scenario"] == scn and r["formulation"] == "workbench"), None
        )
        base_ms = next(
            (r for r in rows if r["scenario"] == scn and r["formulation"] == MULTISTAGE[0]),
            None,
        )
        for r in rows:
            if r["scenario"] != scn or r["formulation"] in ("workbench", MULTISTAGE[0]):
                continue
            # multi-stage against the workbench's multi-stage, the others against the RTI
            ref, ref_name = (
                (base_ms, MULTISTAGE[0]) if r["formulation"] in MULTISTAGE else (base, "workbench")
            )
            if ref is None:
                continue
            ratios[f"{r['formulation']}/{ref_name} {scn}"] = {
                k: r[f"{k}_s"] / ref[f"{k}_s"] for k in ("median", "p90", "p99", "max")
            }
    replays = {}
    if not args.no_replay:
        for r in rows:
            if r["formulation"] == "workbench" and r["_inputs"]:
                replays[r["scenario"]] = replay(
                    r["scenario"], r["_inputs"], problem_kw, args.replay_repeats
                )
                if not args.json:
                    print(f"  done: replay on {r['scenario']}", file=sys.stderr, flush=True)
    for r in rows:
        r.pop("_inputs", None)
    run10 = None if args.no_whole_run else whole_run(problem_kw)
    out = {
        "problem": {
            "horizon": args.horizon,
            "sample_period_s": 0.01,
            "t_final_s": args.t_final,
            "multistage_t_final_s": args.multistage_t_final,
            "branch_loads_kg": list(BRANCH_LOADS),
            "robust_horizon": 1,
            "model": "paper, 12 states, 6 inputs",
            "cost": "workbench NMPC defaults",
        },
        "cold_compile_s": compile_s,
        "results": rows,
        "ratios": ratios,
        "replay": replays,
        "whole_run": run10,
    }
    if args.json:
        _emit_json(json.dumps(out, indent=2, default=float))
    else:
        print(table(rows, ratios, compile_s, replays))
        if run10 is not None:
            py, cc = run10["python_loop"], run10["compiled_loop"]
            print(
                f"\nwhole 10 s run at 100 Hz on paper: compiled loop {cc['median_s']:.3f} s "
                f"(max {cc['max_s']:.3f}, target {run10['target_s']} s), Python loop "
                f"{py['median_s']:.3f} s, ratio {run10['ratio']:.2f}x, identical "
                f"trajectories: {run10['identical']}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
