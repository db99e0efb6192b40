"""Cylinder stroke limits of the NMPC as joint-angle bounds (``NMPC(stroke_limits=...)``).

On the rigid geometry (modes at zero) a cylinder's pin-to-pin length is a function of
the joint angles; where it depends on one absolute angle only (the cylinder from the
turret to section 1: ``L1(theta1)``) it is monotonic on the branch between its two
extrema (the pins and the pivot aligned), and a stroke interval ``[s_lo, s_hi]`` is
exactly the angle interval ``[theta(s_lo), theta(s_hi)]`` on that branch, found by
bisection (``scipy.optimize.brentq``) on the plant's own CasADi length function. The
interval is intersected with ``angle_limits``, so the constrained kernel's soft angle
rows carry it (and its export, as angle bounds). The branch is the one holding the
controller's design pose (:func:`~workbench.controllers.base.design_pose`); a stroke
outside the branch's lengths is refused.

A cylinder between two sections (the knuckle cylinder, base on section ``i - 1``, rod on
section ``i``) has a length of the relative angle ``theta_i - theta_{i-1}``: the angles
are absolute, the kernel's rows bound single states, so such a stroke is not a bound the
rows can carry; a finite limit on it is refused by name (``(-inf, inf)`` leaves it
free). :func:`angle_interval` still maps it (to the relative angle's interval).

The pins also move with the modal deflections, which the mapping leaves out; the
measured departure is in docs/design/nmpc_constraints.md.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ...params import ConfigurationError

__all__ = [
    "rigid_lengths",
    "cylinder_joints",
    "reachable_branch",
    "angle_interval",
    "apply_stroke_limits",
    "require_kernel",
]

_GRID = 2001
"""Grid points over one turn of the angle for the extrema of the length."""


def rigid_lengths(plant, p) -> ca.Function:
    """``L(theta) -> [L_1..L_n]`` (m): the plant's cylinder lengths with the modes at zero.

    Parameters
    ----------
    plant : FlexibleBoom
        A plant with cylinders (``plant.cylinder_lengths`` not None).
    p : array_like
        The parameter vector of the length function.
    """
    nj, nx = plant.n_joints, plant.n_states
    th = ca.SX.sym("theta", nj)
    x = ca.vertcat(th, ca.SX.zeros(nx - nj))
    return ca.Function("rigid_lengths", [th], [plant.cylinder_lengths(x, ca.DM(p))])


def cylinder_joints(plant, p) -> tuple[tuple[int, ...], ...]:
    """For each cylinder, the joints its rigid length depends on.

    From the length's gradient at five seeded random poses (a structural dependence that
    cancels, as a section root's angle in the distance of two pins outboard of it, is
    not one).
    """
    nj = plant.n_joints
    th = ca.SX.sym("theta", nj)
    L = rigid_lengths(plant, p)(th)
    grad = ca.Function("grad", [th], [ca.jacobian(L, th)])
    rng = np.random.default_rng(0)
    J = np.max([np.abs(np.asarray(grad(rng.uniform(-3, 3, nj)))) for _ in range(5)], axis=0)
    return tuple(
        tuple(j for j in range(nj) if J[c, j] > 1e-9 * max(1.0, J[c].max()))
        for c in range(L.shape[0])
    )


def _length_of(plant, p, cyl: int, pose):
    """``phi -> L_cyl`` along the cylinder's angle ``phi`` (the last joint it depends on;
    with two joints the relative angle of the two), the other angles at ``pose``."""
    fn = rigid_lengths(plant, p)
    joints = cylinder_joints(plant, p)[cyl]
    pose = np.asarray(pose, dtype=float)
    j = joints[-1]
    relative = len(joints) > 1
    phi0 = pose[j] - (pose[joints[-2]] if relative else 0.0)

    def length(phi: float) -> float:
        th = pose.copy()
        th[j] = phi + (pose[joints[-2]] if relative else 0.0)
        return float(fn(th)[cyl])

    return length, phi0, joints


def reachable_branch(length, phi0: float) -> tuple[float, float]:
    """The angle interval around ``phi0`` on which ``length`` is monotonic (between the
    extrema of the length next to ``phi0``, within one turn), to the solver's precision."""
    from scipy.optimize import minimize_scalar

    grid = phi0 + np.linspace(-math.pi, math.pi, _GRID)
    values = np.array([length(v) for v in grid])
    slope = np.sign(np.diff(values))
    i0 = _GRID // 2  # phi0 is grid[i0]; slope[i] is the cell from grid[i] to grid[i + 1]
    sign = slope[i0]
    lo_i = i0
    while lo_i > 0 and slope[lo_i - 1] == sign:
        lo_i -= 1
    hi_i = i0 + 1  # the branch is grid[lo_i] .. grid[hi_i]
    while hi_i < len(slope) and slope[hi_i] == sign:
        hi_i += 1

    def extremum(i: int, lower: bool) -> float:
        # the extremum lies in the two cells around grid[i]: a minimum of sign * L at
        # the branch's lower end, a maximum at its upper end
        a, b = grid[i - 1], grid[i + 1]
        res = minimize_scalar(
            (lambda v: sign * length(v)) if lower else (lambda v: -sign * length(v)),
            bounds=(a, b),
            method="bounded",
            options={"xatol": 1e-12},
        )
        return float(res.x)

    a = extremum(lo_i, True) if lo_i > 0 else float(grid[0])
    b = extremum(hi_i, False) if hi_i < _GRID - 1 else float(grid[-1])
    return a, b


