"""Tunable parameters of the controllers: a name, a range and a scale.

Each controller class declares ``TUNABLES``, a tuple of :class:`Tunable`, next to its
configuration fields. A tuned set of gains is a mapping ``name -> value``
(``best_gains.json``); :func:`gain_options` validates its names against the controller's
``TUNABLES`` and fields and turns it into the controller's configuration options::

    >>> from workbench.controllers.tunable import gain_options, tunables
    >>> [t.name for t in tunables("backstepping")]
    ['c1', 'c2']
    >>> gain_options("backstepping", {"c1": 12.5})
    {'c1': 12.5}
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from ..params import ConfigurationError

__all__ = ["Tunable", "GainError", "tunables", "gain_options", "default_gains"]


class GainError(ConfigurationError):
    """A tuned gain that the controller does not have, or a value it cannot take
    (``field``: the gain's name)."""


@dataclass(frozen=True)
class Tunable:
    """One tunable parameter of a controller.

    Parameters
    ----------
    name : str
        The gain's name: a configuration field of the controller, or a derived parameter
        (then ``apply`` maps it to fields).
    low, high : float
        The search range (inclusive).
    log : bool
        Search on a log scale (for a gain that spans decades; needs ``low > 0``).
    integer : bool
        An integer parameter (a horizon length).
    description : str
        What it does, for tables and ``--help``.
    apply : callable, optional
        ``apply(value, controller) -> dict`` of configuration options for a derived
        parameter, given the controller built with the other gains (e.g. a factor on its
        resolved membership scales). None: the option ``{name: value}``.
    """

    name: str
    low: float
    high: float
    log: bool = False
    integer: bool = False
    description: str = ""
    apply: Callable | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"Tunable.name must be an identifier, got {self.name!r}")
        lo, hi = float(self.low), float(self.high)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"Tunable {self.name}: need finite low < high, got {lo}, {hi}")
        if self.log and lo <= 0:
            raise ValueError(f"Tunable {self.name}: a log scale needs low > 0, got {lo}")

    def value(self, v) -> float | int:
        """``v`` as this parameter's type (int or float); a clear error if not a number."""
        if isinstance(v, bool) or not isinstance(v, (int, float)) and not hasattr(v, "__float__"):
            raise GainError(f"gain {self.name!r} must be a number, got {v!r}", self.name)
        x = float(v)
        if not math.isfinite(x):
            raise GainError(f"gain {self.name!r} must be finite, got {v!r}", self.name)
        if self.integer:
            if x != round(x):
                raise GainError(f"gain {self.name!r} must be an integer, got {v!r}", self.name)
            return int(round(x))
        return x


def _controller_class(controller):
    from .registry import controller_class

    return controller_class(controller) if isinstance(controller, str) else controller


def tunables(controller) -> tuple[Tunable, ...]:
    """The ``TUNABLES`` of a controller (its name or class)."""
    return tuple(getattr(_controller_class(controller), "TUNABLES", ()))


def default_gains(controller, **options) -> dict:
    """The values of the controller's direct tunables at its defaults (and ``options``).

    Derived tunables (with ``apply``) have no field to read and are left out.
    """
    from .registry import make_controller

    cls = _controller_class(controller)
    obj = make_controller(cls.name, **options) if isinstance(controller, str) else cls(**options)
    out = {}
    for t in tunables(cls):
        if t.apply is None:
            v = getattr(obj, t.name)
            if isinstance(v, tuple) and len(set(v)) == 1:
                v = v[0]
            if isinstance(v, (int, float)):
                out[t.name] = t.value(v)
    return out


def gain_options(controller, gains: Mapping, **options) -> dict:
    """Configuration options of ``controller`` for the tuned ``gains``.

    Parameters
    ----------
    controller : str or type
        The controller's name (``"nn-backstepping"``) or class.
    gains : mapping of str to number
        Tuned values. Each name must be one of the controller's ``TUNABLES`` or one of
        its configuration fields (the latter passed through unchanged).
    **options
        The other configuration options (the scenario's nominal model and variant);
        a derived tunable is applied to the controller built with them.

    Returns
    -------
    dict
        Options for the controller's constructor (``make_controller(name, **opts)``):
        ``options`` updated with the gains.

    Raises
    ------
    GainError
        Naming the gain, if the controller has no such tunable or field, or a value is
        not a number.
    """
    cls = _controller_class(controller)
    if not isinstance(gains, Mapping):
        raise GainError(f"gains must be a mapping of name to value, got {gains!r}", "gains")
    declared = {t.name: t for t in tunables(cls)}
    fields = {f.name for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else set()
    direct, derived = {}, {}
    for name, value in gains.items():
        if name in declared:
            v = declared[name].value(value)
            (derived if declared[name].apply is not None else direct)[name] = v
        elif name in fields and name != "nominal":
            direct[name] = value
        else:
            others = sorted(fields - set(declared) - {"nominal"})
            raise GainError(
                f"{cls.name} has no gain {name!r}; its tunables are {sorted(declared)} "
                f"(other configuration fields: {others})",
                str(name),
            )
    out = {**options, **direct}
    for name, v in derived.items():  # each on the controller built with the previous ones
        extra = declared[name].apply(v, cls(**out))
        clash = set(extra) & set(direct)
        if clash:
            raise GainError(
                f"{cls.name}: gain {name!r} sets {sorted(clash)}, which are also given", name
            )
        out.update(extra)
    return out
