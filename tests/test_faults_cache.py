"""Fault injection on the compile cache's folder: a ``$WORKBENCH_CACHE`` that is a link
to a folder others can write to, build folders left by a killed compile, and
``workbench cache --clear`` next to files the workbench did not write.

The suite runs as root (owner checks pass), so the faults are in the mode bits.
"""

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

from workbench.cli import main
from workbench.integrators import cache

SRC = "int wb_fault_cache(void) { return 7; }\n"

pytestmark = pytest.mark.skipif(cache.compiler() is None, reason="needs a C compiler")


@pytest.fixture
def fresh(monkeypatch):
    monkeypatch.setattr(cache, "_warned", set())
    monkeypatch.setattr(cache, "_private", None)


def _compiled_into(folder, name="fault_cache"):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        so = cache.compile_library(SRC, name)
    return so, [str(x.message) for x in w]


# ---------------------------------------------------------------------- links
@pytest.mark.parametrize("mode", [0o777, 0o1777, 0o775])
def test_a_cache_that_links_to_a_folder_others_can_write_is_not_used(
    mode, tmp_path, monkeypatch, fresh
):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(mode)
    link = tmp_path / "home" / "cache"
    link.parent.mkdir()
    link.symlink_to(shared)
    monkeypatch.setenv("WORKBENCH_CACHE", str(link))
    assert "writable by other users" in cache._unsafe_dir(link)
    so, msgs = _compiled_into(link)
    assert so is not None and shared not in so.parents  # a private folder of this run
    assert not list(shared.iterdir())
    assert any(str(link) in m and str(shared) in m for m in msgs), msgs


def test_a_link_to_a_private_folder_and_linked_parents_are_fine(tmp_path, monkeypatch, fresh):
    private = tmp_path / "real" / "cache"
    private.mkdir(parents=True, mode=0o700)
    (tmp_path / "alias").symlink_to(tmp_path / "real")  # a link among the parents
    named = tmp_path / "alias" / "cache"
    monkeypatch.setenv("WORKBENCH_CACHE", str(named))
    assert cache._unsafe_dir(named) is None
    so, msgs = _compiled_into(named)
    assert so is not None and so.parent == named and msgs == []
    assert (private / so.name).is_file()


def test_a_folder_linked_below_a_writable_parent_is_not_used(tmp_path, monkeypatch, fresh):
    open_parent = tmp_path / "open"
    (open_parent / "cache").mkdir(parents=True, mode=0o700)
    open_parent.chmod(0o777)  # others can swap the cache folder for their own
    link = tmp_path / "cache"
    link.symlink_to(open_parent / "cache")
    assert str(open_parent) in cache._unsafe_dir(link)


# ---------------------------------------------------------------------- build folders
def _old(path: Path, age_s: float = 3600.0) -> None:
    t = time.time() - age_s
    os.utime(path, (t, t))


def _fake_build(folder: Path, name: str, files=("x_123.c", "record.json")) -> Path:
    work = folder / name
    work.mkdir(mode=0o700)
    for f in files:
        (work / f).write_text("0")
    _old(work)
    return work


def test_a_compile_killed_midway_leaves_a_folder_the_next_compile_removes(tmp_path, fresh):
    folder = tmp_path / "cache"
    folder.mkdir(mode=0o700)
    slow = tmp_path / "slowcc"
    slow.write_text("#!/bin/sh\nsleep 60\n")
    slow.chmod(0o755)
    env = {**os.environ, "WORKBENCH_CACHE": str(folder), "CC": str(slow)}
    code = f"from workbench.integrators import cache; cache.compile_library({SRC!r}, 'killed')"
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True)
    try:
        deadline = time.time() + 60
        while not list(folder.glob(".build-*/*.c")) and time.time() < deadline:
            time.sleep(0.05)
        (work,) = folder.glob(".build-*")
        _old(work)
        assert cache.stale_builds(folder, age_s=0.0) == []  # compiling: locked, kept
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert work.is_dir()  # the leak: nothing ran the cleanup of the killed process
    assert cache.stale_builds(folder) == [work]
    os.environ["WORKBENCH_CACHE"] = str(folder)
    try:
        so = cache.compile_library(SRC, "after_kill")
    finally:
        del os.environ["WORKBENCH_CACHE"]
    assert so is not None and not work.exists()
    assert not list(folder.glob(".build-*"))


