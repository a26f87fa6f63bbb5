"""``mixip bench --plots``: the mixture estimators against the number of components ``K``.

The reference thesis plots, against the number of clusters, the distance between the
predicted and the true trajectory (its figure 6.1), the task success ratio (figure 6.4) and
the cost of the cluster assignment (figure 6.7). :func:`sweep_components` measures the same
three things for registered mixture estimators (by default ``"gmm"`` and ``"mppca"``, built
by name through the registry) on the multi-task synthetic handover with 3 and 5 tasks
(DESIGN §4), fitted without labels with ``mixture_params={"n_components": K}``:

- **prediction error**: RMSE of the controlled agent's predicted trajectory (soft
  prediction, the whole movement) against the truth, after ``fraction`` of the observed
  agent's movement, averaged over held-out demonstrations;
- **task recognition accuracy**: each component stands for the task of most of the training
  demonstrations whose weights it explains best (eq. 3.29, test labels are never used); a
  held-out demonstration is recognised when its most probable component after ``fraction``
  observed (eq. 3.34) stands for its task;
- **time**: the fit (weights, mixture, regression) and one sequential update of the online
  filter over all ``K`` components (eq. 3.17-3.19 plus the component log-likelihoods), each
  the fastest of repeated runs.

The curves are about how the cost grows with ``K``, which other processes on a shared
machine hide: they only ever add time, so the fastest run (not the median, as in the
benchmark table) is reported, and everything runs with BLAS and OpenMP limited to one thread
(through threadpoolctl when installed, as it is with scikit-learn). Multi-threaded BLAS on a
busy machine made the same fits 2-10 times slower, erratically.

:func:`write_plots` writes the figures and their numbers into a folder. It only ever
replaces files it wrote itself (recognised by a mark in the PNG metadata and in the JSON
file) and refuses to touch any other file of the same name.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..agents import DemonstrationSet
from ..datasets import synthetic_handover
from ..gaussian import cholesky
from ..model import InteractionPrimitives
from ..validation import check_int, check_n_jobs
from . import median_time

__all__ = ["SweepSettings", "KSweep", "FULL", "QUICK", "FIGURES", "DATA_FILE",
           "sweep_components", "plot_sweeps", "prepare_plot_dir", "check_plots", "write_plots",
           "format_sweeps", "save_marked_figure", "write_sweep_data"]

#: The files :func:`write_plots` writes, by figure: the thesis's figures 6.1, 6.4 and 6.7
#: and all three side by side.
FIGURES = {"rmse": "mixip-k-rmse.png", "accuracy": "mixip-k-accuracy.png",
           "time": "mixip-k-time.png", "overview": "mixip-k-overview.png"}
#: The numbers behind the figures (JSON).
DATA_FILE = "mixip-k-sweep.json"
_MARK = "mixip bench --plots"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class SweepSettings:
    """What :func:`sweep_components` measures.

    Attributes
    ----------
    mixtures : tuple of str
        Registered mixture estimators (they must accept ``n_components``).
    n_tasks : tuple of int
        Task counts of the synthetic handover.
    ks : tuple of int
        Numbers of components, increasing.
    train_per_task, test_per_task : int
        Training and held-out demonstrations per task.
    n_basis : int
        Basis functions per DOF.
    fraction : float
        Fraction of the observed agent's movement seen before predicting, in (0, 1].
    fit_repeats : int
        Fits timed per point (the fastest is reported).
    seed : int
        Seed of the data and of the estimators.
    """

    mixtures: tuple[str, ...] = ("gmm", "mppca")
    n_tasks: tuple[int, ...] = (3, 5)
    ks: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 8)
    train_per_task: int = 20
    test_per_task: int = 10
    n_basis: int = 15
    fraction: float = 0.3
    fit_repeats: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.mixtures or not all(isinstance(m, str) and m for m in self.mixtures):
            raise ValueError(f"mixtures must be a non-empty tuple of registered names, got "
                             f"{self.mixtures!r}")
        if not self.n_tasks:
            raise ValueError("n_tasks must name at least one task count, got ()")
        for n in self.n_tasks:
            check_int(n, "n_tasks entries", minimum=1)
        if not self.ks:
            raise ValueError("ks must name at least one number of components, got ()")
        for k in self.ks:
            check_int(k, "ks entries", minimum=1)
        if list(self.ks) != sorted(set(self.ks)):
            raise ValueError(f"ks must be strictly increasing, got {self.ks!r}")
        check_int(self.train_per_task, "train_per_task", minimum=2)
        check_int(self.test_per_task, "test_per_task", minimum=1)
        check_int(self.n_basis, "n_basis", minimum=2)
        check_int(self.fit_repeats, "fit_repeats", minimum=1)
        check_int(self.seed, "seed", minimum=0)
        if not 0 < self.fraction <= 1:
            raise ValueError(f"fraction must be in (0, 1], got {self.fraction!r}")
        smallest = self.train_per_task * min(self.n_tasks)
        if max(self.ks) > smallest:
            raise ValueError(f"ks must not exceed the smallest training set ({smallest} "
                             f"demonstrations), got K = {max(self.ks)}")


#: Settings of ``mixip bench --plots`` (about 25 s).
FULL = SweepSettings()
#: Settings of ``mixip bench --plots --quick`` (about 10 s).
QUICK = SweepSettings(ks=(1, 2, 3, 5, 8), test_per_task=6)


@dataclass(frozen=True)
class KSweep:
    """One estimator on one task count, measured at every ``K``.

    Attributes
    ----------
    mixture : str
        Registered name of the estimator.
    n_tasks : int
        Tasks of the synthetic handover.
    fraction : float
        Fraction of the observed movement seen before predicting.
    ks : ndarray, shape (n_k,)
        Numbers of components.
    rmse : ndarray, shape (n_k,)
        Mean RMSE (rad) of the controlled agent's predicted trajectory.
    accuracy : ndarray, shape (n_k,)
        Task recognition accuracy in [0, 1].
    fit_time : ndarray, shape (n_k,)
        Seconds of one fit (fastest of ``fit_repeats``).
    update_time : ndarray, shape (n_k,)
        Seconds of one sequential update over all components (fastest of the repeats).
    """

    mixture: str
    n_tasks: int
    fraction: float
    ks: np.ndarray
    rmse: np.ndarray
    accuracy: np.ndarray
    fit_time: np.ndarray
    update_time: np.ndarray

    def as_dict(self) -> dict:
        """JSON-friendly form (lists instead of arrays)."""
        return {key: value.tolist() if isinstance(value, np.ndarray) else value
                for key, value in asdict(self).items()}


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    """Limit BLAS and OpenMP to one thread while measuring (a no-op without threadpoolctl)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(limits=1):
        yield


