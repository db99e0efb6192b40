"""Units and descriptions of the plant's signals, as CF-style ``units`` and ``long_name``.

Units are UDUNITS strings as the CF conventions use them: angles in ``rad``, modal
deflections in ``m``, their rates per ``s``, joint torques in ``N m``, forces in ``N``,
chamber pressures in ``MPa`` and energies in ``kJ`` (the hydraulic boom's scaled states),
normalized spool positions and commands in ``1``.

>>> from workbench.model.units import quantity
>>> quantity("dtheta2")
('rad s-1', 'rate of the angle of beam 2')
>>> quantity("Q3")
('N', 'generalized force on modal coordinate 1 of beam 1')
"""

from __future__ import annotations

from .boom import coordinate_names
from .hydraulics import ENERGY_STATE_NAMES, HYDRAULIC_STATE_NAMES

__all__ = ["quantity", "signal_quantity"]

_HYDRAULIC = {
    "pA": ("MPa", "pressure of chamber A of cylinder {}"),
    "pB": ("MPa", "pressure of chamber B of cylinder {}"),
    "xv": ("1", "normalized spool position of valve {}"),
    "dxv": ("s-1", "rate of the normalized spool position of valve {}"),
}

_ENERGY = {
    "E_supply": "energy drawn from the supply",
    "E_tank": "energy returned to tank",
    "W_mech": "mechanical work on the boom",
    "E_valve": "energy throttled on the metering edges",
    "E_leak": "energy of the cross-piston leakage",
    "E_relief": "energy of the relief and anti-cavitation valves",
    "E_transport": "compressibility energy term",
}

_SIGNALS = {
    "F_cmd": ("N", "commanded cylinder forces"),
    "ghat": ("1", "network output ghat (per coordinate, in the units of g(x))"),
    "g_nominal": ("1", "g(x) of the nominal model (per coordinate)"),
    "Kp": ("1", "proportional gains of the fuzzy PID"),
    "Ki": ("1", "integral gains of the fuzzy PID"),
    "Kd": ("1", "derivative gains of the fuzzy PID"),
}


def _coordinate(name: str) -> tuple[str, str] | None:
    if name.startswith("theta") and name[5:].isdigit():
        return "rad", f"angle of beam {name[5:]}"
    if name.startswith("delta") and len(name) >= 7 and name[5:].isdigit():
        return "m", f"modal coordinate {name[6:]} of beam {name[5]}"
    return None


def quantity(name: str, coordinates=None) -> tuple[str, str]:
    """``(units, long_name)`` of a state or input of any plant variant.

    Parameters
    ----------
    name : str
        A name of ``FlexibleBoom.state_names`` or ``input_names`` (``theta1``,
        ``ddelta21``, ``pA1``, ``E_supply``, ``Q2``, ``F1``, ``u1``...).
    coordinates : sequence of str, optional
        The plant's generalized coordinates (which coordinate a modal force ``Qi`` acts
        on depends on the modes per beam); default: the paper's two modes per beam.

    Raises
    ------
    KeyError
        For a name that is no state or input of the plant.
    """
    found = _coordinate(name)
    if found is not None:
        return found
    if name.startswith("d") and (found := _coordinate(name[1:])) is not None:
        return f"{found[0]} s-1", f"rate of the {found[1]}"
    if name in HYDRAULIC_STATE_NAMES:
        for prefix in ("dxv", "xv", "pA", "pB"):
            if name.startswith(prefix):
                units, text = _HYDRAULIC[prefix]
                return units, text.format(name[len(prefix) :])
    if name in ENERGY_STATE_NAMES:
        return "kJ", _ENERGY[name]
    if name.startswith("Q") and name[1:].isdigit():
        i = int(name[1:])
        if i <= 2:
            return "N m", f"generalized force (torque) on theta{i}"
        names = tuple(coordinates) if coordinates is not None else coordinate_names(2)
        if i <= len(names) and (found := _coordinate(names[i - 1])) is not None:
            return "N", f"generalized force on {found[1]}"
        return "N", f"generalized force Q{i} on a modal coordinate"
    if name.startswith("F") and name[1:].isdigit():
        return "N", f"force of cylinder {name[1:]}"
    if name.startswith("u") and name[1:].isdigit():
        return "1", f"spool command of valve {name[1:]} (in [-1, 1])"
    raise KeyError(f"no units known for the plant signal {name!r}")


def signal_quantity(name: str) -> tuple[str, str]:
    """``(units, long_name)`` of a controller's recorded signal (its monitors).

    A signal not listed is dimensionless as far as the workbench knows: ``"1"``, and its
    long name says so.
    """
    return _SIGNALS.get(name, ("1", f"controller signal {name} (units not recorded)"))
