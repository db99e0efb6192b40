"""The on-disk cache of compiled C libraries, verified before every load.

:func:`load_library` compiles C source (CasADi-generated code plus a driver) once into
``<cache>/<name>_<hash>.so``, records the library's SHA-256 in a JSON sidecar
``<name>_<hash>.json`` and loads it; later calls with the same source check the file
against its record and load it from the cache. The folder is ``$WORKBENCH_CACHE`` or
``~/.cache/workbench``; ``WORKBENCH_COMPILE=0`` disables compiling (callers then run
uncompiled, same results).

Nothing unverified is loaded (loading a shared object runs its code, and a corrupt one can
crash the process): a library without a matching record, a truncated, edited or swapped
file, a file or folder that other users can write to, or a library that fails to load is
compiled again, once, with a warning naming the file; if that fails too the caller runs
uncompiled. Each compile runs in a locked private build folder; the folders of compiles
that were killed are removed by the next compile (:func:`stale_builds`), and
:func:`clear_cache` (``workbench cache --clear``) removes only the libraries and records
the workbench wrote. See docs/design/reliability.md.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import re
import shutil
import stat
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import casadi as ca

__all__ = [
    "compile_library",
    "compiled_functions",
    "load_library",
    "verify_library",
    "cache_dir",
    "cache_path",
    "compiler",
    "clear_cache",
    "stale_builds",
    "FLAGS",
    "RECORD_FORMAT",
]

FLAGS = ("-O1", "-fno-semantic-interposition")
"""Compiler flags (see docs/design/integrators.md): -O1, and calls inside the library bound
directly instead of through the PLT (CasADi's helpers such as ``casadi_sq`` are exported
functions; the same arithmetic, 1.2-1.8x faster)."""

RECORD_FORMAT = "workbench-library/1"
"""The ``format`` field of a library's JSON record."""

_warned: set[str] = set()
_private: Path | None = None


def cache_path() -> Path:
    """The cache folder's path (``$WORKBENCH_CACHE`` or ``~/.cache/workbench``), not created."""
    return Path(os.environ.get("WORKBENCH_CACHE", "~/.cache/workbench")).expanduser()


def cache_dir() -> Path:
    """Folder of the compiled libraries, created private (mode 0700) if missing.

    Raises
    ------
    OSError
        The folder cannot be created (a file in its place, a read-only file system).
    """
    path = cache_path()
    _make_private(path)
    return path


def _make_private(path: Path) -> None:
    if not path.is_dir():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.mkdir(mode=0o700, exist_ok=True)


def compiler() -> str | None:
    """The C compiler to use (``$CC``, gcc, cc or clang), or None."""
    for c in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if c and shutil.which(c):
            return c
    return None


def _warn(key: str, text: str) -> None:
    if key not in _warned:
        _warned.add(key)
        warnings.warn(text, RuntimeWarning, stacklevel=4)


def _unsafe_chain(path: Path) -> str | None:
    """Why ``path`` or one of its parents lets another user replace its files, or None.

    The folder itself must be this user's and writable by nobody else (not even with the
    sticky bit); its parents this user's or root's, writable by others only if sticky
    (``/tmp``). A symbolic link along the way must be this user's or root's (its own mode
    bits mean nothing); what it points to is checked by the caller on the resolved path.
    """
    uid = os.geteuid()
    for k, folder in enumerate([path, *path.parents]):
        try:
            st = os.lstat(folder)
        except OSError as err:
            return f"{folder} cannot be inspected ({err.strerror})"
        if stat.S_ISLNK(st.st_mode):
            if st.st_uid not in (uid, 0):
                return f"{folder} is a link owned by another user (uid {st.st_uid})"
            continue
        owner_ok = st.st_uid == uid if k == 0 else st.st_uid in (uid, 0)
        if not owner_ok:
            return f"{folder} is owned by another user (uid {st.st_uid})"
        if st.st_mode & 0o022 and (k == 0 or not st.st_mode & stat.S_ISVTX):
            return f"{folder} is writable by other users (mode {stat.filemode(st.st_mode)})"
    return None


