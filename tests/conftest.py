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
LONGEST_FIRST = (
    "test_notebooks.py",
    "test_estimation_consistency.py",
    "test_estimators.py",
    "test_margins.py",
    "test_controllers_sections.py",
    "test_tuning.py",
    "test_plots_frequency.py",
    "test_study_batch.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable
