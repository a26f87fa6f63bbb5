import numpy as np
import pytest

import mixip
from mixip.datasets import synthetic_handover


@pytest.fixture(scope="session")
def handover():
    """50 synthetic handover demonstrations (leader 6 DOF observed, follower 6 DOF)."""
    return synthetic_handover(50, rng=3).demonstrations()


@pytest.fixture(scope="session")
def fitted(handover):
    """A model fitted on the first 40 demonstrations."""
    return mixip.InteractionPrimitives(observed="leader", n_basis=10).fit(
        handover.subset(range(40)))


def random_spd(rng: np.random.Generator, dim: int, scale: float = 1.0) -> np.ndarray:
    a = rng.standard_normal((dim, dim))
    return scale * (a @ a.T / dim + 0.1 * np.eye(dim))