def _unsafe_dir(path: Path) -> str | None:
    """Why a folder lets another user replace its files, or None.

    Both the path as named (a link in it could be swapped by whoever can write the
    link's folder) and the folder it resolves to, with all their parents, are checked
    (:func:`_unsafe_chain`): a ``$WORKBENCH_CACHE`` that is a link to a folder other
    users can write to is refused like that folder itself.
    """
    path = path.absolute()
    why = _unsafe_chain(path)
    if why is None:
        real = Path(os.path.realpath(path))
        if real != path:
            why = _unsafe_chain(real)
            if why is not None:
                why = f"it resolves to {real}, and {why}"
    return why


def _private_folder() -> Path:
    """A folder of this process only (0700, removed at exit): the fallback cache."""
    global _private
    if _private is None:
        _private = Path(tempfile.mkdtemp(prefix="workbench-cache-"))
        atexit.register(shutil.rmtree, _private, ignore_errors=True)
    return _private


def _record_path(so: Path) -> Path:
    return so.with_suffix(".json")


def verify_library(so: str | os.PathLike, key: str | None = None) -> str | None:
    """Why the cached library ``so`` must not be loaded, or None if it checks out.

    The file must be a regular file of this user that no other user can write to, and
    its size and SHA-256 must match its JSON record (and the record's ``key`` the
    expected one). Nothing is loaded or executed.
    """
    so = Path(so)
    try:
        st = os.lstat(so)
    except OSError as err:
        return f"cannot be read ({err.strerror})"
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file"
    if st.st_uid != os.geteuid():
        return f"is owned by another user (uid {st.st_uid})"
    if st.st_mode & 0o022:
        return f"is writable by other users (mode {stat.filemode(st.st_mode)})"
    try:
        rec = json.loads(
            _record_path(so).read_text(encoding="utf-8"), parse_constant=_refuse_constant
        )
    except FileNotFoundError:
        return "has no build record (a foreign or older file)"
    except (OSError, UnicodeDecodeError, ValueError) as err:
        return f"has an unreadable build record ({err})"
    if not isinstance(rec, dict) or rec.get("format") != RECORD_FORMAT:
        return "has a build record of another format"
    if rec.get("checksum") != _record_checksum(rec):
        return "has a build record that does not match its checksum (edited?)"
    key = so.stem.rsplit("_", 1)[-1] if key is None else key
    if rec.get("key") != key or rec.get("name") != so.name:
        return "has the build record of another library"
    if rec.get("size") != st.st_size:
        size = rec.get("size")
        return f"has {st.st_size} bytes where its record says {size!r} (truncated or replaced)"
    if rec.get("sha256") != _sha256(so):
        return "does not match the SHA-256 of its build record (changed since it was built)"
    return None


