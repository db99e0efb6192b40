"""The study runner: cases, their on-disk store, the executor and the study.

A :class:`Study` (:mod:`.study`) expands into :class:`Case` objects (:mod:`.cases`), each
composed into a :class:`~workbench.Design` and run from it; :mod:`.executor` runs them
(serially, in a local process pool, or on a Dask cluster, in batches of one compiled
call) and :mod:`.store` saves each finished case as it finishes (trajectory as NetCDF,
record as JSON, both written atomically, checked when read back, keyed by a hash of the
case's inputs); :mod:`.dataset` adds the study's ``index.csv`` and ``study.nc`` (every
trajectory, cases as a dimension). An interrupted study resumes without redoing the
finished cases; a case that fails or diverges is recorded with its status and message
and the others go on. Nothing is pickled to disk.

Reproducibility: the parameters of Monte Carlo sample ``i`` are drawn from
``numpy.random.default_rng([seed, i])``, so they do not depend on the order or the place
in which the cases run; the same seed gives an identical table serially, in the pool or
on Dask.
"""

from .cases import Case, Uncertainty, code_fingerprint
from .dataset import load_index, load_study_dataset
from .executor import BATCH_SIZE, DASK_CONNECT_TIMEOUT_S, execute, run_batch, run_case
from .store import StudyFileError, StudyResult, load_case, load_results, tidy_table
from .study import Study

__all__ = [
    "Case",
    "Uncertainty",
    "Study",
    "StudyResult",
    "StudyFileError",
    "run_case",
    "run_batch",
    "load_case",
    "load_results",
    "load_study_dataset",
    "load_index",
    "tidy_table",
    "execute",
    "code_fingerprint",
    "BATCH_SIZE",
    "DASK_CONNECT_TIMEOUT_S",
]
