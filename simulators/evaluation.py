"""Closed-loop evaluation: a fitted model drives a scene's controlled arms through the loop."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from mixip.runtime import Loop
from mixip.validation import check_int, check_n_jobs

from .episodes import run_episodes, run_on_scene
from .recording import EVALUATE, episode_seeds

__all__ = ["evaluate", "run_episode"]


def run_episode(scene: Any, model: Any, seed: int, *, known_phase: bool = False,
                session_params: dict[str, Any] | None = None) -> dict[str, Any]:
    """One closed-loop episode: reset ``scene`` with ``seed`` and run the loop to its end.

    The observed agent follows its expert; :class:`mixip.runtime.Loop` at the scene's
    sample rate steps ``model.session(**session_params)`` on its sensor's readings and
    commands its robots, on the scene's simulated clock. The run ends when the episode is
    decided, at its time limit or at a halt.

    Returns
    -------
    dict
        ``seed``, ``task``, ``success``, ``reason``, ``time_to_completion`` (s, ``nan``
        unless successful), ``handover_distance`` (the taker's TCP to its grasp point when
        the giver lets go, m; ``nan`` when it never held the tool), ``dropped``, ``halts``,
        ``halt_reasons``, ``ticks``, ``simulated_s`` and ``wall_s``.
    """
    scene.reset(seed=seed)
    session = model.session(**(session_params or {}))
    loop = Loop(scene.sensor(known_phase=known_phase), session, scene.robots(),
                rate_hz=scene.sample_rate_hz, clock=scene.clock, sleep=scene.sleep)
    start = time.perf_counter()
    stats = loop.run()
    wall = time.perf_counter() - start
    session.close()
    outcome = scene.outcome
    fields = scene.info()
    distance = fields.get("handover_distance")
    return {
        "seed": seed, "task": fields.get("task"), "success": bool(outcome.success),
        "reason": outcome.reason or ("halted" if stats.halts else "time limit"),
        "time_to_completion": outcome.completed_at,
        "handover_distance": math.nan if distance is None else distance,
        "dropped": bool(fields.get("dropped", False)), "halts": stats.halts,
        "halt_reasons": list(stats.reasons), "ticks": stats.ticks,
        "simulated_s": scene.clock(), "wall_s": wall,
    }


def evaluate(scene: Any, model: Any, episodes: int = 20, *, seed: int = 0,
             known_phase: bool = False, session_params: dict[str, Any] | None = None,
             n_jobs: int | None = None, frame_every: float | None = None,
             progress: Callable[[int, int], None] | None = None,
             **scene_params: Any) -> dict[str, Any]:
    """Success rate and speed of ``model`` driving a scene's controlled agents.

    Parameters
    ----------
    scene : str or Scene
        A registered scene's name (built with ``scene_params`` and closed afterwards) or a
        scene.
    model : InteractionPrimitives
        Fitted on the scene's agents, the scene's observed agent observed.
    episodes : int
        Held-out episodes; their seeds are :func:`~mixip.simulators.episode_seeds`
        ``(seed, episodes, EVALUATE)``, a stream disjoint from the recordings'.
    seed : int
        The evaluation's seed.
    known_phase : bool
        Give the session the observed agent's true phase with every reading (for a model
        with ``phase="known"``); otherwise the model's phase estimator estimates it.
    session_params : dict, optional
        Keyword options of ``model.session``.
    n_jobs : int or None
        Parallel jobs (joblib) for a scene given by name, see
        :func:`~mixip.simulators.episodes.run_episodes`: ``None`` defers to
        ``joblib.parallel_config`` (serial by default, a Dask cluster under
        ``parallel_config(backend="dask")``), ``-1`` uses every core. Every number but the
        wall-clock ones is the same however the episodes run.
    progress : callable, optional
        Called as ``progress(done, episodes)`` after each episode (after each chunk when
        parallel).
    frame_every : float, optional
        Keep an RGB frame of every episode each ``frame_every`` simulated seconds
        (:meth:`Scene.capture <mixip.simulators.scene.Scene.capture>`): a scene given by
        name is then made with ``render_mode="rgb_array"``; a built scene must have it.

    Returns
    -------
    dict
        ``success_rate``; ``realtime_factor`` (simulated seconds per wall-clock second of one
        worker, physics and model together); ``control_rate_hz`` (loop ticks per wall-clock
        second of one worker); ``elapsed_s`` (wall-clock seconds of the whole evaluation);
        ``mean_handover_distance`` (m, over the episodes that have one); ``episodes`` (one
        row per episode, see :func:`run_episode`); ``seed`` and ``known_phase``; with
        ``frame_every``, ``frames``: per episode, its ``(t, image)`` frames.

    Raises
    ------
    ValueError
        When the model does not match the scene's agents, or a known-phase model is
        evaluated without the true phase.
    """
    episodes = check_int(episodes, "episodes", minimum=1)
    n_jobs = check_n_jobs(n_jobs)
    seeds = episode_seeds(seed, episodes, EVALUATE)
    work = partial(_episode, model=model, known_phase=known_phase,
                   session_params=session_params, frame_every=frame_every)
    started = time.perf_counter()
    if isinstance(scene, str):
        from . import make

        if frame_every is not None:
            scene_params = {**scene_params, "render_mode": "rgb_array"}
        built = make(scene, **scene_params)  # the name, parameters and model, checked first
        try:
            _check_model(built, model, known_phase)
        finally:
            built.close()
        rows = run_episodes(scene, scene_params, seeds, work, n_jobs=n_jobs, progress=progress)
    else:
        if scene_params:
            raise ValueError(f"scene parameters {sorted(scene_params)} need a scene name, not "
                             f"a built scene")
        if n_jobs not in (None, 1):
            raise ValueError(f"n_jobs={n_jobs} needs the scene's name (each worker builds its "
                             f"own scene), not a built scene")
        _check_model(scene, model, known_phase)
        rows = run_on_scene(scene, seeds, work, progress)
    elapsed = time.perf_counter() - started
    frames = [row.pop("frames") for row in rows] if frame_every is not None else None
    wall = sum(r["wall_s"] for r in rows)
    distances = [r["handover_distance"] for r in rows if not math.isnan(r["handover_distance"])]
    return {
        "success_rate": float(np.mean([r["success"] for r in rows])),
        "realtime_factor": sum(r["simulated_s"] for r in rows) / wall,
        "control_rate_hz": sum(r["ticks"] for r in rows) / wall,
        "mean_handover_distance": float(np.mean(distances)) if distances else math.nan,
        "elapsed_s": elapsed, "episodes": rows, "seed": seed,
        "known_phase": bool(known_phase),
        **({} if frame_every is None else {"frames": frames}),
    }


def _episode(scene: Any, seed: int, *, model: Any, known_phase: bool,
             session_params: dict[str, Any] | None,
             frame_every: float | None) -> dict[str, Any]:
    """:func:`run_episode` in the form :func:`run_episodes` calls; its frames in the row."""
    if frame_every is not None:
        scene.capture(frame_every)
    row = run_episode(scene, model, seed, known_phase=known_phase,
                      session_params=session_params)
    if frame_every is not None:
        row["frames"] = scene.frames()
        scene.capture(None)
    return row


def _check_model(scene: Any, model: Any, known_phase: bool) -> None:
    agents = getattr(model, "agents_", None)
    if agents is None:
        raise ValueError("the model is not fitted: fit it on the scene's recordings first")
    want = [(a.name, a.dofs) for a in scene.agents]
    got = [(a.name, a.dofs) for a in agents]
    if sorted(got) != sorted(want) or model.observed != scene.observed:
        hint = ""
        if getattr(scene, "space", None) is not None:
            hint = (f"; the scene's arms are in {scene.space!r} space: make it with the "
                    f"parameters its demonstrations were recorded with (space='task': TCP "
                    f"poses, 4 DOFs an arm; space='joint': 6 joints; mixip sim eval --param "
                    f"space=joint)")
        raise ValueError(f"the model's agents {got} (observed {model.observed!r}) do not match "
                         f"the scene's {want} (observed {scene.observed!r}){hint}")
    if model.phase == "known" and not known_phase:
        raise ValueError("the model estimates no phase (phase='known'): evaluate it with "
                         "known_phase=True, or fit it with phase='particle' or 'bip'")