def _record_checksum(record: dict) -> str:
    body = {k: v for k, v in record.items() if k != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def _refuse_constant(name: str):
    raise ValueError(f"non-finite number {name} is not strict JSON")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _remove(*paths: Path) -> None:
    for p in paths:
        try:
            p.unlink()
        except OSError:
            pass


def _usable_folder(folder: Path | None) -> Path | None:
    """The folder to compile into: the cache if it is private, else a private temporary one."""
    try:
        folder = cache_dir() if folder is None else Path(folder)
        if folder.parent == cache_path():
            cache_dir()  # a subfolder of the cache (nmpc/): the cache itself private too
        _make_private(folder)
    except OSError as err:
        _warn(
            "cachefail",
            f"the compile cache folder {err.filename or folder} is not usable "
            f"({err.strerror or err}; set $WORKBENCH_CACHE): running uncompiled CasADi "
            "functions instead (slower, same results).",
        )
        return None
    why = _unsafe_dir(folder)
    if why is None:
        return folder
    _warn(
        f"unsafe:{folder}",
        f"not loading compiled libraries from {folder}: {why}. Compiling into a private "
        "temporary folder for this run instead (make the cache folder private, e.g. "
        f"chmod 700 {folder}).",
    )
    try:
        return _private_folder()
    except OSError:
        return None


def _key(src: str, cc: str, flags) -> str:
    return hashlib.sha256("|".join([src, ca.__version__, cc, *flags]).encode()).hexdigest()[:20]


def compile_library(
    src: str, name: str, flags=FLAGS, folder=None, announce: str | None = None
) -> Path | None:
    """Compile C source into a verified shared library in the cache; its path, or None.

    The library is ``<cache>/<name>_<hash>.so`` with the hash over the source, the CasADi
    version, the compiler and the flags, so an unchanged source is compiled once and then
    taken from the cache after :func:`verify_library` accepts it (a rejected file is
    compiled again, with one warning naming it). The record and then its library appear
    atomically, and the build is reproducible, so parallel workers never see a partial
    or mismatched pair. ``folder`` defaults to :func:`cache_dir`. Returns None, with one
    warning, when no compiler is found, compilation fails, or ``WORKBENCH_COMPILE=0``.
    ``announce`` is printed on stderr before the compiler runs (not for a cached library).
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
    key = _key(src, cc, flags)
    folder = _usable_folder(folder)
    if folder is None:
        return None
    so = folder / f"{name}_{key}.so"
    if os.path.lexists(so):
        why = verify_library(so, key)
        if why is None:
            return so
        _warn(f"bad:{so}", f"compiled library {so} {why}: compiling it again.")
        _remove(so, _record_path(so))
    lock = _same_library_lock(so)  # a parallel compile of this library: wait for it
    try:
        if lock is not None and os.path.lexists(so) and verify_library(so, key) is None:
            return so  # the other process built it while this one waited
        if announce:
            print(announce, file=sys.stderr, flush=True)
        else:
            _compile_notice(name, len(src))
        return _build(src, so, key, cc, flags)
    finally:
        if lock is not None:
            _release_same_library_lock(so, lock)


COMPILE_NOTICE_BYTES = 1_000_000
"""C source size from which a compile takes long enough (tens of seconds to minutes) that
:func:`compile_library` says so on an interactive standard error."""


def _compile_notice(name: str, size: int) -> None:
    """One line on standard error, when it is a terminal, before a long compile (a silent
    minute looks like a hang); pipes and logs stay clean."""
    if size < COMPILE_NOTICE_BYTES:
        return
    try:
        interactive = sys.stderr is not None and sys.stderr.isatty()
    except (AttributeError, ValueError):
        interactive = False
    if interactive:
        print(
            f"workbench: compiling {name} ({size / 1e6:.1f} MB of C); this can take a few "
            "minutes, once (the library is cached)",
            file=sys.stderr,
            flush=True,
        )


BUILD_PREFIX = ".build-"
"""Name prefix of the private folders libraries are compiled in (inside the cache)."""

STALE_BUILD_S = 600.0
"""Age in s after which an unlocked build folder is a leftover of a killed compile."""

_BUILD_LOCK = ".lock"
_BUILD_NAME = re.compile(re.escape(BUILD_PREFIX) + r"[A-Za-z0-9_]{8}")
_BUILD_FILE = re.compile(r"[A-Za-z0-9_.-]+\.(c|so)|record\.json|" + re.escape(_BUILD_LOCK))


SAME_LIBRARY_WAIT_S = 900.0
"""Longest wait in s for another process's compile of the same library (then this one
compiles it too: a duplicate build, never a wrong one)."""


def _same_library_lock(so: Path):
    """An exclusive lock on ``.<library>.lock`` beside ``so``, or None (no lock support).

    Processes that need the same library (parallel test workers, pool workers) compile it
    once: the first holds the lock while it compiles, the others wait and then load its
    result. The lock file is removed when the compile ends; a process still waiting on
    the removed file then finds the library and does not compile.
    """
    import fcntl

    try:
        fd = os.open(so.parent / f".{so.stem}.lock", os.O_RDWR | os.O_CREAT, 0o600)
    except OSError:
        return None
    deadline = time.monotonic() + SAME_LIBRARY_WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return fd
        except OSError:
            if time.monotonic() > deadline:
                os.close(fd)
                return None
            time.sleep(0.05)


def _release_same_library_lock(so: Path, fd: int) -> None:
    try:
        os.unlink(so.parent / f".{so.stem}.lock")  # while held: no one else holds it now
    except OSError:
        pass
    os.close(fd)


def _locked_build(work: Path):
    """An exclusive lock on the build folder ``work`` (held while compiling), or None."""
    import fcntl

    try:
        fd = os.open(work / _BUILD_LOCK, os.O_RDWR | os.O_CREAT, 0o600)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def stale_builds(folder, *, age_s: float = STALE_BUILD_S) -> list[Path]:
    """Build folders in ``folder`` left by compiles that were killed: safe to remove.

    A folder qualifies only if the workbench made it (``.build-`` and the 8 characters
    of :func:`tempfile.mkdtemp`, a real folder of this user holding only the files a
    build writes: ``<name>.c``, ``<name>.so``, ``record.json``, ``.lock``), it is older
    than ``age_s`` and no process holds its lock (a running compile holds it).
    """
    import fcntl

    folder = Path(folder)
    uid = os.geteuid()
    now = time.time()
    found = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    for e in entries:
        if not _BUILD_NAME.fullmatch(e.name):
            continue
        try:
            st = os.lstat(e.path)
            if not stat.S_ISDIR(st.st_mode) or st.st_uid != uid or now - st.st_mtime < age_s:
                continue
            inside = list(os.scandir(e.path))
        except OSError:
            continue
        if not all(
            _BUILD_FILE.fullmatch(f.name) and f.is_file(follow_symlinks=False) for f in inside
        ):
            continue
        lock = Path(e.path) / _BUILD_LOCK
        if lock.exists():
            try:
                fd = os.open(lock, os.O_RDWR)
            except OSError:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                continue  # a compile is running in it
            finally:
                os.close(fd)
        found.append(Path(e.path))
    return found


def _clean_stale_builds(folder: Path) -> None:
    for work in stale_builds(folder):
        shutil.rmtree(work, ignore_errors=True)


def _build(src: str, so: Path, key: str, cc: str, flags) -> Path | None:
    _clean_stale_builds(so.parent)
    try:
        work = Path(tempfile.mkdtemp(prefix=BUILD_PREFIX, dir=so.parent))
    except OSError as err:
        _warn(
            "cachefail",
            f"the compile cache folder {so.parent} is not usable ({err.strerror or err}; "
            "set $WORKBENCH_CACHE): running uncompiled CasADi functions instead (slower, "
            "same results).",
        )
        return None
    lock = _locked_build(work)  # released when this process ends, however it ends
    try:
        # fixed file names in a private folder: the same source gives the same bytes
        (work / f"{so.stem}.c").write_text(src)
        subprocess.run(
            [cc, *flags, "-fPIC", "-shared", f"{so.stem}.c", "-o", so.name, "-lm"],
            check=True,
            capture_output=True,
            text=True,
            cwd=work,
        )
        built = work / so.name
        os.chmod(built, 0o700)
        record = {
            "format": RECORD_FORMAT,
            "key": key,
            "name": so.name,
            "size": built.stat().st_size,
            "sha256": _sha256(built),
            "casadi": ca.__version__,
            "compiler": cc,
            "flags": list(flags),
        }
        record["checksum"] = _record_checksum(record)
        (work / "record.json").write_text(json.dumps(record, indent=1, sort_keys=True))
        # the record first, then the library, each atomically: a library in the cache
        # always has its record, so a parallel worker never sees one without the other
        # (the same source builds the same bytes, so two builders write the same pair)
        os.replace(work / "record.json", _record_path(so))
        os.replace(built, so)
    except (OSError, subprocess.CalledProcessError) as err:
        detail = getattr(err, "stderr", None) or str(err)
        _warn(
            "ccfail",
            f"C compilation failed ({detail[:300]}); running uncompiled CasADi functions "
            "instead (slower, same results).",
        )
        return None
    finally:
        shutil.rmtree(work, ignore_errors=True)
        if lock is not None:
            os.close(lock)
    return so


def load_library(
    src: str,
    name: str,
    load: Callable[[str], object],
    flags=FLAGS,
    folder=None,
    announce: str | None = None,
):
    """Compile (or take from the cache) and load a library: ``load(path)``, or None.

    ``load`` (``ctypes.CDLL``, ``casadi.external`` ...) only ever sees a library that
    :func:`verify_library` accepted. A library that fails to load is removed and compiled
    once more; if it fails again the result is None (the caller runs uncompiled), with one
    warning naming the file.
    """
    for attempt in (1, 2):
        so = compile_library(src, name, flags=flags, folder=folder, announce=announce)
        if so is None:
            return None
        try:
            return load(str(so))
        except Exception as err:  # ctypes raises OSError, casadi RuntimeError
            detail = " ".join(str(err).split())[:300]
            if attempt == 1:
                what = "compiling it again"
            else:
                what = "running uncompiled CasADi functions instead (slower, same results)"
            _warn(
                f"load{attempt}:{so}", f"compiled library {so} failed to load ({detail}): {what}."
            )
            _remove(so, _record_path(so))
    return None


def functions_source(functions, name: str, announce: str | None = None):
    """``(src, library_name, notice)``: the C source of CasADi ``functions`` in one
    library, its name in the cache (``name`` and a hash of the source) and the stderr
    notice for ``announce`` (what is compiled, with the source's size), or None.

    :func:`compiled_functions` and any caller that needs the same library (its C
    addresses, :mod:`workbench.estimators.cstep`) name it alike, so it is compiled once."""
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    src = gen.dump()
    tag = hashlib.sha256(src.encode()).hexdigest()[:8]
    if announce is not None:
        announce = f"workbench: compiling {announce} ({len(src) // 1000} kB of C, once; cached)"
    return src, f"{name}_{tag}", announce


def compiled_functions(functions, name: str, announce: str | None = None):
    """CasADi ``functions`` compiled to C in one library through the cache (the same
    functions, uncompiled, when no compiler is available: same results, slower).

    ``announce``: what is compiled, said on stderr (with the size of the C source) when
    the library is not in the cache yet and the compiler runs."""
    src, lib_name, notice = functions_source(functions, name, announce)
    lib = compile_library(src, lib_name, announce=notice)
    if lib is None:
        return list(functions)
    return [ca.external(f.name(), str(lib)) for f in functions]


def clear_cache(folder=None) -> tuple[list[Path], list[Path]]:
    """Remove what the workbench wrote into the cache folder, and nothing else.

    A library goes with its build record only if :func:`verify_library` accepts the pair
    (the bytes are those the record says the workbench built); a build record whose
    library is missing goes alone; a leftover build folder goes if :func:`stale_builds`
    says so (unlocked, a minute old). Everything else (files the workbench did not
    write, libraries changed since they were built, links, folders) is kept.
    Subfolders are walked, links are not followed.

    Parameters
    ----------
    folder : path, optional
        Default :func:`cache_path`.

    Returns
    -------
    (removed, kept) : lists of Path

    Raises
    ------
    OSError
        Naming the file that cannot be removed (a read-only file system).
    """
    folder = cache_path() if folder is None else Path(folder)
    removed: list[Path] = []
    for root, _, files in os.walk(folder):
        here = Path(root)
        removed += stale_builds(here, age_s=60.0)  # not one just made
        for name in sorted(files):
            if not name.endswith(".json"):
                continue
            rec_path = here / name
            try:
                rec = json.loads(rec_path.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, ValueError):
                continue
            if not (
                isinstance(rec, dict)
                and rec.get("format") == RECORD_FORMAT
                and rec.get("checksum") == _record_checksum(rec)
                and rec.get("name") == Path(name).with_suffix(".so").name
            ):
                continue
            so = rec_path.with_suffix(".so")
            if not os.path.lexists(so):
                removed.append(rec_path)
            elif verify_library(so, rec.get("key")) is None:
                removed += [so, rec_path]
    for p in removed:
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                os.unlink(p)
        except FileNotFoundError:
            pass
        except OSError as err:
            raise OSError(
                err.errno, f"cannot clear the compile cache ({err.strerror})", str(p)
            ) from None
    kept = [Path(root) / name for root, _, files in os.walk(folder) for name in files]
    return removed, sorted(kept)