def _assign(model: InteractionPrimitives) -> np.ndarray:
    """Most probable component of each training weight vector (eq. 3.29), shape (n_demos,)."""
    mix = model.mixture_
    w = model.weights_
    scores = np.empty((w.shape[0], mix.n_components))
    for k in range(mix.n_components):
        chol = cholesky(mix.covariances[k], "component covariance")
        u = np.linalg.solve(chol, (w - mix.means[k]).T)
        # a component holding one demonstration can have a near-zero covariance: the other
        # demonstrations' distances overflow to inf and it explains only its own, as it should
        with np.errstate(over="ignore"):
            scores[:, k] = (np.log(mix.weights[k]) - np.log(np.diag(chol)).sum()
                            - 0.5 * np.sum(u * u, axis=0))
    return np.argmax(scores, axis=1)


def _component_tasks(model: InteractionPrimitives, labels: np.ndarray) -> np.ndarray:
    """Task each component stands for (majority of its training demos; -1 if it has none)."""
    assigned = _assign(model)
    tasks = np.full(model.mixture_.n_components, -1)
    for k in np.unique(assigned):
        tasks[k] = int(np.argmax(np.bincount(labels[assigned == k])))
    return tasks


def _fit(settings: SweepSettings, mixture: str, k: int,
         demos: DemonstrationSet) -> InteractionPrimitives:
    return InteractionPrimitives(observed="leader", n_basis=settings.n_basis, mixture=mixture,
                                 mixture_params={"n_components": k},
                                 random_state=settings.seed).fit(demos)


def _warm_up(settings: SweepSettings, demos: DemonstrationSet) -> None:
    """Fit each estimator once untimed, so lazy imports are not charged to one ``K``."""
    for mixture in settings.mixtures:
        try:
            _fit(settings, mixture, 2, demos)
        except ImportError as exc:
            raise RuntimeError(f"mixture {mixture!r} needs an optional dependency that is not "
                               f"installed ({exc}); pip install 'mixip[mixtures]'") from exc


