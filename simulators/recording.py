"""Recording expert demonstrations of a scene, and writing them as numbered text files.

Seeds: episode ``i`` of a run with seed ``s`` for purpose ``p`` (0 records, 1 evaluates)
is reset with the integer drawn from the ``i``-th child of
``numpy.random.SeedSequence([s, p])`` (:func:`episode_seeds`). Recording and evaluation
thus draw from independent streams: held-out episodes never repeat a recorded one (their
64-bit seeds collide with probability about ``n_record * n_evaluate / 2**64``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mixip.agents import Agent, DemonstrationSet
from mixip.loading import load_demonstrations
from mixip.validation import check_int

__all__ = ["EVALUATE", "RECORD", "ExpertFailed", "Recording", "episode_seeds",
           "expert_episode", "load_recording", "record", "write_recording"]

RECORD = 0
"""Purpose key of recorded episodes."""
EVALUATE = 1
"""Purpose key of held-out (evaluated) episodes."""
METADATA = "recording.json"
"""Name of a written recording's metadata file."""
PREFIX = "demo"
"""Stem of a written recording's numbered files (``demo0.txt``, ``demo1.txt``, ...)."""


def episode_seeds(seed: int, n: int, purpose: int = RECORD) -> list[int]:
    """The reset seeds of ``n`` episodes of a run with ``seed`` for ``purpose``.

    Parameters
    ----------
    seed : int
        The run's seed (>= 0).
    n : int
        Number of episodes.
    purpose : int
        :data:`RECORD` or :data:`EVALUATE` (any other integer names another stream).

    Returns
    -------
    list of int
        64-bit seeds, one per episode.
    """
    children = np.random.SeedSequence([int(seed), int(purpose)]).spawn(int(n))
    return [int(child.generate_state(1, np.uint64)[0]) for child in children]


class ExpertFailed(RuntimeError):
    """A scene's scripted expert failed an episode.

    Attributes
    ----------
    seed : int
        The episode's reset seed.
    reason : str
        The scene's outcome (``"time limit"`` when the episode ran out of time).
    """

    def __init__(self, seed: int, reason: str) -> None:
        super().__init__(f"the expert failed the episode of seed {seed}: {reason}")
        self.seed = int(seed)
        self.reason = reason


class Recording(DemonstrationSet):
    """Demonstrations recorded in a scene, with where they came from.

    Parameters
    ----------
    trajectories, agents, labels
        As for :class:`~mixip.DemonstrationSet`.
    scene : str
        The scene's name.
    seed : int or None
        The recording's seed (``None`` when unknown).
    rate_hz : float
        Samples per second.
    tasks : sequence of int
        The task (tool) of each demonstration.
    seeds : sequence of int
        The reset seed of each demonstration's episode.
    params : dict
        The scene's parameters.
    failed : sequence of (int, str)
        The episodes the expert failed, as ``(seed, reason)``, in the order of the seed
        stream; :func:`record` recorded the stream's next episodes instead.
    """

    def __init__(self, trajectories: Sequence[np.ndarray], agents: Sequence[Agent], *,
                 scene: str, seed: int | None, rate_hz: float, tasks: Sequence[int],
                 seeds: Sequence[int], params: dict[str, Any] | None = None,
                 sources: Sequence[str] | None = None,
                 labels: Sequence[int] | None = None,
                 failed: Sequence[tuple[int, str]] = ()) -> None:
        super().__init__(trajectories, agents, sources=sources, labels=labels)
        self.scene = scene
        self.seed = seed
        self.rate_hz = float(rate_hz)
        self.tasks = tuple(int(t) for t in tasks)
        self.seeds = tuple(int(s) for s in seeds)
        self.params = dict(params or {})
        self.failed = tuple((int(s), str(r)) for s, r in failed)


def record(name: str, n: int = 60, *, seed: int = 0, labels: bool = False,
           n_jobs: int | None = None, progress: Callable[[int, int], None] | None = None,
           max_failures: int | None = None, **scene_params: Any) -> Recording:
    """Record ``n`` expert episodes of the registered scene ``name``.

    Each episode runs the scripted experts of all agents from the reset to the end of the
    expert's movement (:attr:`Scene.duration`); every sample period (50 Hz) the agents'
    DOFs are recorded (their joint positions, with the scene's sensor noise, or in the
    handover scenes' task space their TCPs' positions and yaws at those joints).

    Parameters
    ----------
    name : str
        A registered scene (:func:`mixip.simulators.names`).
    n : int
        Number of demonstrations.
    seed : int
        The recording's seed (see :func:`episode_seeds`, purpose :data:`RECORD`).
    labels : bool
        Give the set the task of every demonstration as its labels (a model fitted on it
        then uses them; leave ``False`` to learn the tasks without labels).
    n_jobs : int or None
        Parallel jobs (joblib), see :func:`~mixip.simulators.episodes.run_episodes`: ``None``
        defers to ``joblib.parallel_config`` (serial by default, a Dask cluster under
        ``parallel_config(backend="dask")``), ``-1`` uses every core. The recording is the
        same, bit for bit, however it runs.
    progress : callable, optional
        Called as ``progress(done, n)`` after each episode (after each chunk of episodes when
        parallel).
    max_failures : int, optional
        How many failed expert episodes to tolerate (>= 0; default ``max(3, n // 10)``). An
        episode the expert fails (a scripted expert is not perfect: ``brigade``'s fails
        about 2 in 100) is left out and the seed stream's next episode recorded instead,
        so the recording is still the same however it runs; the failures are listed in
        :attr:`Recording.failed`.
    **scene_params
        Passed to the scene's factory.

    Returns
    -------
    Recording
        ``n`` demonstrations of shape ``(n_steps_i, D)``, columns ordered by agent (observed
        first).

    Raises
    ------
    RuntimeError
        When the expert fails more than ``max_failures`` episodes (naming the first).
    """
    from . import make
    from .episodes import run_episodes

    n = check_int(n, "n", minimum=1)
    limit = max(3, n // 10) if max_failures is None else check_int(
        max_failures, "max_failures", minimum=0)
    scene = make(name, **scene_params)  # checks the name and parameters before any episode
    try:
        agents, rate = scene.agents, scene.sample_rate_hz
    finally:
        scene.close()
    kept: list[tuple[int, np.ndarray, int]] = []
    failed: list[tuple[int, str]] = []
    drawn = 0                                   # episodes of the seed stream run so far
    while len(kept) < n:
        batch = episode_seeds(seed, drawn + n - len(kept), RECORD)[drawn:]
        drawn += len(batch)
        done = len(kept)
        report = None if progress is None else (
            lambda i, _total, done=done: progress(min(done + i, n), n))
        for s, (samples, outcome) in zip(batch, run_episodes(
                name, scene_params, batch, _recorded_episode, n_jobs=n_jobs, progress=report),
                strict=True):
            if samples is None:
                failed.append((s, outcome))
            else:
                kept.append((s, samples, outcome))
        if len(failed) > limit:
            first, why = failed[0]
            raise RuntimeError(
                f"the expert of {name} failed {len(failed)} of {drawn} episodes, more than "
                f"max_failures={limit} (the first, seed {first}: {why})")
    seeds = [s for s, _, _ in kept]
    tasks = [task for _, _, task in kept]
    return Recording([samples for _, samples, _ in kept], agents, scene=name, seed=seed,
                     rate_hz=rate, tasks=tasks, seeds=seeds, params=scene_params,
                     sources=[f"{name} episode {s}" for s in seeds],
                     labels=tasks if labels else None, failed=failed)


