"""The reference's experiments in a scene: its figures 6.1-6.8 (``mixip bench --plots --scene``).

The thesis measures its tool handover against three settings, one at a time: the number of
mixture components (its "clusters", figures 6.1, 6.4 and 6.7), of basis functions per DOF
(its "Gaussians", figures 6.2, 6.5 and 6.8) and of training demonstrations (figures 6.3 and
6.6). :func:`sweep_scene` does the same in a simulated scene, closed loop:

- **distance** (figures 6.1-6.3): the end-effector distance at the interaction point (for
  the handovers, the taker's TCP to its grasp point when the giver lets go), mean over the
  held-out episodes that reach it;
- **success** (figures 6.4-6.6): the share of held-out episodes that succeed;
- **update cost** (figures 6.7 and 6.8): the median time of one ``session.step`` (the
  model's phase estimator, conditioning and command) replaying held-out recorded readings.

Each point records nothing new: the training demonstrations are the first ``n`` of one
recording (seed ``seed``), and every point is evaluated on the same held-out episodes (the
evaluation stream of the same seed, disjoint from the recording's), so the curves differ by
the setting alone. The other two settings stay at their defaults while one varies.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from mixip.validation import check_int

__all__ = ["SceneSweepSettings", "SceneSweep", "PARAMETERS", "FULL", "QUICK", "FIGURES",
           "DATA_FILE", "FILES", "sweep_scene", "plot_scene_sweeps", "write_scene_plots"]

#: The swept settings: attribute of :class:`SceneSweepSettings` and axis label.
PARAMETERS = {"n_components": "mixture components K",
              "n_basis": "basis functions per DOF",
              "n_demos": "training demonstrations"}
#: The thesis's figure number of each (setting, measure), and its file.
FIGURES = {("n_components", "distance"): "6.1", ("n_basis", "distance"): "6.2",
           ("n_demos", "distance"): "6.3", ("n_components", "success"): "6.4",
           ("n_basis", "success"): "6.5", ("n_demos", "success"): "6.6",
           ("n_components", "step_time"): "6.7", ("n_basis", "step_time"): "6.8"}
#: The numbers behind the figures (JSON).
DATA_FILE = "mixip-scene-sweep.json"
#: Every file :func:`write_scene_plots` writes.
FILES = (*sorted(f"mixip-fig{n}.png" for n in FIGURES.values()), DATA_FILE)
_SHORT = {"n_components": "components", "n_basis": "bases", "n_demos": "demos"}
_MEASURES = {"distance": (100.0, "distance at the interaction point [cm]"),
             "success": (100.0, "success rate [%]"),
             "step_time": (1e6, "session.step [µs]")}


@dataclass(frozen=True)
class SceneSweepSettings:
    """What :func:`sweep_scene` measures.

    Attributes
    ----------
    scene : str
        A registered scene with one observed agent.
    mixture : str
        Registered mixture estimator; it must accept ``n_components``.
    phase : str
        Registered phase estimator of the models (``"known"`` gives the sessions the true
        phase).
    n_components, n_basis, n_demos : tuple of int
        The values swept, each increasing.
    default_components, default_basis, default_demos : int
        The value of each setting while another one is swept.
    episodes : int
        Held-out closed-loop episodes per point.
    seed : int
        Seed of the recording, the fits and the evaluation.
    """

    scene: str = "handover-tools"
    mixture: str = "gmm"
    phase: str = "bip"
    n_components: tuple[int, ...] = (1, 2, 3, 4, 5)
    n_basis: tuple[int, ...] = (10, 15, 20, 30)
    n_demos: tuple[int, ...] = (15, 30, 45, 60)
    default_components: int = 3
    default_basis: int = 20
    default_demos: int = 60
    episodes: int = 30
    seed: int = 0

    def __post_init__(self) -> None:
        for name in PARAMETERS:
            values = getattr(self, name)
            if not values:
                raise ValueError(f"{name} must name at least one value, got ()")
            for v in values:
                check_int(v, f"{name} entries", minimum=2 if name == "n_basis" else 1)
            if list(values) != sorted(set(values)):
                raise ValueError(f"{name} must be strictly increasing, got {values!r}")
        check_int(self.default_components, "default_components", minimum=1)
        check_int(self.default_basis, "default_basis", minimum=2)
        check_int(self.default_demos, "default_demos", minimum=2)
        check_int(self.episodes, "episodes", minimum=1)
        check_int(self.seed, "seed", minimum=0)
        if min(self.n_demos) < 2:
            raise ValueError(f"n_demos entries must be >= 2 (a fit needs two), got "
                             f"{self.n_demos!r}")

    def point(self, parameter: str, value: int) -> dict[str, int]:
        """The three settings of the point where ``parameter`` is ``value``."""
        settings = {"n_components": self.default_components, "n_basis": self.default_basis,
                    "n_demos": self.default_demos}
        settings[parameter] = int(value)
        return settings

    @property
    def demos_needed(self) -> int:
        """Training demonstrations to record: the most any point uses."""
        return max(max(self.n_demos), self.default_demos)


#: Settings of ``mixip bench --plots DIR --scene NAME`` (13 points of 30 episodes).
FULL = SceneSweepSettings()
#: Settings of ``mixip bench --plots DIR --scene NAME --quick``.
QUICK = SceneSweepSettings(n_components=(1, 3, 5), n_basis=(10, 20), n_demos=(15, 30),
                           default_demos=30, episodes=8)


@dataclass(frozen=True)
class SceneSweep:
    """One setting swept in a scene, the other two at their defaults.

    Attributes
    ----------
    scene : str
    parameter : str
        A key of :data:`PARAMETERS`.
    values : ndarray, shape (n,)
        The setting's values.
    success : ndarray, shape (n,)
        Success rate in [0, 1] over the held-out episodes.
    distance : ndarray, shape (n,)
        Mean end-effector distance at the interaction point, m (``nan`` where no episode
        reached it).
    step_time : ndarray, shape (n,)
        Median seconds of one ``session.step``.
    fixed : dict
        The other two settings' values (keys of :data:`PARAMETERS`), the phase estimator
        (``"phase"``) and the held-out episodes per point (``"episodes"``).
    """

    scene: str
    parameter: str
    values: np.ndarray
    success: np.ndarray
    distance: np.ndarray
    step_time: np.ndarray
    fixed: dict

    def as_dict(self) -> dict:
        """JSON-friendly form (lists instead of arrays; ``None`` for ``nan``)."""
        out: dict[str, Any] = {}
        for key, value in asdict(self).items():
            if isinstance(value, np.ndarray):
                value = [None if isinstance(v, float) and math.isnan(v) else v
                         for v in value.tolist()]
            out[key] = value
        return out


def sweep_scene(settings: SceneSweepSettings = FULL, *, n_jobs: int | None = None,
                repeats: int = 5, say: Callable[[str], None] = lambda _m: None
                ) -> list[SceneSweep]:
    """Record once, then fit and evaluate every point of the three sweeps.

    Parameters
    ----------
    settings : SceneSweepSettings
    n_jobs : int or None
        Parallel jobs of the recording and of each evaluation (see
        :func:`mixip.simulators.evaluate`); the numbers but the step times are the same
        however they run.
    repeats : int
        Timing repeats of the step (the median is reported).
    say : callable
        Progress, one line per point.

    Returns
    -------
    list of SceneSweep
        One per key of :data:`PARAMETERS`, in that order.
    """
    import mixip

    from . import evaluate, record
    from .recording import EVALUATE, episode_seeds

    repeats = check_int(repeats, "repeats", minimum=1)
    say(f"recording {settings.demos_needed} expert demonstrations of {settings.scene!r}")
    demos = record(settings.scene, n=settings.demos_needed, seed=settings.seed, n_jobs=n_jobs)
    observed = demos.agents[0].name
    replay = _replay(settings, demos, episode_seeds(settings.seed, 1, EVALUATE)[0])
    known = settings.phase == "known"
    cache: dict[tuple[int, int, int], tuple[float, float, float]] = {}
    sweeps = []
    for parameter in PARAMETERS:
        rows = []
        for value in getattr(settings, parameter):
            point = settings.point(parameter, value)
            key = (point["n_components"], point["n_basis"], point["n_demos"])
            if key not in cache:
                model = mixip.InteractionPrimitives(
                    observed=observed, n_basis=point["n_basis"], phase=settings.phase,
                    mixture=settings.mixture,
                    mixture_params={"n_components": point["n_components"]},
                    random_state=settings.seed).fit(demos.subset(range(point["n_demos"])))
                result = evaluate(settings.scene, model, episodes=settings.episodes,
                                  seed=settings.seed, known_phase=known, n_jobs=n_jobs)
                cache[key] = (result["success_rate"], result["mean_handover_distance"],
                              _step_time(model, *replay, repeats))
                say(f"  K={key[0]} N={key[1]} demos={key[2]}: success "
                    f"{cache[key][0]:.0%}, distance {cache[key][1] * 100:.2f} cm, step "
                    f"{cache[key][2] * 1e6:.0f} us")
            rows.append(cache[key])
        success, distance, step = (np.array(column, dtype=float) for column in zip(*rows,
                                                                                     strict=True))
        fixed = {k: v for k, v in settings.point(parameter, 0).items() if k != parameter}
        fixed.update(phase=settings.phase, episodes=settings.episodes)
        sweeps.append(SceneSweep(settings.scene, parameter,
                                 np.array(getattr(settings, parameter)), success, distance,
                                 step, fixed))
    return sweeps


def _replay(settings: SceneSweepSettings, demos: Any, seed: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """A held-out expert episode's observed readings ``(T, P)`` and true phases ``(T,)``."""
    from . import make
    from .recording import expert_episode

    scene = make(settings.scene)
    try:
        samples = expert_episode(scene, seed)
        phases = np.arange(len(samples)) / scene.sample_rate_hz / scene.duration
    finally:
        scene.close()
    return samples[:, demos.columns(demos.agents[0].name)], np.clip(phases, 0.0, 1.0)