def sweep_components(settings: SweepSettings = FULL, *, repeats: int = 7,
                     say: Callable[[str], None] = lambda _m: None,
                     n_jobs: int | None = 1) -> list[KSweep]:
    """Measure prediction error, task recognition and time against ``K``.

    Parameters
    ----------
    settings : SweepSettings
        Estimators, task counts, ``K`` values and data sizes.
    repeats : int
        Timing repeats of the sequential update (the fastest is reported).
    say : callable
        Called with a line of progress before each estimator and task count (serial), or
        once with the number of points (parallel).
    n_jobs : int or None, default 1
        Points ``(estimator, task count, K)`` measured in parallel through joblib: ``None``
        defers to ``joblib.parallel_config`` (a Dask cluster under
        ``parallel_config(backend="dask")``), ``-1`` uses every core. The errors and
        accuracies are the same however the points run; the times are each worker's (one
        BLAS thread each), and workers that share cores slow each other down.

    Returns
    -------
    list of KSweep
        One per estimator and task count, estimators outermost.
    """
    repeats = check_int(repeats, "repeats", minimum=1)
    n_jobs = check_n_jobs(n_jobs)
    data = {}
    for n in settings.n_tasks:
        train = synthetic_handover(settings.train_per_task * n, n_tasks=n,
                                   rng=settings.seed + n)
        demos = train.demonstrations()
        test = synthetic_handover(settings.test_per_task * n, n_tasks=n,
                                  rng=settings.seed + 100 + n)
        # without labels: the estimators must find the tasks themselves
        data[n] = _Problem(DemonstrationSet(list(demos), demos.agents), train.labels,
                           *_held_out(settings, test))
    points = [(mixture, n, k) for mixture in settings.mixtures for n in settings.n_tasks
              for k in settings.ks]
    if n_jobs == 1:
        # the warm-up loads the estimators' libraries: threadpoolctl limits only loaded pools
        _warm_up(settings, data[settings.n_tasks[0]].demos)
        measured = []
        with _one_thread():
            for mixture, n, k in points:
                if k == settings.ks[0]:
                    say(f"K sweep: {mixture} on the {n}-task handover, K = "
                        f"{', '.join(map(str, settings.ks))}")
                measured.append(_point(settings, mixture, k, data[n], repeats))
    else:
        from joblib import Parallel, delayed

        say(f"K sweep: {len(points)} points of {', '.join(settings.mixtures)} on joblib "
            f"workers")
        measured = Parallel(n_jobs=n_jobs)(
            delayed(_worker_point)(settings, mixture, k, data[n], repeats)
            for mixture, n, k in points)
    sweeps = []
    per_sweep = len(settings.ks)
    for i in range(0, len(points), per_sweep):
        mixture, n, _ = points[i]
        rmse, accuracy, fit_time, update_time = (np.array(column) for column in
                                                 zip(*measured[i:i + per_sweep], strict=True))
        sweeps.append(KSweep(mixture, n, settings.fraction, np.array(settings.ks), rmse,
                             accuracy, fit_time, update_time))
    return sweeps


@dataclass(frozen=True)
class _Problem:
    """One task count's training set and its held-out prefixes."""

    demos: DemonstrationSet
    labels: np.ndarray
    prefixes: list
    test_labels: np.ndarray
    reading: np.ndarray


def _held_out(settings: SweepSettings, test) -> tuple[list, np.ndarray, np.ndarray]:
    """Held-out prefixes ``(rows, seen phases, phases, truth)``, labels and one reading."""
    held_out = test.demonstrations()
    obs, ctl = held_out.columns("leader"), held_out.columns("follower")
    prefixes = []
    for i, traj in enumerate(held_out):
        phases = held_out.phases(i)
        seen = max(1, int(round(settings.fraction * len(traj))))
        prefixes.append((traj[:seen, obs], phases[:seen], phases, traj[:, ctl]))
    first = held_out[0]
    reading = first[min(len(first) - 1, int(settings.fraction * len(first))), obs]
    return prefixes, np.asarray(test.labels), reading


def _worker_point(settings: SweepSettings, mixture: str, k: int, problem: _Problem,
                  repeats: int) -> tuple[float, float, float, float]:
    """:func:`_point` on a worker: one untimed fit first (its imports), one BLAS thread."""
    _fit(settings, mixture, k, problem.demos)
    with _one_thread():
        return _point(settings, mixture, k, problem, repeats)


