"""Running many episodes of a scene: serially, on joblib workers or on a Dask cluster.

:func:`run_episodes` cuts the episodes' seeds into contiguous chunks, builds the scene once
per chunk (a pybullet client per worker), runs each episode of the chunk and hands back the
results in the order of the seeds. Every episode is reset with its own seed and a reset
rebuilds the world (``resetSimulation``), so an episode's result does not depend on which
chunk, worker or machine ran it: serial and parallel runs give identical results.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from mixip.validation import check_n_jobs

__all__ = ["run_episodes", "run_on_scene"]

CHUNKS_PER_WORKER = 4
"""Chunks per worker: enough to balance uneven episodes, few enough to build few scenes."""


def run_on_scene(scene: Any, seeds: Sequence[int], work: Callable[[Any, int], Any],
                 progress: Callable[[int, int], None] | None = None) -> list[Any]:
    """``work(scene, seed)`` for every seed in turn on one built ``scene``.

    ``progress(done, len(seeds))`` is called after every episode.
    """
    results = []
    for seed in seeds:
        results.append(work(scene, seed))
        if progress is not None:
            progress(len(results), len(seeds))
    return results


def _chunk(name: str, scene_params: dict[str, Any], seeds: Sequence[int],
           work: Callable[[Any, int], Any],
           progress: Callable[[int, int], None] | None = None) -> list[Any]:
    """Build scene ``name``, run ``work(scene, seed)`` for every seed, close the scene."""
    from . import make

    scene = make(name, **scene_params)
    try:
        return run_on_scene(scene, seeds, work, progress)
    finally:
        scene.close()


def run_episodes(name: str, scene_params: dict[str, Any], seeds: Sequence[int],
                 work: Callable[[Any, int], Any], *, n_jobs: int | None = None,
                 progress: Callable[[int, int], None] | None = None) -> list[Any]:
    """``work(scene, seed)`` for every seed, on a scene ``name`` built with ``scene_params``.

    Parameters
    ----------
    name : str
        A registered scene.
    scene_params : dict
        Keyword options of the scene's factory.
    seeds : sequence of int
        One reset seed per episode.
    work : callable
        ``work(scene, seed) -> result``; it must be picklable (a module-level function or a
        ``functools.partial`` of one) when the episodes run in other processes.
    n_jobs : int or None
        joblib's ``n_jobs``: ``None`` defers to ``joblib.parallel_config`` (serial by default;
        under ``parallel_config(backend="dask")`` the chunks run on the Dask cluster), ``-1``
        uses every core. Serial runs need no joblib.
    progress : callable, optional
        Called as ``progress(done, len(seeds))``: after every episode when serial, after
        every chunk otherwise.

    Returns
    -------
    list
        The results, in the order of ``seeds``.
    """
    seeds = list(seeds)
    workers = _workers(check_n_jobs(n_jobs))
    if workers == 1:
        return _chunk(name, scene_params, seeds, work, progress)
    from joblib import Parallel, delayed

    n_chunks = min(len(seeds), CHUNKS_PER_WORKER * workers)
    bounds = [round(i * len(seeds) / n_chunks) for i in range(n_chunks + 1)]
    chunks = [seeds[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    results = []
    for part in Parallel(n_jobs=n_jobs, return_as="generator")(
            delayed(_chunk)(name, scene_params, chunk, work) for chunk in chunks):
        results.extend(part)
        if progress is not None:
            progress(len(results), len(seeds))
    return results


def _workers(n_jobs: int | None) -> int:
    """How many workers joblib would use (1 without joblib when ``n_jobs`` is ``None``/1)."""
    if n_jobs == 1:
        return 1
    try:
        from joblib import effective_n_jobs
    except ImportError:
        if n_jobs is None:
            return 1
        raise ImportError("n_jobs other than 1 needs joblib: pip install joblib") from None
    return max(1, int(effective_n_jobs(n_jobs)))
