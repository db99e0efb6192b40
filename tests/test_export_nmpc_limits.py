"""Exports of the NMPC's compiled kernels (workbench/export/nmpc_kernel.py): the NMPC with
the cylinder force limits of ``realistic``, the offset-free and the multi-stage NMPC export
(with DAQP's sources), pass their replay at export time, and the exported C gives the
in-process controller's inputs on closed loops where the limits are active; a bound
dropped from the exported QP fails the replay; the step allocates nothing (DAQP's
workspace is set up in work_init)."""

import dataclasses
import hashlib
import shutil
import subprocess
import tarfile

import numpy as np
import pytest

import workbench as wb
from workbench.controllers.nmpc import qp as daqp
from workbench.export import (
    ExportedController,
    build,
    export_controller,
)
from workbench.params import ConfigurationError

pytestmark = pytest.mark.skipif(
    shutil.which("make") is None or (shutil.which("gcc") or shutil.which("cc")) is None,
    reason="needs make and a C compiler",
)

STEPS = 25
HORIZON = 6  # short horizons keep the compiles small; the code path is the same


def _design(scenario, name, factor=1.0, **kw):
    d = wb.compose(scenario, name, horizon=HORIZON, **kw)
    ctrl = d.controller
    if factor != 1.0:
        ctrl = dataclasses.replace(ctrl, input_limits=tuple(factor * v for v in ctrl.input_limits))
    return d, ctrl


def _export(folder, d, ctrl, steps=STEPS):
    sc = d.scenario
    return export_controller(
        ctrl, folder, period=ctrl.sample_period, reference=sc.reference, x0=np.array(sc.x0),
        params=sc.params, plant=d.plant, replay_steps=steps, scenario=sc.name,
    )  # fmt: skip


def _replay(folder, prefix):
    lines = (folder / f"{prefix}_replay.csv").read_text().splitlines()
    head = lines[0].split(",")
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    return head, rows


FACTOR = 0.08  # the cylinder force limits of realistic times 0.08: reached in the run


@pytest.fixture(scope="module")
def saturated(tmp_path_factory):
    """``nmpc`` on ``realistic`` (cylinder force limits, scaled so they are reached)."""
    folder = tmp_path_factory.mktemp("nmpc_limits")
    d, ctrl = _design("realistic", "nmpc", factor=FACTOR)
    manifest = _export(folder, d, ctrl)
    return folder, d, ctrl, manifest


def test_limited_nmpc_exports_with_daqp_sources_and_replays(saturated):
    folder, d, ctrl, m = saturated
    assert m["replay_checked"] is True and m["kernel"] == "nmpcc_step"
    # the limits are active in the recorded run: the replay covers the bounded QP
    head, rows = _replay(folder, m["prefix"])
    U = rows[:, [i for i, h in enumerate(head) if h.startswith("u_")]]
    lim = np.asarray(ctrl.input_limits)
    at_bound = np.abs(np.abs(U) - lim) <= 1e-9 * lim
    assert at_bound.sum() >= 3, np.abs(U).max(axis=0) / lim
    # DAQP's files are the archive's members, byte for byte, and recorded in the manifest
    qp = m["embedded_qp"]
    assert qp["version"] == daqp.DAQP_VERSION and qp["sdist_sha256"] == daqp.DAQP_SHA256
    with tarfile.open(daqp.sdist_path(False), "r:gz") as tar:
        members = {
            t.name.rsplit("/", 1)[-1]: t for t in tar.getmembers() if t.isfile()
        }  # fmt: skip
        for f in qp["files"]:
            member = "LICENSE" if f == "daqp_LICENSE" else f
            data = tar.extractfile(members[member]).read()
            assert (folder / f).read_bytes() == data, f
            assert m["sha256"][f] == hashlib.sha256(data).hexdigest()
    assert {"api.c", "daqp.c", "types.h", "daqp_LICENSE"} <= set(qp["files"])
    assert "MIT License" in (folder / "daqp_LICENSE").read_text()


_HARNESS = r"""
/* counts the library's malloc/calloc/realloc/free (linked with -Wl,--wrap=...) */
#include <stdio.h>
#include <stdlib.h>
#include "wb_nmpc.h"
#define NM WB_NMPC_N_MEASUREMENT
#define NR WB_NMPC_N_REFERENCE
#define NZ WB_NMPC_N_STATE
#define NU WB_NMPC_N_OUTPUT
#define NCOL (1 + NM + NR + NZ + NU + NZ)
static long calls = 0;
void *__real_malloc(size_t); void *__real_calloc(size_t, size_t);
void *__real_realloc(void *, size_t); void __real_free(void *);
void *__wrap_malloc(size_t n) { calls++; return __real_malloc(n); }
void *__wrap_calloc(size_t a, size_t b) { calls++; return __real_calloc(a, b); }
void *__wrap_realloc(void *p, size_t n) { calls++; return __real_realloc(p, n); }
void __wrap_free(void *p) { calls++; __real_free(p); }
int main(int argc, char **argv) {
  static char line[1 << 20];
  static double row[NCOL], state[NZ], u[NU];
  static wb_nmpc_work work;
  long at_init, in_steps = 0, n = 0;
  int i, rc;
  FILE *f = fopen(argv[1], "r");
  if (!f || !fgets(line, sizeof line, f)) return 2;
  calls = 0;
  wb_nmpc_work_init(&work);
  at_init = calls;
  while (fgets(line, sizeof line, f)) {
    char *p = line, *end;
    for (i = 0; i < NCOL; i++) { row[i] = strtod(p, &end); p = end + (*end == ','); }
    if (n == 0) wb_nmpc_init(row + 1, state);
    calls = 0;
    rc = wb_nmpc_step_work(&work, row + 1, row + 1 + NM, state, u);
    in_steps += calls;
    if (rc != 0) return 3;
    n++;
  }
  calls = 0;
  wb_nmpc_work_free(&work);
  printf("init %ld steps %ld free %ld rows %ld step %d\n", at_init, in_steps, calls, n,
         wb_nmpc_step(row + 1, row + 1 + NM, state, u));
  return 0;
}
"""


