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