def _step_time(model: Any, readings: np.ndarray, phases: np.ndarray, repeats: int) -> float:
    """:func:`mixip.bench.median_step_time` of a new session on the replayed readings.

    The true phases go with every reading; estimators other than ``"known"`` ignore them.
    """
    from mixip.bench import median_step_time

    with model.session() as session:
        return median_step_time(session, readings, phases, repeats=repeats)


def plot_scene_sweeps(sweeps: Sequence[SceneSweep], out_dir: str | Path) -> list[Path]:
    """Write one figure per entry of :data:`FIGURES` (``mixip-fig6.N.png``) into ``out_dir``.

    Returns the paths written, in figure order.
    """
    from mixip.bench.plots import _pyplot, prepare_plot_dir, save_marked_figure

    folder = prepare_plot_dir(out_dir, names=FILES)
    plt = _pyplot()
    by_parameter = {s.parameter: s for s in sweeps}
    paths = []
    for (parameter, measure), number in sorted(FIGURES.items(), key=lambda kv: kv[1]):
        sweep = by_parameter.get(parameter)
        if sweep is None:
            continue
        scale, label = _MEASURES[measure]
        fig, ax = plt.subplots(figsize=(5.0, 3.6))
        ax.plot(sweep.values, getattr(sweep, measure) * scale, "o-")
        ax.set_xlabel(PARAMETERS[parameter])
        ax.set_ylabel(label)
        if measure == "success":
            ax.set_ylim(0, 105)
        ax.set_xticks(sweep.values)
        ax.grid(alpha=0.3)
        others = ", ".join(f"{v} {_SHORT[k]}" for k, v in sweep.fixed.items() if k in _SHORT)
        ax.set_title(f"Figure {number}: {sweep.scene} ({others}, phase "
                     f"{sweep.fixed['phase']!r}, {sweep.fixed['episodes']} episodes)",
                     fontsize=8)
        fig.tight_layout()
        path = folder / f"mixip-fig{number}.png"       # one of FILES
        save_marked_figure(fig, path, 110)
        plt.close(fig)
        paths.append(path)
    return paths


