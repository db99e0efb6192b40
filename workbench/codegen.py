"""Compiled code for the integrators, cached on disk.

:func:`compiled_ode` turns an SX ODE ``dx/dt = f(t, x, p)`` into a CasADi Function with the
DAE signature the SUNDIALS integrators take. With a C compiler it code-generates the
right-hand side (``daeF``) and its exact Jacobian (``jacF``) into one C file, compiles it
once into ``<cache>/<name>_<hash>.so`` (keyed by the generated source, the CasADi version,
the compiler and its flags) and loads it with ``casadi.external``; the integrator's factory
picks the library's ``daeF`` and ``jacF`` by name, so both run as compiled C. Without a
compiler (or if compilation fails) it warns once and returns the uncompiled SX Function:
same results, slower.

The cache folder is ``$WORKBENCH_CACHE`` or ``~/.cache/workbench``. Set
``WORKBENCH_COMPILE=0`` to disable compilation.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

__all__ = ["compiled_ode", "compile_library", "cache_dir", "compiler", "FLAGS"]

FLAGS = ("-O1",)
"""gcc flags: -O1 runs as fast as -O2 on these functions and compiles about 4x faster."""

_warned: set[str] = set()


def cache_dir() -> Path:
    """Folder of the compiled libraries."""
    path = Path(os.environ.get("WORKBENCH_CACHE", "~/.cache/workbench")).expanduser()
    path.mkdir(parents=True, exist_ok=True)
    return path


def compiler() -> str | None:
    """The C compiler to use (``$CC``, gcc, cc or clang), or None."""
    for c in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if c and shutil.which(c):
            return c
    return None


def _warn(key: str, text: str) -> None:
    if key not in _warned:
        _warned.add(key)
        warnings.warn(text, RuntimeWarning, stacklevel=3)


def compile_library(src: str, name: str, flags=FLAGS, folder=None) -> Path | None:
    """Compile C source into a shared library in the cache; its path, or None.

    The library is ``<cache>/<name>_<hash>.so`` with the hash over the source, the CasADi
    version, the compiler and the flags, so an unchanged source is compiled once and then
    loaded from the cache. The file appears atomically (parallel workers never see a
    partial library). ``folder`` defaults to :func:`cache_dir`. Returns None, with one
    warning, when no compiler is found, compilation fails, or ``WORKBENCH_COMPILE=0``.
    """
    if os.environ.get("WORKBENCH_COMPILE", "1") == "0":
        return None
    cc = compiler()
    if cc is None:
        _warn(
            "nocc",
            "No C compiler found (install gcc or set $CC): running uncompiled CasADi "
            "functions instead, which is slower but gives the same results.",
        )
        return None
    key = hashlib.sha256("|".join([src, ca.__version__, cc, *flags]).encode()).hexdigest()[:20]
    try:
        folder = cache_dir() if folder is None else Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        so = folder / f"{name}_{key}.so"
        if so.exists():
            return so
        fd, c_file = tempfile.mkstemp(suffix=".c", dir=folder)
        os.close(fd)
    except OSError as err:
        _warn(
            "cachefail",
            f"the compile cache folder is not usable ({err}; set $WORKBENCH_CACHE): running "
            "uncompiled CasADi functions instead (slower, same results).",
        )
        return None
    tmp_so = c_file[:-2] + ".so"
    try:
        Path(c_file).write_text(src)
        subprocess.run(
            [cc, *flags, "-fPIC", "-shared", c_file, "-o", tmp_so, "-lm"],
            check=True,
            capture_output=True,
            text=True,
        )
        os.replace(tmp_so, so)  # atomic: parallel workers never see a partial file
    except (OSError, subprocess.CalledProcessError) as err:
        detail = getattr(err, "stderr", None) or str(err)
        _warn(
            "ccfail",
            f"C compilation failed ({detail[:300]}); running uncompiled CasADi functions "
            "instead (slower, same results).",
        )
        return None
    finally:
        for path in (c_file, tmp_so):
            if os.path.exists(path):
                os.remove(path)
    return so


def _functions(t, x, p, ode):
    e = ca.SX(0, 1)
    nx = x.numel()
    dae = ca.Function("dae", [t, x, e, p, e], [ode, e, e, e], ca.dyn_in(), ca.dyn_out())
    dae_f = ca.Function("daeF", [t, x, e, p, e], [ode, e], ca.dyn_in(), ["ode", "alg"])
    jac_f = ca.Function(
        "jacF",
        [t, x, e, p, e],
        [ca.jacobian(ode, x), ca.SX(0, nx), ca.SX(nx, 0), ca.SX(0, 0)],
        ca.dyn_in(),
        ["jac_ode_x", "jac_alg_x", "jac_ode_z", "jac_alg_z"],
    )
    return dae, dae_f, jac_f


def compiled_ode(t, x, p, ode, *, name: str = "ode", compile: bool = True):
    """A DAE Function for ``casadi.integrator`` from an SX ODE, compiled where possible.

    Parameters
    ----------
    t, x, p : casadi.SX
        Symbolic time, state and parameters.
    ode : casadi.SX
        The state derivative.
    name : str
        Prefix of the cached library.
    compile : bool
        False returns the SX Function without compiling.

    Returns
    -------
    casadi.Function
        ``(t, x, z, p, u) -> (ode, alg, quad, zero)``, compiled (External) or SX.
    """
    dae, dae_f, jac_f = _functions(t, x, p, ode)
    if not compile:
        return dae
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in (dae, dae_f, jac_f):
        gen.add(f)
    so = compile_library(gen.dump(), name)
    if so is None:
        return dae
    return ca.external("dae", str(so))