def _point(settings: SweepSettings, mixture: str, k: int, problem: _Problem,
           repeats: int) -> tuple[float, float, float, float]:
    """RMSE, recognition accuracy, fit time and update time of one estimator at one ``K``."""
    times = []
    for _ in range(settings.fit_repeats):
        t0 = time.perf_counter()
        model = _fit(settings, mixture, k, problem.demos)
        times.append(time.perf_counter() - t0)
    tasks = _component_tasks(model, problem.labels)
    errors, hits = [], 0
    for (rows, seen_phases, phases, truth), label in zip(problem.prefixes, problem.test_labels,
                                                          strict=True):
        pred = model.predict(rows, phases=seen_phases, at=phases)
        errors.append(np.sqrt(np.mean((pred.mean - truth) ** 2)))
        hits += int(tasks[pred.component] == label)
    phi = model.basis_(np.array([settings.fraction]))[0]
    prior, alpha, z = model.observed_prior_, model.observation_noise_, problem.reading
    update = min(median_time(          # one auto-sized loop per call
        lambda p=prior, f=phi, a=alpha: p.condition_reading(f, z, a), repeats=1)
        for _ in range(repeats))
    return float(np.mean(errors)), hits / len(problem.prefixes), min(times), update


def format_sweeps(sweeps: Sequence[KSweep]) -> str:
    """The measurements as an aligned text table, one line per estimator, task count and K."""
    head = (f"{'mixture':<8} {'tasks':>5} {'K':>3} {'RMSE [rad]':>10} {'accuracy':>9} "
            f"{'fit [ms]':>9} {'update [us]':>11}")
    lines = [head, "-" * len(head)]
    for s in sweeps:
        for i, k in enumerate(s.ks):
            lines.append(f"{s.mixture:<8} {s.n_tasks:>5} {k:>3} {s.rmse[i]:>10.4f} "
                         f"{s.accuracy[i]:>9.0%} {s.fit_time[i] * 1e3:>9.1f} "
                         f"{s.update_time[i] * 1e6:>11.1f}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------- files
def _png_software(path: Path) -> str | None:
    """The ``Software`` text of a PNG file, ``None`` if it is no PNG or has none."""
    data = path.read_bytes()
    if not data.startswith(_PNG_SIGNATURE):
        return None
    i = len(_PNG_SIGNATURE)
    while i + 8 <= len(data):
        size = int.from_bytes(data[i:i + 4], "big")
        kind = data[i + 4:i + 8]
        if kind in (b"IDAT", b"IEND"):
            return None
        if kind == b"tEXt":
            key, _, text = data[i + 8:i + 8 + size].partition(b"\x00")
            if key == b"Software":
                return text.decode("latin-1")
        i += 12 + size
    return None


def _is_ours(path: Path) -> bool:
    if path.suffix == ".png":
        return _png_software(path) == _MARK
    try:
        content = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(content, dict) and content.get("written_by") == _MARK


def prepare_plot_dir(out_dir: str | Path, names: Sequence[str] | None = None) -> Path:
    """Check (and create) the folder for :func:`write_plots`.

    The folder is created if missing; its parent must exist. Files named like ``names``
    (default: :data:`FIGURES` and :data:`DATA_FILE`) may be replaced only if an earlier run
    wrote them.

    Returns
    -------
    Path
        The folder.

    Raises
    ------
    FileNotFoundError
        When the folder is missing and so is its parent.
    FileExistsError
        When ``out_dir`` is a file, or holds a file of one of our names that we did not write.
    ValueError
        When the folder cannot be created.
    """
    folder = Path(out_dir)
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"--plots expects a folder, but '{folder}' is a file")
    if not folder.exists():
        if not folder.absolute().parent.is_dir():
            raise FileNotFoundError(f"--plots folder '{folder}' cannot be created: its parent "
                                    f"'{folder.absolute().parent}' does not exist")
        try:
            folder.mkdir()
        except OSError as exc:
            raise ValueError(f"--plots folder '{folder}' cannot be created: "
                             f"{exc.strerror}") from exc
    for name in names if names is not None else (*FIGURES.values(), DATA_FILE):
        path = folder / name
        if path.exists() and not (path.is_file() and _is_ours(path)):
            raise FileExistsError(f"'{path}' exists and was not written by {_MARK}; move it "
                                  f"away or choose another folder")
    return folder


