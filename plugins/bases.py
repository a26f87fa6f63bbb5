"""Gaussian and Von-Mises basis functions (thesis §3.1.1, eq. 3.12 and 3.13)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mixip.hookspecs import hookimpl
from mixip.validation import check_int, check_positive_float

__all__ = ["GaussianBasis", "VonMisesBasis"]


def _phases(phases: Any) -> np.ndarray:
    arr = np.asarray(phases, dtype=np.float64)
    if arr.ndim == 0:
        arr = arr[None]
    if arr.ndim != 1:
        raise ValueError(f"expected phases of shape (n,), got an array of shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError("phases contain NaN or inf (expected finite numbers in [0, 1])")
    return arr


class _Basis:
    """Shared parts: centres, width and the optional normalisation of each row."""

    def __init__(self, n_basis: int, width: float | None, normalize: bool) -> None:
        self.n_basis = check_int(n_basis, "n_basis", minimum=2)
        self.width = None if width is None else check_positive_float(width, "width")
        self.normalize = bool(normalize)

    def params(self) -> dict[str, Any]:
        """Keyword arguments that rebuild this basis."""
        return {"n_basis": self.n_basis, "width": self.width, "normalize": self.normalize}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_basis={self.n_basis}, h={self.h:.3g}, " \
               f"normalize={self.normalize})"

    def _values(self, phases: np.ndarray | float) -> np.ndarray:
        """Values before normalisation.

        ``(n_phases, n_basis)`` for phases of shape ``(n_phases, 1)``; ``(n_basis,)`` for
        one phase (a float).
        """
        raise NotImplementedError

    def _raw(self, phases: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values and derivatives before normalisation, each ``(n_phases, n_basis)``.

        ``phases`` has shape ``(n_phases, 1)``.
        """
        raise NotImplementedError

    def __call__(self, phases: Any) -> np.ndarray:
        """Design matrix, shape ``(n_phases, n_basis)``."""
        return self._normalized(self._values(_phases(phases)[:, None]))

    def row(self, phase: float) -> np.ndarray:
        """The design matrix's row at one phase, shape ``(n_basis,)``: ``self([phase])[0]``.

        The online path (one reading per call), without the checks of an array of phases.
        """
        value = float(phase)
        if not math.isfinite(value):
            raise ValueError(f"phase must be a finite number, got {phase!r}")
        return self._normalized(self._values(value))

    def _normalized(self, b: np.ndarray) -> np.ndarray:
        """Rows (the last axis) divided by their sums, when ``normalize``."""
        return b / b.sum(axis=-1, keepdims=True) if self.normalize else b

    def derivative(self, phases: Any) -> np.ndarray:
        """Derivative of the design matrix with respect to the phase, ``(n_phases, n_basis)``."""
        return self.values_and_derivative(phases)[1]

    def values_and_derivative(self, phases: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(self(phases), self.derivative(phases))`` from one evaluation, each ``(n, N)``.

        For the phase estimators that linearise at every reading (``bip``). Normalised,
        ``phi = b / s`` with ``s = sum_i b_i`` and ``phi' = (b' - phi sum_i b'_i) / s``.
        """
        b, db = self._raw(_phases(phases)[:, None])
        if not self.normalize:
            return b, db
        s = b.sum(axis=1, keepdims=True)
        phi = b / s
        return phi, (db - phi * db.sum(axis=1, keepdims=True)) / s


class GaussianBasis(_Basis):
    """Gaussian basis functions ``b_i(tau) = exp(-(tau - c_i)^2 / (2 h))`` (eq. 3.12).

    Parameters
    ----------
    n_basis : int
        Number of functions ``N`` (>= 2); centres ``c_i`` evenly spaced on [0, 1].
    width : float, optional
        The width ``h`` (a variance, in phase units squared). Default: the squared centre
        spacing, ``(1 / (N - 1))**2``, so neighbouring functions overlap at ``exp(-1/2)``.
    normalize : bool
        Divide each row by its sum (a partition of unity), as ProMPs often do; the default.
        The raw functions of eq. 3.12 (``False``, the thesis's and intprim's) cannot
        represent a constant: their sum ripples between the centres, so a joint held at
        1.5 rad leaves a residual the weights cannot remove. Measured with 15 functions
        (mean squared residual of the weight fit; median RMSE of the rest of 20 held-out
        demonstrations after 30 / 50 / 80 % observed, phase known): on the recorded UR5
        reaches 1.0e-4 raw and 2.7e-6 normalised, RMSE 0.042 / 0.034 / 0.023 and 0.044 /
        0.034 / 0.019 rad; on the recorded handwritten strokes 2.3e-3 and 2.4e-4, RMSE
        0.040 / 0.046 / 0.067 and 0.013 / 0.012 / 0.013; on the benchmark family the median
        ratio to the better of intprim and ProMP went from 1.005 to 0.991.
    """

    def __init__(self, n_basis: int = 15, width: float | None = None,
                 normalize: bool = True) -> None:
        super().__init__(n_basis, width, normalize)
        self.centers = np.linspace(0.0, 1.0, self.n_basis)
        self.h = self.width if self.width is not None else (1.0 / (self.n_basis - 1)) ** 2

    def _values(self, phases: np.ndarray | float) -> np.ndarray:
        diff = phases - self.centers
        return np.exp(diff * diff * (-0.5 / self.h))  # eq. 3.12

    def _raw(self, phases: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        diff = phases - self.centers
        b = np.exp(diff * diff * (-0.5 / self.h))
        return b, diff * (-1.0 / self.h) * b


class VonMisesBasis(_Basis):
    """Von-Mises basis functions ``b_i(tau) = exp(cos(2 pi (tau - c_i)) / h)`` (eq. 3.13).

    The functions are periodic in the phase with period 1, for rhythmic movements. Each is
    scaled by the constant ``exp(-1 / h)`` (so its peak is 1 and small ``h`` cannot
    overflow); the weights absorb the constant, so predictions are those of eq. 3.13.

    Parameters
    ----------
    n_basis : int
        Number of functions ``N`` (>= 2); centres ``c_i = i / N`` cover one period.
    width : float, optional
        The width ``h``. Default ``(2 pi / N)**2``: near its peak each function is a
        Gaussian of standard deviation one centre spacing.
    normalize : bool
        Divide each row by its sum.
    """

    def __init__(self, n_basis: int = 15, width: float | None = None,
                 normalize: bool = False) -> None:
        super().__init__(n_basis, width, normalize)
        self.centers = np.arange(self.n_basis) / self.n_basis
        self.h = self.width if self.width is not None else (2.0 * np.pi / self.n_basis) ** 2

    def _values(self, phases: np.ndarray | float) -> np.ndarray:
        angle = 2.0 * np.pi * (phases - self.centers)
        return np.exp((np.cos(angle) - 1.0) / self.h)  # eq. 3.13 times exp(-1/h)

    def _raw(self, phases: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = self._values(phases)
        angle = 2.0 * np.pi * (phases - self.centers)
        return b, -2.0 * np.pi * np.sin(angle) / self.h * b


@hookimpl
def mixip_register_bases(registry) -> None:
    """Register the built-in bases."""
    registry.add("gaussian", GaussianBasis, description="Gaussian bumps (eq. 3.12), strokes")
    registry.add("vonmises", VonMisesBasis,
                 description="Von-Mises bumps (eq. 3.13), periodic in the phase")
