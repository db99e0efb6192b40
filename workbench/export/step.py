"""What an exported controller step consists of: its CasADi functions and C driver."""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca

__all__ = ["StepFunctions", "preview_layout"]


@dataclass
class StepFunctions:
    """The CasADi functions of one exported controller and their description.

    Attributes
    ----------
    step : casadi.Function
        ``(measurement, reference, state) -> (output, next_state)``: the step's signature
        (and, for a continuous law, the step itself).
    initial : casadi.Function
        ``(measurement) -> state``, generated as ``wb_<name>_initial``.
    reference_layout : str
        What the reference vector holds (for the header).
    kind : str
        One sentence on what the step does (for the header).
    reference_offsets : tuple of float
        Times after the sample instant at which the reference vector samples the
        reference (18 values each): ``(0,)`` for a law, a preview for the NMPC.
    extra_work : dict
        Extra ``double`` arrays of the work struct (name -> size), for a C driver.
    source : str
        The template of ``wb_<name>.c`` (package data).
    functions : dict
        The functions to generate, as ``wb_<name>_<key>``.
    substitutions : dict
        Extra ``@KEY@`` values of the templates.
    files : dict
        Extra files of the export (name -> text), written beside the sources and recorded
        in the manifest (the constrained NMPC's DAQP sources).
    manifest : dict
        Extra entries of the manifest.
    """

    step: ca.Function
    initial: ca.Function
    reference_layout: str
    kind: str
    reference_offsets: tuple = (0.0,)
    extra_work: dict = field(default_factory=dict)
    source: str = "controller.c.in"
    functions: dict = field(default_factory=dict)
    substitutions: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)
    manifest: dict = field(default_factory=dict)


def preview_layout(plant, nr: int, horizon: int, period: float) -> str:
    """What an NMPC's reference vector holds (for the header): the preview of ``x_d`` and
    its first two derivatives at the half samples of the horizon, in ``plant``'s
    coordinates."""
    names = (
        "[theta1, theta2, delta11, delta12, delta21, delta22]"
        if nr == 6
        else "[" + ", ".join(plant.coordinate_names) + "]"
    )
    n_prev = 2 * horizon + 1
    return (
        f"the reference preview: x_d ({nr}), dx_d/dt ({nr}), d2x_d/dt2 ({nr}) at t + j "
        f"Ts/2 for j = 0..{2 * horizon} ({n_prev} x {3 * nr} values, Ts = {period!r} s), "
        f"coordinates {names}"
    )
