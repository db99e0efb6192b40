"""Controllers by name, built with a scenario's nominal model.

Each controller lives in its own module and is imported when first asked for.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util

from ..params import ConfigurationError, PlatformParams
from .base import Controller

__all__ = ["CONTROLLERS", "PAPER_CONTROLLERS", "controller_class", "make_controller"]

_REGISTRY: dict[str, tuple[str, str]] = {
    "backstepping": ("backstepping", "Backstepping"),
    "nn-backstepping": ("nn_backstepping", "NNBackstepping"),
    "fuzzy-pid": ("fuzzy_pid", "FuzzyPID"),
    "nmpc": ("nmpc.nominal", "NMPC"),
    "nmpc-offset-free": ("nmpc.offset_free", "NMPCOffsetFree"),
    "nmpc-multistage": ("nmpc.multistage", "NMPCMultistage"),
}


def _available() -> tuple[str, ...]:
    names = []
    for name, (module, _) in _REGISTRY.items():
        if importlib.util.find_spec(f"{__package__}.{module}") is not None:
            names.append(name)
    return tuple(names)


CONTROLLERS: tuple[str, ...] = _available()
"""Names of the controllers this installation has."""

PAPER_CONTROLLERS: tuple[str, ...] = tuple(
    n for n in ("backstepping", "nn-backstepping", "fuzzy-pid", "nmpc") if n in CONTROLLERS
)
"""The paper's three controllers and the NMPC baseline: the default of the robustness sweep
(the robust NMPCs cost 10-60x the nominal NMPC's time a run and are asked for by name)."""


def controller_class(name: str) -> type:
    """The class of the controller called ``name``."""
    if name not in CONTROLLERS:
        raise ConfigurationError(
            f"unknown controller {name!r}; choose from {sorted(CONTROLLERS)}", "controller", name
        )
    module, cls = _REGISTRY[name]
    return getattr(importlib.import_module(f"{__package__}.{module}"), cls)


def make_controller(name: str, nominal: PlatformParams | None = None, **options) -> Controller:
    """Build the controller called ``name`` with nominal model ``nominal``.

    Extra keyword arguments are the controller's own configuration fields (its nominal
    plant variant is ``variant``, a :class:`~workbench.model.PlantVariant`).

    Raises
    ------
    ConfigurationError
        For an unknown controller, an unknown field, or an invalid value.
    """
    cls = controller_class(name)
    known = {f.name for f in dataclasses.fields(cls) if f.init}
    for key in options:
        if key not in known:
            raise ConfigurationError(
                f"{cls.__name__} has no field {key!r}; its fields are {sorted(known)}",
                key,
                options[key],
            )
    if nominal is not None:
        options["nominal"] = nominal
    variant = options.get("variant")
    if getattr(variant, "actuation", None) == "hydraulic":  # the force law + inner loop
        from .hydraulic_inner import HydraulicInnerLoop

        inner = cls(**{**options, "variant": variant.force_variant})
        return HydraulicInnerLoop(inner=inner, variant=variant)
    return cls(**options)
