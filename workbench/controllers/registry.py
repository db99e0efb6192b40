"""Controllers by name, built with a scenario's nominal model.

Each built-in controller lives in its own module and is imported when first asked for.
A user's controller joins them two ways: :func:`register_controller` (a name for a
factory, in this process), or a name ``"module:attribute"`` that is imported on first use
in every process that asks for it (a study's pool or Dask workers too). The attribute is
a :class:`~workbench.controllers.base.Controller` subclass, a factory
``f(nominal=..., **options) -> Controller``, or a built controller. Use
:func:`is_controller` to test a name.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util

from ..params import ConfigurationError, PlatformParams
from .base import Controller

__all__ = [
    "CONTROLLERS",
    "PAPER_CONTROLLERS",
    "controller_class",
    "make_controller",
    "register_controller",
    "is_controller",
    "controller_source",
    "controller_arg",
]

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


_USER: dict = {}


def register_controller(name: str, factory) -> None:
    """Register a user's controller under ``name`` (in this process).

    ``factory`` is a :class:`Controller` subclass, a callable
    ``factory(nominal=..., **options) -> Controller`` (``nominal`` is passed only if it
    accepts it), or a built :class:`Controller`. For a study's pool or Dask workers, which
    are fresh processes, name it ``"module:attribute"`` instead (or register it when that
    module is imported).

    Raises
    ------
    ConfigurationError
        A name that is empty, contains ``":"``, or is a built-in controller's; a factory
        that is not callable.
    """
    if not isinstance(name, str) or not name.strip() or ":" in name or name in _REGISTRY:
        raise ConfigurationError(
            f"register_controller: the name must be a new non-empty name without ':' (the "
            f"built-ins are {sorted(_REGISTRY)}), got {name!r}",
            "name",
            name,
        )
    if not (callable(factory) or isinstance(factory, Controller)):
        raise ConfigurationError(
            f"register_controller: the factory must be callable or a Controller, got {factory!r}",
            "factory",
            factory,
        )
    _USER[name] = factory


def _resolve(name: str):
    """The factory of a registered or ``module:attribute`` name, or None."""
    if name in _USER:
        return _USER[name]
    if not isinstance(name, str) or name.count(":") != 1:
        return None
    module, attr = name.split(":")
    if not module or not attr:
        return None
    try:
        obj = importlib.import_module(module)
    except ImportError as err:
        raise ConfigurationError(
            f"controller {name!r}: cannot import {module!r} ({err})", "controller", name
        ) from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigurationError(
                f"controller {name!r}: {module!r} has no attribute {attr!r}", "controller", name
            )
        obj = getattr(obj, part)
    if not (callable(obj) or isinstance(obj, Controller)):
        raise ConfigurationError(
            f"controller {name!r}: {attr!r} is neither a Controller nor a factory",
            "controller",
            name,
        )
    return obj


def is_controller(name) -> bool:
    """True for a built-in, a registered or an importable ``module:attribute`` name."""
    if not isinstance(name, str):
        return False
    if name in CONTROLLERS or name in _USER:
        return True
    try:
        return _resolve(name) is not None
    except ConfigurationError:
        return False


def controller_source(name: str) -> str | None:
    """The source file of a user's controller (None for a built-in): a study's case key
    hashes it, so an edited controller is run again on resume."""
    if name in CONTROLLERS:
        return None
    import inspect

    obj = _resolve(name)
    target = type(obj) if isinstance(obj, Controller) else obj
    try:
        return inspect.getsourcefile(target)
    except TypeError:
        return None


def controller_class(name: str):
    """The class of the controller called ``name`` (a user's factory for a user's name)."""
    if name in CONTROLLERS:
        module, cls = _REGISTRY[name]
        return getattr(importlib.import_module(f"{__package__}.{module}"), cls)
    factory = _resolve(name) if isinstance(name, str) else None
    if factory is None:
        raise ConfigurationError(
            f"unknown controller {name!r}; choose from {sorted(CONTROLLERS)}, a registered "
            "name (register_controller) or 'module:attribute'",
            "controller",
            name,
        )
    return factory


def _make_user(name: str, factory, nominal, options: dict) -> Controller:
    import inspect

    if isinstance(factory, Controller):
        if options:
            raise ConfigurationError(
                f"controller {name!r} is a built controller: it takes no options, got "
                f"{sorted(options)}",
                sorted(options)[0],
                options,
            )
        return factory
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        params = {}
    takes_all = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    if nominal is not None and (takes_all or "nominal" in params):
        options = {**options, "nominal": nominal}
    built = factory(**options)
    if not isinstance(built, Controller):
        raise ConfigurationError(
            f"controller {name!r}: its factory returned {type(built).__name__}, not a "
            "workbench Controller (see workbench.controllers.adapters)",
            "controller",
            name,
        )
    return built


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
    if name not in CONTROLLERS:
        return _make_user(name, cls, nominal, dict(options))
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
    hydraulic = getattr(variant, "actuation", None) == "hydraulic"
    if hydraulic and options.get("prediction") != "hydraulic":  # the force law + inner loop
        from .hydraulic_inner import HydraulicInnerLoop

        inner = cls(**{**options, "variant": variant.force_variant})
        return HydraulicInnerLoop(inner=inner, variant=variant)
    return cls(**options)


def controller_arg(value: str) -> str:
    """The command line's ``--controller`` type: a built-in name or ``module:attribute``
    (an ``argparse.ArgumentTypeError`` saying why not)."""
    import argparse

    if is_controller(value):
        return value
    hint = ""
    if isinstance(value, str) and ":" in value:
        try:
            controller_class(value)
        except ValueError as err:
            hint = f" ({err})"
    raise argparse.ArgumentTypeError(
        f"{value!r} is neither one of {', '.join(sorted(CONTROLLERS))} nor an importable "
        f"'module:attribute'{hint}"
    )