def angle_interval(plant, p, cyl: int, stroke, pose) -> tuple[tuple[int, ...], float, float]:
    """The angle interval of cylinder ``cyl``'s stroke interval on the rigid geometry.

    Parameters
    ----------
    plant : FlexibleBoom
    p : array_like
        The parameter vector.
    cyl : int
        The cylinder (0-based).
    stroke : (float, float)
        ``(lower, upper)`` pin-to-pin length (m); ``-inf``/``inf``: that side free.
    pose : sequence of float
        The joint angles whose branch is used (and the other joints' angles).

    Returns
    -------
    joints : tuple of int
        The joints the length depends on: one (an absolute angle) or two
        (``theta_j - theta_i``, the interval is the relative angle's).
    lower, upper : float
        The angle interval (rad); a free side of the stroke gives an infinite side.

    Raises
    ------
    ConfigurationError
        ``stroke_limits`` outside the lengths reachable on the branch (naming the value).
    """
    from scipy.optimize import brentq

    length, phi0, joints = _length_of(plant, p, cyl, pose)
    a, b = reachable_branch(length, phi0)
    La, Lb = length(a), length(b)
    rising = Lb > La
    Lmin, Lmax = min(La, Lb), max(La, Lb)
    out = []
    for s in stroke:
        if not math.isfinite(s):
            out.append(None)
            continue
        if not Lmin <= s <= Lmax:
            raise ConfigurationError(
                f"NMPC.stroke_limits[{cyl}]: {s!r} m is outside the lengths cylinder "
                f"{cyl + 1} reaches on its working branch, [{Lmin:.6g}, {Lmax:.6g}] m",
                "stroke_limits",
                tuple(stroke),
            )
        out.append(brentq(lambda v, s=s: length(v) - s, a, b, xtol=1e-15, rtol=1e-15))
    lo_s, hi_s = out
    inf = math.inf
    if rising:
        return joints, (-inf if lo_s is None else lo_s), (inf if hi_s is None else hi_s)
    return joints, (-inf if hi_s is None else hi_s), (inf if lo_s is None else lo_s)


