"""Tracking and vibration metrics of a closed-loop simulation."""

from __future__ import annotations

import numpy as np

from .result import SimResult

__all__ = ["tracking_metrics", "is_success", "SUCCESS_PLATFORM_ERROR_M"]

SUCCESS_PLATFORM_ERROR_M = 0.05
"""A run succeeds if it finishes with a max platform error below this (m)."""


def is_success(finished: bool, max_platform_error_m) -> bool:
    """Whether a run succeeded: it finished, and its platform error stayed below
    :data:`SUCCESS_PLATFORM_ERROR_M` (a missing error is no success)."""
    if not finished or max_platform_error_m is None:
        return False
    return bool(max_platform_error_m < SUCCESS_PLATFORM_ERROR_M)


AFTER_TRANSIENT_S = 2.0
"""Start (s) of the window of ``max_abs_error_theta2_after_2s_rad``."""


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def _max(a: np.ndarray) -> float:
    return float(np.max(np.abs(a))) if a.size else float("nan")


def tracking_metrics(result: SimResult, t_settle: float = 1.0) -> dict[str, float]:
    """Standard metrics of a closed-loop run.

    Parameters
    ----------
    result : SimResult
        A closed-loop result (with its reference).
    t_settle : float
        RMS errors are taken over ``t >= t_settle`` (default 1 s).

    Returns
    -------
    dict
        ``max_abs_error_theta1_rad``, ``max_abs_error_theta2_rad``,
        ``rms_error_theta2_rad`` (t >= t_settle), ``max_abs_error_theta2_after_2s_rad``
        (max ``|e_theta2|`` over t >= 2 s, the error left after the transient; nan for a
        run shorter than 2 s), ``max_platform_error_m`` (Euclidean),
        ``rms_platform_error_m`` (t >= t_settle), ``max_abs_delta_m`` per mode
        (``max_abs_delta11_m`` ...), ``peak_abs_Q1``, ``peak_abs_Q2``,
        ``final_abs_delta21_m``, ``t_reached_s``.
    """
    if result.reference is None:
        raise ValueError("tracking_metrics needs a closed-loop result with a reference")
    e = result.x[:, :2] - result.reference[:, :2]
    late = result.t >= t_settle
    ep = np.linalg.norm(result.platform - result.reference_platform, axis=1)
    m = {
        "max_abs_error_theta1_rad": _max(e[:, 0]),
        "max_abs_error_theta2_rad": _max(e[:, 1]),
        "rms_error_theta2_rad": _rms(e[late, 1]),
        "max_abs_error_theta2_after_2s_rad": _max(e[result.t >= AFTER_TRANSIENT_S, 1]),
        "max_platform_error_m": _max(ep),
        "rms_platform_error_m": _rms(ep[late]),
    }
    # the modal coordinates by name, for any number of modes per beam
    for i, n in enumerate(result.state_names):
        if n.startswith("delta"):
            m[f"max_abs_{n}_m"] = _max(result.x[:, i])
    if "delta21" in result.state_names:
        i21 = result.state_names.index("delta21")
        m["final_abs_delta21_m"] = float(abs(result.x[-1, i21])) if len(result.t) else np.nan
    # the first two inputs: joint torques Q1, Q2 (full actuation) or cylinder forces F1, F2
    m["peak_abs_Q1"] = _max(result.u[:, 0])
    m["peak_abs_Q2"] = _max(result.u[:, 1])
    m["t_reached_s"] = float(result.t_reached)
    return m
