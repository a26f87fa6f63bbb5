"""Loading demonstrations from folders of text files or from arrays."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .agents import Agent, DemonstrationSet, check_agents
from .errors import DataError

__all__ = ["load_demonstrations", "read_demonstration_file"]

_SUFFIXES = (".txt", ".csv")


def _natural_key(path: Path) -> list:
    return [int(tok) if tok.isdigit() else tok for tok in re.split(r"(\d+)", path.name)]


def read_demonstration_file(path: str | Path) -> np.ndarray:
    """Read one demonstration: ``.csv`` is comma separated, ``.txt`` whitespace separated.

    Parameters
    ----------
    path : str or Path
        The file. Blank lines and lines starting with ``#`` are skipped.

    Returns
    -------
    ndarray, shape (n_steps, n_columns)

    Raises
    ------
    DataError
        Naming the file and the row of a ragged row or a value that is not a number.
    """
    path = Path(path)
    delimiter = "," if path.suffix.lower() == ".csv" else None
    try:
        text = path.read_text()
    except UnicodeDecodeError as exc:
        raise DataError(f"file '{path}' is not a text file ({exc.reason})") from exc
    rows: list[list[float]] = []
    width = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = stripped.split(delimiter) if delimiter else stripped.split()
        try:
            values = [float(f) for f in fields]
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise DataError(f"file '{path}', row {lineno}: cannot read {bad.strip()!r} "
                            f"as a number") from None
        if width is None:
            width = len(values)
        elif len(values) != width:
            raise DataError(f"file '{path}', row {lineno}: expected {width} values "
                            f"(as in the first row), got {len(values)}")
        rows.append(values)
    if not rows:
        raise DataError(f"file '{path}' is empty (no data rows)")
    arr = np.array(rows, dtype=np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad)[0])
        lineno = _data_line_numbers(text)[row]
        raise DataError(f"file '{path}', row {lineno}, column {col + 1}: value is "
                        f"{arr[row, col]} (expected a finite number)")
    return arr


def _is_float(field: str) -> bool:
    try:
        float(field)
    except ValueError:
        return False
    return True


def _data_line_numbers(text: str) -> list[int]:
    return [i for i, line in enumerate(text.splitlines(), start=1)
            if line.strip() and not line.strip().startswith("#")]


def _files_in(folder: Path, prefix: str | None, start_index: int,
              count: int | None) -> list[Path]:
    if not folder.exists():
        raise DataError(f"demonstration folder '{folder}' does not exist")
    if not folder.is_dir():
        raise DataError(f"'{folder}' is not a folder (expected a folder of .txt/.csv files)")
    if prefix is None:
        files = sorted((p for p in folder.iterdir()
                        if p.is_file() and p.suffix.lower() in _SUFFIXES), key=_natural_key)
        if not files:
            raise DataError(f"no .txt or .csv files in folder '{folder}'")
        return files
    if count is None:
        raise ValueError("count is required with prefix (the number of numbered files)")
    files = []
    for index in range(start_index, start_index + count):
        candidates = [folder / f"{prefix}{index}{s}" for s in _SUFFIXES]
        found = [c for c in candidates if c.is_file()]
        if not found:
            raise DataError(f"missing demonstration file '{candidates[0].name}' (or .csv) in "
                            f"'{folder}' (files {prefix}{start_index}..{prefix}"
                            f"{start_index + count - 1} were asked for)")
        files.append(found[0])
    return files


def load_demonstrations(source: str | Path | Sequence[Any] | DemonstrationSet,
                        agents: Sequence[Agent], *, prefix: str | None = None,
                        start_index: int = 0, count: int | None = None,
                        labels: Sequence[int] | None = None,
                        trim_rest: float | None = None) -> DemonstrationSet:
    """Load demonstrations from a folder of text files or from a list of arrays.

    Parameters
    ----------
    source : str, Path, sequence of array_like or DemonstrationSet
        A folder of ``.txt`` (whitespace separated) or ``.csv`` (comma separated) files, one
        demonstration each, read in natural order (``demo_2`` before ``demo_10``); or a list
        of arrays of shape ``(n_steps_i, n_dofs)``.
    agents : sequence of Agent
        The agents in column order; their DOFs must add up to the number of columns.
    prefix : str, optional
        The thesis's numbered naming (§4.4.2): read ``{prefix}{i}.txt`` (or ``.csv``) for
        ``i`` in ``start_index .. start_index + count - 1``.
    start_index : int
        First index of the numbered files.
    count : int, optional
        Number of numbered files (required with ``prefix``).
    labels : sequence of int, optional
        Task label of each demonstration.
    trim_rest : float, optional
        When given, drop leading and trailing rest rows that differ from the first (last)
        row by at most this much in every column (recorded data often starts at rest).

    Returns
    -------
    DemonstrationSet

    Raises
    ------
    DataError
        A missing or empty folder, a ragged row, NaN/inf, a column count that does not match
        the agents, or fewer than two demonstrations; the message names the file and row.
    """
    agents = check_agents(agents)
    if isinstance(source, DemonstrationSet):
        demos = source
    elif isinstance(source, (str, Path)):
        files = _files_in(Path(source), prefix, start_index, count)
        demos = DemonstrationSet([read_demonstration_file(f) for f in files], agents,
                                 sources=[f"file '{f}'" for f in files], labels=labels)
    else:
        try:
            items = list(source)
        except TypeError:
            raise DataError(f"source must be a folder or a list of arrays, got "
                            f"{type(source).__name__}") from None
        demos = DemonstrationSet(items, agents, labels=labels)
    if tuple(demos.agents) != agents:
        raise DataError("the DemonstrationSet was built for other agents")
    if trim_rest is not None:
        demos = demos.trim_rest(trim_rest)
    return demos
