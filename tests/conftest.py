import contextlib
import importlib.util
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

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


BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@contextlib.contextmanager
def benchmark_script(name: str) -> Iterator[ModuleType]:
    """``benchmarks/<name>.py`` imported as a module, registered under its name meanwhile.

    (Its dataclasses look their module up in ``sys.modules``.)
    """
    spec = importlib.util.spec_from_file_location(f"mixip_bench_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop(spec.name, None)


def random_spd(rng: np.random.Generator, dim: int, scale: float = 1.0) -> np.ndarray:
    a = rng.standard_normal((dim, dim))
    return scale * (a @ a.T / dim + 0.1 * np.eye(dim))


def assert_same_mixture_estimate(a, b, atol: float = 1e-12) -> None:
    """Two ``PhaseEstimate`` agree: phase, std, responsibilities and the mixed weights' mean."""
    assert a.phase == pytest.approx(b.phase, abs=atol)
    assert a.std == pytest.approx(b.std, abs=atol)
    np.testing.assert_allclose(a.posterior.responsibilities, b.posterior.responsibilities,
                               rtol=0, atol=atol)
    np.testing.assert_allclose(a.posterior.responsibilities @ a.posterior.means,
                               b.posterior.responsibilities @ b.posterior.means,
                               rtol=0, atol=atol)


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


PLUGIN = '''
import numpy as np
import mixip


class StepBasis:
    """Piecewise-constant basis (a third-party example)."""

    def __init__(self, n_basis=4):
        self.n_basis = n_basis

    def __call__(self, phases):
        phases = np.atleast_1d(np.asarray(phases, dtype=float))
        idx = np.minimum((phases * self.n_basis).astype(int), self.n_basis - 1)
        return np.eye(self.n_basis)[idx]

    def derivative(self, phases):
        return np.zeros((np.atleast_1d(phases).size, self.n_basis))

    def params(self):
        return {"n_basis": self.n_basis}


@mixip.hookimpl
def mixip_register_bases(registry):
    registry.add("steps", StepBasis)
'''


@pytest.fixture()
def third_party(tmp_path, monkeypatch):
    """An installed third-party distribution: a module plus its dist-info entry point."""
    (tmp_path / "mixip_steps.py").write_text(PLUGIN)
    info = tmp_path / "mixip_steps-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mixip-steps\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[mixip]\nsteps = mixip_steps\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mixip.default_registries(refresh=True)
    yield
    sys.modules.pop("mixip_steps", None)
    mixip.default_registries(refresh=True)
