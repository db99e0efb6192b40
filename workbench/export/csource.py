"""C sources of the exports: CasADi code generation and the package's templates."""

from __future__ import annotations

import os
import re
from importlib import resources
from pathlib import Path

import casadi as ca

__all__ = ["CASADI_OPTIONS", "template", "fill", "generate"]

CASADI_OPTIONS = {"with_header": True, "casadi_int": "long long int", "casadi_real": "double"}
"""Options of :class:`casadi.CodeGenerator` for every exported source."""


def template(name: str) -> str:
    """The text of the template ``templates/<name>`` (package data)."""
    return resources.files("workbench.export").joinpath("templates", name).read_text()


def fill(text: str, values: dict) -> str:
    """``text`` with every ``@KEY@`` replaced by ``values[KEY]`` (all must be given)."""
    for key, value in values.items():
        text = text.replace(f"@{key}@", str(value))
    left = re.findall(r"@[A-Z_]+@", text)
    if left:
        raise RuntimeError(f"template placeholders left unfilled: {sorted(set(left))}")
    return text


def generate(functions, folder: Path, base: str) -> None:
    """Generate ``<folder>/<base>.c`` and ``.h`` for CasADi ``functions``."""
    gen = ca.CodeGenerator(f"{base}.c", CASADI_OPTIONS)
    for f in functions:
        gen.add(f)
    gen.generate(str(Path(folder)) + os.sep)