def test_only_old_unlocked_build_folders_of_the_workbench_are_removed(tmp_path):
    import fcntl

    folder = tmp_path / "cache"
    folder.mkdir(mode=0o700)
    stale = _fake_build(folder, ".build-abcd1234", ("x_1.c", "x_1.so", "record.json", ".lock"))
    young = _fake_build(folder, ".build-young123")
    os.utime(young)  # just made
    mine = _fake_build(folder, ".build-of-mine")  # not a name mkdtemp makes
    extra = _fake_build(folder, ".build-extra123", ("x.c", "notes.txt"))  # a file not ours
    locked = _fake_build(folder, ".build-locked12", ("x.c", ".lock"))
    fd = os.open(locked / ".lock", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        assert cache.stale_builds(folder) == [stale]
    finally:
        os.close(fd)
    assert set(cache.stale_builds(folder)) == {stale, locked}
    assert young.exists() and mine.exists() and extra.exists()


# ---------------------------------------------------------------------- cache --clear
def test_cache_clear_removes_only_what_the_workbench_wrote(tmp_path, monkeypatch, capsys, fresh):
    folder = tmp_path / "cache"
    monkeypatch.setenv("WORKBENCH_CACHE", str(folder))
    ours = cache.compile_library(SRC, "clear_ours")
    changed = cache.compile_library(SRC.replace("7", "8"), "clear_changed")
    nested = cache.compile_library(SRC.replace("7", "9"), "clear_nested", folder=folder / "nmpc")
    orphan = cache.compile_library(SRC.replace("7", "6"), "clear_orphan")
    orphan.unlink()  # its record alone
    with open(changed, "r+b") as f:  # changed since it was built: not what was written
        f.write(b"\0")
    stale = _fake_build(folder, ".build-stale123")
    theirs = {
        "notes.txt": "my notes",
        "plugin.so": "not built here",
        "plugin.json": json.dumps({"format": "other"}),
        "project/Makefile": "all:\n",
    }
    for name, text in theirs.items():
        (folder / name).parent.mkdir(exist_ok=True)
        (folder / name).write_text(text)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "keep.so").write_text("x")
    (folder / "link").symlink_to(outside)  # never followed
    assert main(["cache", "--clear"]) == 0
    out = capsys.readouterr().out
    assert "cleared 2 libraries" in out and "kept" in out
    for p in (ours, nested, ours.with_suffix(".json"), nested.with_suffix(".json"), stale):
        assert not p.exists(), p
    assert not orphan.with_suffix(".json").exists()
    assert changed.exists() and changed.with_suffix(".json").exists()
    for name, text in theirs.items():
        assert (folder / name).read_text() == text
    assert (outside / "keep.so").read_text() == "x"
    assert folder.is_dir() and (folder / "link").is_symlink()


# ---------------------------------------------------------------------- parallel compiles
def test_parallel_processes_compile_one_library_once(tmp_path):
    # three processes (test or pool workers) need the same library at once: the compiler
    # runs once, the others wait and load its result, and no lock file is left behind
    log = tmp_path / "cc.log"
    cc = tmp_path / "cc.sh"
    cc.write_text(f'#!/bin/sh\necho run >> "{log}"\nsleep 1\nexec {cache.compiler()} "$@"\n')
    cc.chmod(0o755)
    folder = tmp_path / "cache"
    code = (
        "import ctypes, sys\n"
        "from workbench.integrators import cache\n"
        f"so = cache.compile_library({SRC!r}, 'parallel_once')\n"
        "assert ctypes.CDLL(str(so)).wb_fault_cache() == 7\n"
        "print(so)\n"
    )
    env = {**os.environ, "CC": str(cc), "WORKBENCH_CACHE": str(folder)}
    procs = [
        subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
        for _ in range(3)
    ]
    outs = [p.communicate(timeout=120)[0].strip() for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0]
    assert len(set(outs)) == 1 and Path(outs[0]).parent == folder
    assert log.read_text().splitlines() == ["run"]  # one compile for three processes
    assert not list(folder.glob(".*.lock"))
    assert cache.verify_library(outs[0]) is None
