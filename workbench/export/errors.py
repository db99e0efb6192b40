"""The error of bad export input: a ``ValueError`` that names the faulty field."""

from __future__ import annotations

__all__ = ["configuration_error"]


def configuration_error(message: str, field: str, value=None) -> ValueError:
    """A ``ValueError`` for bad input to an export, carrying ``.field`` and ``.value``.

    Parameters
    ----------
    message : str
        The full message, naming the field and the value.
    field : str
        Name of the faulty argument or configuration field (``"period"``).
    value : object, optional
        The value given.
    """
    err = ValueError(message)
    err.field, err.value = field, value
    return err