def _pairs(own: str, value, n: int):
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is not None and arr.shape == (2,) and n == 1:
        arr = arr[None, :]
    bad = arr is None or arr.shape != (n, 2) or np.any(np.isnan(arr))
    if not bad and not np.all(arr[:, 0] < arr[:, 1]):
        bad = True
    if bad:
        raise ConfigurationError(
            f"{own}.stroke_limits must be {n} pairs (lower, upper) in m, one per cylinder, "
            f"with lower < upper, got {value!r}",
            "stroke_limits",
            value,
        )
    return tuple((float(a), float(b)) for a, b in arr)


def apply_stroke_limits(ctrl, plant) -> None:
    """Check ``ctrl.stroke_limits`` and intersect their angle intervals with
    ``ctrl.angle_limits`` (already normalized by :func:`.constraints.validate_options`).

    Raises
    ------
    ConfigurationError
        Naming ``stroke_limits`` and the value: a plant without cylinders, not one pair
        per cylinder, a stroke outside the reachable lengths, a finite limit on a
        cylinder between two sections, an empty intersection, or ``mode="ipopt"``.
    """
    value = ctrl.stroke_limits
    if value is None:
        return
    own = type(ctrl).__name__
    if getattr(plant, "cylinder_lengths", None) is None:
        raise ConfigurationError(
            f"{own}.stroke_limits: the plant has no cylinders (actuation "
            f"{plant.actuation!r}), got {value!r}",
            "stroke_limits",
            value,
        )
    if ctrl.mode == "ipopt":
        raise ConfigurationError(
            f"{own}.stroke_limits needs mode 'rti' or 'sqp' (the constrained kernel), not 'ipopt'",
            "stroke_limits",
            value,
        )
    from ..base import design_pose

    p = ctrl.nominal.to_vector()
    joints = cylinder_joints(plant, p)
    pairs = _pairs(own, value, len(joints))
    nj = plant.n_joints
    lim = ctrl.angle_limits
    lim = [list(v) for v in lim] if lim is not None else [[-math.inf, math.inf]] * nj
    lim = [list(v) for v in lim]
    pose = design_pose(nj)
    for c, (s_lo, s_hi) in enumerate(pairs):
        if not (math.isfinite(s_lo) or math.isfinite(s_hi)):
            continue
        if len(joints[c]) != 1:
            names = " - ".join(f"theta{j + 1}" for j in reversed(joints[c]))
            raise ConfigurationError(
                f"{own}.stroke_limits[{c}] = {(s_lo, s_hi)!r}: cylinder {c + 1}'s length is a "
                f"function of {names} (absolute angles), which the kernel's angle rows do not "
                "bound; only a cylinder on one joint can be limited ((-inf, inf) leaves it free)",
                "stroke_limits",
                value,
            )
        _, a, b = angle_interval(plant, p, c, (s_lo, s_hi), pose)
        j = joints[c][0]
        lim[j] = [max(lim[j][0], a), min(lim[j][1], b)]
        if not lim[j][0] < lim[j][1]:
            raise ConfigurationError(
                f"{own}.stroke_limits[{c}] = {(s_lo, s_hi)!r}: its angle interval "
                f"[{a:.6g}, {b:.6g}] rad does not meet angle_limits of joint {j + 1}",
                "stroke_limits",
                value,
            )
    object.__setattr__(ctrl, "stroke_limits", pairs)
    object.__setattr__(ctrl, "angle_limits", tuple((float(a), float(b)) for a, b in lim))


def require_kernel(ctrl) -> None:
    """Raise if an NMPC with stroke limits would run without the constrained kernel."""
    if ctrl.stroke_limits is not None:
        raise ConfigurationError(
            f"{type(ctrl).__name__}.stroke_limits: imposed only by the constrained kernel "
            "(as soft angle bounds; qp_solver 'auto' or 'kernel', compile=True, kernel=True, "
            "the exponential scheme, a C compiler and the DAQP sources)",
            "stroke_limits",
            ctrl.stroke_limits,
        )
