"""The error of bad export input: a ``ValueError`` that names the faulty field."""

from __future__ import annotations

from ..params import ConfigurationError

__all__ = ["configuration_error"]


def configuration_error(message: str, field: str, value=None) -> ConfigurationError:
    """A :class:`~workbench.params.ConfigurationError` for bad export input.

    Parameters
    ----------
    message : str
        The full message, naming the field and the value.
    field : str
        Name of the faulty argument or configuration field (``"period"``).
    value : object, optional
        The value given.
    """
    return ConfigurationError(message, field, value)
