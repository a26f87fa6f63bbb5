"""The data model: agents and sets of demonstrations of different lengths.

Notation used throughout mixip (thesis §3.1): an agent has ``dofs`` degrees of freedom;
``P`` is the number of DOFs of the observed agent, ``Q`` the total DOFs of the controlled
agents and ``D = P + Q`` all DOFs. A demonstration is an array of shape ``(n_steps, D)``
whose columns are ordered by agent, in the order the agents are given. Time is normalised
to a phase ``tau`` in [0, 1] (thesis §3.1.2): sample ``t`` of ``n_steps`` has phase
``t / (n_steps - 1)``.
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import DataError

__all__ = ["Agent", "DemonstrationSet", "normalised_phases"]


@dataclass(frozen=True)
class Agent:
    """One agent of an interaction.

    Parameters
    ----------
    name : str
        Unique name, e.g. ``"leader"``.
    dofs : int
        Number of degrees of freedom (columns) the agent has in each demonstration.
    """

    name: str
    dofs: int

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"Agent name must be a non-empty string, got {self.name!r}")
        if isinstance(self.dofs, bool) or not isinstance(self.dofs, (int, np.integer)):
            raise ValueError(f"Agent {self.name!r}: dofs must be an integer >= 1, "
                             f"got {self.dofs!r}")
        if self.dofs < 1:
            raise ValueError(f"Agent {self.name!r}: dofs must be an integer >= 1, "
                             f"got {self.dofs!r}")
        object.__setattr__(self, "dofs", int(self.dofs))


def check_agents(agents: Iterable[Agent]) -> tuple[Agent, ...]:
    """Validate a sequence of agents (at least two, unique names) and return it as a tuple."""
    agents = tuple(agents)
    for agent in agents:
        if not isinstance(agent, Agent):
            raise ValueError(f"agents must be mixip.Agent objects, got {agent!r}")
    if len(agents) < 2:
        raise ValueError(f"an interaction needs at least 2 agents, got {len(agents)}")
    names = [a.name for a in agents]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"agent names must be unique, got {', '.join(map(repr, dupes))} twice")
    return agents


def describe_agents(agents: Sequence[Agent]) -> str:
    """Return ``"leader (6) + follower (6)"`` for messages."""
    return " + ".join(f"{a.name} ({a.dofs})" for a in agents)


def normalised_phases(n_steps: int) -> np.ndarray:
    """Return the phases of ``n_steps`` evenly spaced samples, shape ``(n_steps,)``, in [0, 1]."""
    if n_steps == 1:
        return np.zeros(1)
    return np.linspace(0.0, 1.0, n_steps)


class DemonstrationSet(Sequence):
    """Demonstrations of one interaction, each of its own length.

    Parameters
    ----------
    trajectories : sequence of ndarray, shape (n_steps_i, n_dofs)
        One array per demonstration, columns ordered by agent. Copied; never modified.
    agents : sequence of Agent
        The agents, in column order.
    sources : sequence of str, optional
        Where each demonstration came from (file names), for messages.
    labels : sequence of int, optional
        Task label of each demonstration.
    rest_tolerance : float, optional
        The tolerance of :meth:`trim_rest` if the demonstrations were trimmed with it
        (kept so that a model fitted on them trims new recordings the same way).

    Notes
    -----
    Indexing returns a read-only view of one demonstration, shape ``(n_steps_i, n_dofs)``;
    ``labels`` is read-only too.
    """

    def __init__(self, trajectories: Sequence[np.ndarray], agents: Sequence[Agent], *,
                 sources: Sequence[str] | None = None,
                 labels: Sequence[int] | None = None,
                 rest_tolerance: float | None = None) -> None:
        self.agents = check_agents(agents)
        self.rest_tolerance = None if rest_tolerance is None else _check_tolerance(
            rest_tolerance)
        self.n_dofs = sum(a.dofs for a in self.agents)
        n = len(trajectories)
        self.sources = tuple(sources) if sources is not None else tuple(
            f"demonstration {i}" for i in range(n))
        if len(self.sources) != n:
            raise ValueError(f"got {len(self.sources)} sources for {n} demonstrations")
        if n < 1:
            raise DataError("need at least 1 demonstration, got 0")
        arrays = []
        for traj, source in zip(trajectories, self.sources, strict=True):
            arrays.append(self._check_one(traj, source))
        self._trajectories = tuple(arrays)
        self.labels = None if labels is None else _check_labels(labels, n)

    def _check_one(self, traj: np.ndarray, source: str) -> np.ndarray:
        try:
            raw = np.asarray(traj)
            complex_values = raw.dtype.kind == "c"  # float64 would drop the imaginary part
            if not complex_values:
                arr = np.array(raw, dtype=np.float64, copy=True)
        except (TypeError, ValueError) as exc:
            raise DataError(f"{source}: not a numeric array of shape (n_steps, "
                            f"{self.n_dofs}) ({exc})") from exc
        if complex_values:
            raise DataError(f"{source}: complex values (expected real numbers)")
        if arr.ndim == 1 and self.n_dofs == 1:
            arr = arr[:, None]
        if arr.ndim != 2:
            raise DataError(f"{source}: expected a 2-D array (n_steps, {self.n_dofs}), "
                            f"got shape {arr.shape}")
        if arr.shape[1] != self.n_dofs:
            raise DataError(f"{source} has {arr.shape[1]} columns, but the agents "
                            f"{describe_agents(self.agents)} need {self.n_dofs}")
        if arr.shape[0] < 2:
            noun = "row" if arr.shape[0] == 1 else "rows"
            raise DataError(f"{source} has {arr.shape[0]} {noun}; a demonstration needs >= 2")
        bad = ~np.isfinite(arr)
        if bad.any():
            row, col = (int(i) for i in np.argwhere(bad)[0])
            raise DataError(f"{source}, row {row + 1}, column {col + 1}: value is "
                            f"{arr[row, col]} (expected a finite number)")
        arr.setflags(write=False)
        # a view of a read-only array cannot be made writeable again (setflags refuses)
        return arr.view()

    def __len__(self) -> int:
        return len(self._trajectories)

    def __getitem__(self, index):  # noqa: D105
        if isinstance(index, slice):
            return self.subset(range(len(self))[index])
        return self._trajectories[self._index(index)]

    def _index(self, index: object) -> int:
        n = len(self._trajectories)
        if isinstance(index, bool) or not isinstance(index, numbers.Integral):
            raise TypeError(f"demonstration index must be an integer or a slice, "
                            f"got {index!r}")
        if not -n <= index < n:
            raise IndexError(f"demonstration index {index} is out of range for {n} "
                             f"demonstrations")
        return int(index)

    def __repr__(self) -> str:
        lengths = [len(t) for t in self._trajectories]
        return (f"DemonstrationSet({len(self)} demonstrations of {describe_agents(self.agents)}, "
                f"{min(lengths)}-{max(lengths)} steps)")

    @property
    def lengths(self) -> np.ndarray:
        """Number of steps of each demonstration, shape ``(n_demos,)``."""
        return np.array([len(t) for t in self._trajectories])

    def agent(self, name: str) -> Agent:
        """Return the agent called ``name`` (clear error naming the known agents)."""
        for a in self.agents:
            if a.name == name:
                return a
        known = ", ".join(repr(a.name) for a in self.agents)
        raise ValueError(f"unknown agent {name!r}; the agents are {known}")

    def columns(self, name: str) -> slice:
        """Column span of agent ``name`` in every demonstration."""
        start = 0
        for a in self.agents:
            if a.name == name:
                return slice(start, start + a.dofs)
            start += a.dofs
        self.agent(name)  # raises with the list of names
        raise AssertionError("unreachable")

    def phases(self, index: int) -> np.ndarray:
        """Phases of demonstration ``index``, shape ``(n_steps_i,)`` (thesis §3.1.2)."""
        return normalised_phases(len(self._trajectories[self._index(index)]))

    def subset(self, indices: Iterable[int]) -> DemonstrationSet:
        """Return a new set with the demonstrations at ``indices``."""
        idx = [self._index(i) for i in indices]
        labels = None if self.labels is None else self.labels[idx]
        return DemonstrationSet([self._trajectories[i] for i in idx], self.agents,
                                sources=[self.sources[i] for i in idx], labels=labels,
                                rest_tolerance=self.rest_tolerance)

    def trim_rest(self, tolerance: float) -> DemonstrationSet:
        """Drop leading and trailing rest rows of every demonstration.

        A leading row is at rest while it differs from the first row by at most
        ``tolerance`` in every column (likewise trailing rows against the last row). At
        least two rows are always kept. The last leading (first trailing) rest row is kept:
        the movement starts (ends) there.

        Parameters
        ----------
        tolerance : float
            Largest absolute change, in data units, still counted as rest.
        """
        tolerance = _check_tolerance(tolerance)
        trimmed = []
        for traj in self._trajectories:
            moving_from_start = np.any(np.abs(traj - traj[0]) > tolerance, axis=1)
            moving_to_end = np.any(np.abs(traj - traj[-1]) > tolerance, axis=1)
            first = int(np.argmax(moving_from_start)) if moving_from_start.any() else 0
            last = (len(traj) - 1 - int(np.argmax(moving_to_end[::-1]))
                    if moving_to_end.any() else len(traj) - 1)
            first = max(first - 1, 0)  # keep the last rest row: the movement starts there
            last = min(last + 1, len(traj) - 1)
            if last - first < 1:
                first, last = 0, len(traj) - 1
            trimmed.append(traj[first:last + 1])
        return DemonstrationSet(trimmed, self.agents, sources=self.sources, labels=self.labels,
                                rest_tolerance=tolerance)


def _check_tolerance(tolerance: Any) -> float:
    if (isinstance(tolerance, bool) or not isinstance(tolerance, numbers.Real)
            or not np.isfinite(tolerance) or tolerance < 0):
        raise ValueError(f"trim tolerance must be a finite number >= 0, got {tolerance!r}")
    return float(tolerance)


def _check_labels(labels: Sequence[int], n: int) -> np.ndarray:
    try:
        arr = np.array(labels)
    except (TypeError, ValueError):
        raise ValueError(f"expected {n} integer labels (one per demonstration), got "
                         f"{labels!r}") from None
    if arr.shape != (n,):
        raise ValueError(f"expected {n} labels (one per demonstration), got shape {arr.shape}")
    if arr.dtype.kind not in "iu":
        if arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
            arr = arr.astype(np.int64)
        else:
            raise ValueError(f"labels must be integers, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)  # always a copy: the caller's labels are never aliased
    arr.setflags(write=False)
    return arr