def _recorded_episode(scene: Any, seed: int) -> tuple[np.ndarray | None, Any]:
    """One expert episode's samples and its task, or ``None`` and why the expert failed."""
    try:
        samples = expert_episode(scene, seed)
    except ExpertFailed as failure:
        return None, failure.reason
    return samples, int(scene.episode["task"])


def expert_episode(scene: Any, seed: int) -> np.ndarray:
    """Run one expert episode of ``scene`` reset with ``seed``; its samples, ``(n_steps, D)``.

    Raises
    ------
    ExpertFailed
        When the expert fails.
    """
    scene.reset(seed=seed)
    # on to the end of the expert's movement even when success is decided earlier: the
    # recording then spans [0, duration], the span the scene's true phase t / duration
    # normalises (a recording cut at the success time put every phase of a closed-loop
    # run about 6 % ahead of the same moment in the demonstrations)
    outcome = scene.outcome
    while scene.clock() < scene.duration - 1e-9 or not outcome.done:
        if (outcome.done and not outcome.success) or scene.clock() >= scene.time_limit:
            break
        scene.step(scene.expert_action())
    if not outcome.success:
        raise ExpertFailed(seed, scene.outcome.reason or "time limit")
    times, samples = scene.samples()
    return samples[times <= scene.duration + 1e-9]


def write_recording(demos: DemonstrationSet, folder: str | Path, *,
                    scene: str | None = None, seed: int | None = None,
                    rate_hz: float | None = None) -> Path:
    """Write ``demos`` as numbered text files plus their metadata into ``folder``.

    One ``demo<i>.txt`` per demonstration (``i`` from 0; whitespace separated, 17
    significant digits, so values read back bit for bit, e.g. by
    ``mixip.load_demonstrations(folder, agents)``), and ``recording.json`` with the agents'
    names and DOFs, the rate, the scene, the seed, the tasks and the episode seeds.

    Parameters
    ----------
    demos : DemonstrationSet
        The demonstrations (a :class:`Recording` supplies the metadata).
    folder : str or Path
        Created if missing; existing ``demo<i>.txt`` files are overwritten.
    scene, seed, rate_hz : optional
        Metadata for a set that is not a :class:`Recording` (or to override it).

    Returns
    -------
    Path
        The metadata file.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for i, trajectory in enumerate(demos):
        np.savetxt(folder / f"{PREFIX}{i}.txt", trajectory, fmt="%.17g")
    meta = {
        "agents": [{"name": a.name, "dofs": a.dofs} for a in demos.agents],
        "observed": demos.agents[0].name,
        "rate_hz": rate_hz if rate_hz is not None else getattr(demos, "rate_hz", None),
        "scene": scene if scene is not None else getattr(demos, "scene", None),
        "seed": seed if seed is not None else getattr(demos, "seed", None),
        "count": len(demos),
        "prefix": PREFIX,
        "tasks": list(getattr(demos, "tasks", ())),
        "episode_seeds": [str(s) for s in getattr(demos, "seeds", ())],
        "failed_episodes": [{"seed": str(s), "reason": r}
                            for s, r in getattr(demos, "failed", ())],
        "params": getattr(demos, "params", {}),
    }
    path = folder / METADATA
    path.write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return path


def load_recording(folder: str | Path) -> DemonstrationSet:
    """Read a folder written by :func:`write_recording`, agents from its metadata.

    Returns
    -------
    DemonstrationSet
        The demonstrations in file order, without labels (the metadata's ``tasks`` has
        them).
    """
    folder = Path(folder)
    meta = json.loads((folder / METADATA).read_text(encoding="utf-8"))
    agents = [Agent(a["name"], a["dofs"]) for a in meta["agents"]]
    return load_demonstrations(folder, agents, prefix=meta["prefix"], count=meta["count"])