def save_marked_figure(fig: Any, path: Path, dpi: int) -> None:
    """Save the matplotlib figure ``fig`` as a PNG marked as written by ``mixip bench --plots``.

    Only so marked files are ever replaced (:func:`prepare_plot_dir`).
    """
    fig.savefig(path, dpi=dpi, metadata={"Software": _MARK})


def write_sweep_data(path: Path, settings: Any, sweeps: Sequence[Any]) -> None:
    """Write a sweep's ``settings`` (a dataclass) and ``sweeps`` (each ``as_dict()``) as JSON.

    Marked as written by ``mixip bench --plots``, like :func:`save_marked_figure`'s figures.
    """
    path.write_text(json.dumps({"written_by": _MARK, "settings": asdict(settings),
                                "sweeps": [s.as_dict() for s in sweeps]}, indent=2) + "\n",
                    encoding="utf-8")


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise RuntimeError("--plots needs matplotlib: pip install 'mixip[plot]'") from exc
    return plt


def plot_sweeps(sweeps: Sequence[KSweep], out_dir: str | Path) -> list[Path]:
    """Write the figures of :data:`FIGURES` into ``out_dir`` (checked first).

    Parameters
    ----------
    sweeps : sequence of KSweep
        From :func:`sweep_components`.
    out_dir : str or Path
        Folder, see :func:`prepare_plot_dir`.

    Returns
    -------
    list of Path
        The files written, in the order of :data:`FIGURES`.
    """
    if not sweeps:
        raise ValueError("plot_sweeps needs at least one KSweep, got none")
    folder = prepare_plot_dir(out_dir)
    plt = _pyplot()
    from ..plotting import plot_component_sweep

    fraction = f"{sweeps[0].fraction:.0%} of the leader observed"
    layouts = {"rmse": ([["rmse"]], f"prediction error vs K ({fraction})"),
               "accuracy": ([["accuracy"]], f"task recognition vs K ({fraction})"),
               "time": ([["fit_time", "update_time"]], "time vs K"),
               "overview": ([["rmse", "accuracy"], ["fit_time", "update_time"]],
                            f"mixtures vs number of components ({fraction})")}
    paths = []
    for key, name in FIGURES.items():
        grid, title = layouts[key]
        fig = plot_component_sweep(sweeps, grid, title=f"mixip: {title}")
        path = folder / name
        save_marked_figure(fig, path, 90)
        plt.close(fig)
        paths.append(path)
    return paths


def check_plots(out_dir: str | Path, names: Sequence[str] | None = None) -> Path:
    """Check that the plots can be written before measuring anything.

    The folder is checked (and created) by :func:`prepare_plot_dir` for the files ``names``,
    and matplotlib must be installed.

    Returns
    -------
    Path
        The folder.

    Raises
    ------
    RuntimeError
        When matplotlib is missing; see :func:`prepare_plot_dir` for the folder's errors.
    """
    folder = prepare_plot_dir(out_dir, names)
    _pyplot()
    return folder


def write_plots(out_dir: str | Path, *, quick: bool = False, repeats: int = 7,
                say: Callable[[str], None] = lambda _m: None, n_jobs: int | None = 1
                ) -> tuple[list[KSweep], list[Path]]:
    """Measure the sweep and write its figures and numbers into ``out_dir``.

    The folder and matplotlib are checked before anything is measured (:func:`check_plots`).

    Parameters
    ----------
    out_dir : str or Path
        Folder for the files of :data:`FIGURES` and :data:`DATA_FILE`.
    quick : bool
        Use :data:`QUICK` instead of :data:`FULL`, with 3 timing repeats.
    repeats : int
        Timing repeats of the sequential update (ignored with ``quick``).
    say : callable
        Progress.
    n_jobs : int or None, default 1
        Parallel points of the sweep (see :func:`sweep_components`).

    Returns
    -------
    sweeps : list of KSweep
    paths : list of Path
        Figures, then the JSON file of the numbers.
    """
    folder = check_plots(out_dir)
    settings = QUICK if quick else FULL
    sweeps = sweep_components(settings, repeats=3 if quick else repeats, say=say,
                              n_jobs=n_jobs)
    paths = plot_sweeps(sweeps, folder)
    data = folder / DATA_FILE
    write_sweep_data(data, settings, sweeps)
    return sweeps, [*paths, data]