def write_scene_plots(out_dir: str | Path, scene: str, *, quick: bool = False,
                      n_jobs: int | None = None, repeats: int = 5,
                      settings: SceneSweepSettings | None = None,
                      say: Callable[[str], None] = lambda _m: None
                      ) -> tuple[list[SceneSweep], list[Path]]:
    """Measure the sweeps in ``scene`` and write figures 6.1-6.8 and their numbers.

    Parameters
    ----------
    out_dir : str or Path
        Folder for ``mixip-fig6.N.png`` and :data:`DATA_FILE`; only files written by
        ``mixip bench --plots`` are ever replaced there.
    scene : str
        The registered scene.
    quick : bool
        :data:`QUICK` instead of :data:`FULL` (ignored when ``settings`` is given).
    n_jobs : int or None
        See :func:`sweep_scene`.
    repeats : int
        Timing repeats of the step.
    settings : SceneSweepSettings, optional
        The sweep; its ``scene`` is replaced by ``scene``.
    say : callable
        Progress.

    Returns
    -------
    sweeps : list of SceneSweep
    paths : list of Path
        The figures, then the JSON file.
    """
    from mixip.bench.plots import check_plots, write_sweep_data

    folder = check_plots(out_dir, names=FILES)
    settings = replace(settings or (QUICK if quick else FULL), scene=scene)
    sweeps = sweep_scene(settings, n_jobs=n_jobs, repeats=repeats, say=say)
    paths = plot_scene_sweeps(sweeps, folder)
    data = folder / DATA_FILE
    write_sweep_data(data, settings, sweeps)
    return sweeps, [*paths, data]
