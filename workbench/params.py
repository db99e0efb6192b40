"""Physical parameters of the folding-boom aerial work platform (paper, Table 1).

:class:`PlatformParams` is frozen and validated on construction. It converts to and
from the numeric parameter vector that every CasADi function of the model takes as its
symbolic input ``p``, so one compiled function serves any parameter set (a mismatched
nominal model, a Monte Carlo sample, ...).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

__all__ = ["PlatformParams", "PARAM_NAMES", "ConfigurationError"]


class ConfigurationError(ValueError):
    """A configuration field has an invalid value.

    Raised by every validated configuration of the workbench (parameters, plant
    variants, controllers, solver options, scenarios), so that a caller (the CLI) can
    report bad input in one line while a bug keeps its traceback.

    Parameters
    ----------
    message : str
        The full message, naming the owner and the field, e.g.
        ``"PlatformParams.beam1_mass must be finite and > 0, got -1.0"``.
    field : str
        Name of the faulty field (``"beam1_mass"``).
    value : object, optional
        The value given.

    Examples
    --------
    >>> try:
    ...     PlatformParams(load_mass=-1.0)
    ... except ConfigurationError as err:
    ...     print(err.field, err.value)
    load_mass -1.0
    """

    def __init__(self, message: str, field: str, value: object = None) -> None:
        super().__init__(message)
        self.field = field
        self.value = value

    def __reduce__(self):
        # keep field and value across processes (a study's worker pool)
        return (type(self), (str(self), self.field, self.value))


@dataclass(frozen=True)
class PlatformParams:
    """Physical parameters of the two-beam flexible boom.

    Defaults are Table 1 of the paper. Every field must be finite and strictly
    positive, except ``load_mass`` which may be zero.

    Parameters
    ----------
    beam1_length : float
        Length d1 of beam 1 in m (Table 1: 7.5).
    beam2_length : float
        Length d2 of beam 2 in m (Table 1: 8.5).
    beam1_mass : float
        Mass m1 of beam 1 in kg (Table 1: 650).
    beam2_mass : float
        Mass m2 of beam 2 in kg (Table 1: 550).
    load_mass : float
        Mass m of the load (work basket plus people and tools) at the tip of beam 2,
        in kg. **Table 1 leaves it blank.** The default 200 kg is an assumption:
        rated platform loads of folding-boom machines are 200-250 kg in
        manufacturers' data (227, 230, 250 kg), so 200 kg is a conservative
        rated load. Studies sweep 0-300 kg.
    beam1_EI : float
        Bending stiffness EI1 of beam 1 in N m^2 (Table 1: 6e8).
    beam2_EI : float
        Bending stiffness EI2 of beam 2 in N m^2 (Table 1: 5e8).
    gravity : float
        Gravitational acceleration g in m/s^2 (9.81).

    Examples
    --------
    >>> p = PlatformParams()
    >>> p.load_mass
    200.0
    >>> PlatformParams.from_vector(p.to_vector()) == p
    True
    >>> PlatformParams(beam1_mass=-1.0)
    Traceback (most recent call last):
    ...
    workbench.params.ConfigurationError: PlatformParams.beam1_mass must be finite and > 0, got -1.0
    """

    beam1_length: float = 7.5
    beam2_length: float = 8.5
    beam1_mass: float = 650.0
    beam2_mass: float = 550.0
    load_mass: float = 200.0
    beam1_EI: float = 6.0e8
    beam2_EI: float = 5.0e8
    gravity: float = 9.81

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(
                value, (int, float, np.floating, np.integer)
            ):
                raise ConfigurationError(
                    f"PlatformParams.{f.name} must be a real number, got {value!r}", f.name, value
                )
            value = float(value)
            if f.name == "load_mass":
                if not (math.isfinite(value) and value >= 0.0):
                    raise ConfigurationError(
                        f"PlatformParams.{f.name} must be finite and >= 0, got {value!r}",
                        f.name,
                        value,
                    )
            elif not (math.isfinite(value) and value > 0.0):
                raise ConfigurationError(
                    f"PlatformParams.{f.name} must be finite and > 0, got {value!r}", f.name, value
                )
            object.__setattr__(self, f.name, value)

    # ------------------------------------------------------------------ vector form
    def to_vector(self) -> np.ndarray:
        """Return the parameters as a float array in the order of :data:`PARAM_NAMES`."""
        return np.array([getattr(self, n) for n in PARAM_NAMES], dtype=float)

    @classmethod
    def from_vector(cls, vector: Sequence[float] | np.ndarray) -> PlatformParams:
        """Build parameters from a vector in the order of :data:`PARAM_NAMES`.

        Raises
        ------
        ConfigurationError
            If the vector does not have one entry per field (``field="vector"``), or a
            value is invalid.
        """
        arr = np.asarray(vector, dtype=float).ravel()
        if arr.shape != (len(PARAM_NAMES),):
            raise ConfigurationError(
                f"parameter vector must have {len(PARAM_NAMES)} entries "
                f"({', '.join(PARAM_NAMES)}), got shape {np.shape(vector)}",
                "vector",
                vector,
            )
        return cls(**{n: float(v) for n, v in zip(PARAM_NAMES, arr, strict=True)})

    def replace(self, **changes: float) -> PlatformParams:
        """Return a copy with some fields changed (validated again)."""
        unknown = set(changes) - set(PARAM_NAMES)
        if unknown:
            raise TypeError(f"unknown PlatformParams field(s): {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        """Return the parameters as a plain ``{name: value}`` dict."""
        return {n: getattr(self, n) for n in PARAM_NAMES}


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in fields(PlatformParams))
"""Order of the entries of the numeric parameter vector."""
