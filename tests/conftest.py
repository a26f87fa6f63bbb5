import numpy as np
import pytest

import mixip
from mixip.datasets import synthetic_handover

pytest_plugins = ["pytester"]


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


def stream_phase_errors(model, demo: np.ndarray) -> np.ndarray:
    """Stream ``demo`` (observed columns) through a new session without phases.

    Every step must neither halt nor report a non-finite phase std. Returns the absolute
    error of the estimated phase against normalised time, shape ``(n_steps,)``.
    """
    truth = np.linspace(0.0, 1.0, len(demo))
    session = model.session()
    errors = []
    for row, phase in zip(demo, truth, strict=True):
        out = session.step(row)
        assert not out.halted, out.reason
        assert np.isfinite(out.phase_std)
        errors.append(abs(out.phase - phase))
    return np.array(errors)