def test_built_library_closed_loop_and_no_allocation_per_step(saturated, tmp_path):
    folder, d, ctrl, m = saturated
    build(folder)
    # the exported controller in the closed loop: the in-process controller's inputs
    c = ExportedController(folder)
    sc = d.scenario
    kw = dict(t_final=0.3, x0=np.array(sc.x0), params=sc.params, reference=sc.reference,
              sample_period=ctrl.sample_period)  # fmt: skip
    res_c = wb.simulate(d.plant, c, **kw)
    res_py = wb.simulate(d.plant, dataclasses.replace(ctrl), **kw)
    lim = np.asarray(ctrl.input_limits)
    assert res_c.status.value == res_py.status.value == "ok"
    assert np.any(np.abs(np.abs(res_py.u) - lim) <= 1e-9 * lim)  # limits reached
    assert np.max(np.abs(res_c.u - res_py.u) / lim) < 1e-8
    assert np.all(np.abs(res_c.u) <= lim * (1 + 1e-12))
    # malloc, calloc, realloc and free: in work_init and work_free, never in a step
    src = tmp_path / "count.c"
    src.write_text(_HARNESS)
    exe = tmp_path / "count"
    cc = shutil.which("gcc") or shutil.which("cc")
    wrap = "-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc,--wrap=free"
    subprocess.run(
        [cc, "-std=c99", "-O1", "-I", str(folder), str(src), str(folder / "libwb_nmpc.a"),
         "-lm", wrap, "-o", str(exe)],
        check=True, capture_output=True,
    )  # fmt: skip
    out = subprocess.run([str(exe), str(folder / "wb_nmpc_replay.csv")], capture_output=True,
                         text=True, check=True).stdout.split()  # fmt: skip
    counts = dict(zip(out[::2], (int(v) for v in out[1::2]), strict=True))
    assert counts["init"] > 0 and counts["free"] > 0  # the wrapper sees DAQP's set-up
    assert counts["steps"] == 0 and counts["rows"] == STEPS
    assert counts["step"] == -3  # wb_nmpc_step would set DAQP up per call: refused


def test_dropped_bound_fails_the_replay(saturated, tmp_path):
    """The exported QP with its input bounds widened tenfold no longer replays (the built
    folder copied: only the controller's C is compiled again)."""
    folder, _, ctrl, m = saturated
    if not (folder / f"lib{m['prefix']}.so").exists():
        build(folder)
    work = tmp_path / "dropped"
    shutil.copytree(folder, work)
    src = work / f"{m['prefix']}.c"
    text = src.read_text()
    for name in ("wb_lbu", "wb_ubu"):
        head = f"static const double {name}[WB_NS][2] = {{{{"
        i = text.index(head) + len(head)
        j = text.index("}}", i)
        values = [10 * float(v) for v in text[i:j].split(",")]
        text = text[:i] + ", ".join(map(repr, values)) + text[j:]
    src.write_text(text)
    make = subprocess.run(["make", "-s", "-C", str(work), "test"], capture_output=True, text=True)
    assert make.returncode != 0
    assert "FAIL" in make.stdout and "output[" in make.stderr


@pytest.mark.parametrize(
    "scenario, name, kernel",
    [("paper", "nmpc-offset-free", "nmpco_step"), ("saturation", "nmpc-multistage", "nmpctq_step")],
)
def test_variants_export_and_replay(tmp_path, scenario, name, kernel):
    """The offset-free NMPC on paper; the tree (two branches) with the torque limits of
    saturation times 0.3, reached in the run: each replays at export."""
    factor = 0.3 if scenario == "saturation" else 1.0
    kw = {"branch_loads": (0.0, 300.0)} if "multistage" in name else {}  # two branches
    d, ctrl = _design(scenario, name, factor=factor, **kw)
    m = _export(tmp_path / name, d, ctrl, steps=12)
    assert m["replay_checked"] is True and m["kernel"] == kernel
    assert ("embedded_qp" in m) == (scenario == "saturation")
    if scenario == "saturation":
        head, rows = _replay(tmp_path / name, m["prefix"])
        U = rows[:, [i for i, h in enumerate(head) if h.startswith("u_")]]
        lim = np.asarray(ctrl.input_limits)
        assert np.any(np.abs(np.abs(U) - lim) <= 1e-9 * lim)


def test_configurations_off_the_kernel_are_refused_by_field(tmp_path):
    d, ctrl = _design("realistic", "nmpc")
    with pytest.raises(ConfigurationError, match="qp_solver") as err:
        _export(tmp_path / "a", d, dataclasses.replace(ctrl, qp_solver="daqp"))
    assert err.value.field == "qp_solver"
    d, ctrl = _design("paper", "nmpc-offset-free")
    with pytest.raises(ConfigurationError, match="compile") as err:
        _export(tmp_path / "b", d, dataclasses.replace(ctrl, compile=False))
    assert err.value.field == "compile"
    assert not any(p.exists() and any(p.iterdir()) for p in (tmp_path / "a", tmp_path / "b"))
