import numpy as np
import pytest

from workbench import FlexibleBoom


@pytest.fixture(scope="session")
def boom():
    return FlexibleBoom()


@pytest.fixture(scope="session")
def paper_x0():
    x0 = np.zeros(12)
    x0[0], x0[7] = 2 * np.pi / 3, 1.0
    return x0


# Files whose tests take longest (measured with ``--durations`` on a fresh clone, whose
# compile cache starts empty), run first: with ``python3 tasks.py test``'s one worker per
# core (pytest-xdist, whole files per worker), starting the longest files first keeps the
# workers busy to the end instead of leaving one long file running alone at the end.
# The order of the other files, and of the tests in every file, is unchanged.
LONGEST_FIRST = (  # with pytest-xdist's --no-loadscope-reorder (tasks.py)
    "test_controllers_sections.py",
    "test_estimation_consistency.py",
    "test_margins.py",
    "test_estimators.py",
    "test_export_nmpc_limits.py",
    "test_output_feedback_compiled.py",
    "test_notebooks.py",  # nine units of their own (below)
    "test_export_output_feedback.py",
    "test_realistic.py",
    "test_tuning.py",
    "test_nmpc_hydraulic.py",
    "test_plots_frequency.py",
    "test_study_batch.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable


NOTEBOOK_RUNS = "tests/test_notebooks.py::test_notebook_executes_in_quick_mode["


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """Whole files per worker (``--dist loadfile``), except the notebooks: each
    notebook's run (a kernel and a quick study, 10-40 s) is a unit of its own, so the
    workers share them out instead of one worker running all nine."""
    if config.getoption("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class NotebooksApart(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            if nodeid.startswith(NOTEBOOK_RUNS):
                return nodeid
            return super()._split_scope(nodeid)

    return NotebooksApart(config, log)
