"""Validation helpers shared by the public API; each raises with an exact message."""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

__all__ = [
    "as_finite_array",
    "check_int",
    "check_positive_float",
    "check_range",
    "check_phase",
    "check_reading",
    "check_rows",
    "check_given_phases",
    "as_generator",
]


def as_finite_array(value: Any, name: str, *, ndim: int, columns: int | None = None,
                    what: str = "") -> np.ndarray:
    """Return ``value`` as a new float64 array after checking its shape and finiteness.

    Parameters
    ----------
    value : array_like
        The user's input; never modified.
    name : str
        The argument's name, used in messages (``"observed_rows"``).
    ndim : int
        Required number of dimensions.
    columns : int, optional
        Required size of the last axis.
    what : str
        Extra context for the column message, e.g. ``" (agent 'leader')"``.

    Returns
    -------
    ndarray
        A float64 copy of ``value``.
    """
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    if arr.ndim != ndim:
        shape = "(n,)" if ndim == 1 else "(n, m)" if ndim == 2 else f"{ndim}-D"
        raise ValueError(f"expected {name} of shape {shape}, got an array of shape {arr.shape}")
    if columns is not None and arr.shape[-1] != columns:
        noun = "values" if ndim == 1 else "columns"
        raise ValueError(f"expected {name} with {columns} {noun}{what}, got {arr.shape[-1]}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        where = ", ".join(str(int(i)) for i in bad)
        raise ValueError(f"{name} contains a non-finite value (NaN or inf) at index [{where}]")
    return arr


def check_int(value: Any, name: str, *, minimum: int, below: int | None = None,
              below_what: str = "") -> int:
    """Return ``value`` as an ``int`` if it is an integer ``>= minimum``, else raise.

    With ``below``, the integer must also be ``< below``; ``below_what`` names that bound
    in the message (e.g. ``"the dimension D"``).
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if below is not None and value >= below:
        raise ValueError(f"{name} must be < {below_what} ({below}), got {value}")
    return int(value)


def check_n_jobs(value: Any, name: str = "n_jobs") -> int | None:
    """Return joblib's ``n_jobs``: ``None`` or a non-zero integer (``-1``: every core)."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, numbers.Integral)
                              or value == 0):
        raise ValueError(f"{name} must be None or a non-zero integer (-1: every core), got "
                         f"{value!r}")
    return None if value is None else int(value)


def check_positive_float(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite ``float`` that is positive (or zero if allowed)."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and np.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


def check_range(value: Any, name: str, low: float, high: float = np.inf, *,
                open_low: bool = False) -> float:
    """Return ``value`` as a ``float`` if it is a finite number in ``[low, high]``.

    With ``open_low`` the interval is ``(low, high]``.
    """
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and np.isfinite(value)
    if not ok or value < low or value > high or (open_low and value == low):
        bracket = "(" if open_low else "["
        raise ValueError(f"{name} must be a finite number in {bracket}{low}, {high}], "
                         f"got {value!r}")
    return float(value)


def check_reading(reading: Any, n_dofs: int) -> np.ndarray:
    """One reading of the observed agent as a float array of shape ``(n_dofs,)``, finite.

    The phase estimators' check of ``tracker.update(reading)``.
    """
    z = np.asarray(reading, dtype=float)
    if z.shape != (n_dofs,):
        raise ValueError(f"expected a reading of shape ({n_dofs},), got {z.shape}")
    if not np.isfinite(z).all():
        raise ValueError("reading contains NaN or inf")
    return z


def check_rows(rows: Any, n_dofs: int) -> np.ndarray:
    """A prefix of readings as a float array of shape ``(n_steps, n_dofs)``.

    The phase estimators' check of ``tracker.batch(rows, phases)``.
    """
    out = np.asarray(rows, dtype=float)
    if out.ndim != 2 or out.shape[1] != n_dofs:
        raise ValueError(f"expected observed rows of shape (n_steps, {n_dofs}), got "
                         f"{out.shape}")
    return out


def check_given_phases(phases: Any, n_rows: int) -> np.ndarray:
    """The given phases of a prefix, clamped to [0, 1], shape ``(n_rows,)``."""
    out = np.clip(np.asarray(phases, dtype=float), 0.0, 1.0)
    if out.shape != (n_rows,):
        raise ValueError(f"expected {n_rows} phases (one per observed row), got {out.shape}")
    return out


def check_phase(value: Any, name: str = "phase") -> float:
    """Return ``value`` as a ``float`` if it is one real number in [0, 1], else raise.

    A 0-d numpy array counts as a number; booleans, strings, sequences and arrays with
    more than one value do not (a phase given as ``[0.3]`` is a mistake to report, not to
    guess at).
    """
    if type(value) is not float and type(value) is not np.float64:  # else: the fast path
        value = _real_phase(value, name)
    value = float(value)
    if not 0.0 <= value <= 1.0:          # also rejects NaN
        raise ValueError(f"{name} must lie in [0, 1], got {value!r}")
    return value


def _real_phase(value: Any, name: str) -> float:
    """``value`` as a number for :func:`check_phase`, or the error that it is none."""
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        shape = f" of shape {np.shape(value)}" if hasattr(value, "__len__") and \
            not isinstance(value, str) else ""
        raise ValueError(f"{name} must be one number in [0, 1], got "
                         f"{type(value).__name__}{shape} {value!r:.40}")
    return value


def as_generator(rng: Any, *, allow_none: bool = True) -> np.random.Generator:
    """Return a ``numpy.random.Generator`` from a Generator, an int seed or ``None``.

    With ``allow_none=False`` an explicit Generator or seed is required (no fresh entropy).
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, numbers.Integral) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    if rng is None and allow_none:
        return np.random.default_rng()
    accepted = "an int seed or None" if allow_none else "or an int seed"
    sep = ", " if allow_none else " "
    raise ValueError(f"rng must be a numpy.random.Generator{sep}{accepted}, got {rng!r}")
