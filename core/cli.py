"""The ``mixip`` command line: ``plugins``, ``fit``, ``predict``, ``bench``, ``demo``."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .agents import Agent
from .errors import MixipError

__all__ = ["main", "parse_agents"]


def parse_agents(text: str) -> list[Agent]:
    """Parse ``"leader:6,follower:6"`` into agents."""
    agents = []
    for part in text.split(","):
        name, sep, dofs = part.strip().partition(":")
        if not sep or not name or not dofs.strip().isdigit():
            raise ValueError(f"--agents expects NAME:DOFS[,NAME:DOFS...] like "
                             f"'leader:6,follower:6', got {text!r}")
        agents.append(Agent(name, int(dofs)))
    return agents


def jobs_option(text: str) -> int:
    """An ``argparse`` type for ``--jobs N``: a non-zero integer (``-1``: every core)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value == 0:
        raise argparse.ArgumentTypeError(f"expected a non-zero integer (-1: every core), got "
                                         f"{text!r}")
    return value


def _parser() -> argparse.ArgumentParser:
    from . import __version__

    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = argparse.ArgumentParser(prog="mixip", description="Mixtures of Interaction "
                                "Primitives for multiple agents: learn an interaction from "
                                "demonstrations, predict the controlled agents online.")
    p.add_argument("--version", action="version", version=f"mixip {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser("plugins", help="list the installed backends by kind",
                   description="List every registered backend by kind.")
    f = sub.add_parser("fit", help="fit a model on a folder of demonstrations",
                       formatter_class=fmt, description="Fit a model on a folder of "
                       ".txt/.csv demonstrations (one per file, columns ordered by agent) and "
                       "save it.")
    f.add_argument("data", help="folder of .txt/.csv demonstrations")
    f.add_argument("--agents", default=None,
                   help="NAME:DOFS,... in column order, e.g. leader:6,follower:6 (default: "
                        "from the folder's recording.json, as mixip sim record writes it)")
    f.add_argument("--observed", default=None,
                   help="name of the observed agent (default: from recording.json)")
    f.add_argument("-o", "--output", required=True, help="model file to write (.npz)")
    f.add_argument("--overwrite", action="store_true", help="replace an existing model file")
    f.add_argument("--n-basis", type=int, default=15, help="basis functions per DOF")
    f.add_argument("--basis", default="gaussian", help="registered basis (mixip plugins)")
    f.add_argument("--mixture", default="gaussian",
                   help="registered weight distribution, e.g. gmm, mppca")
    f.add_argument("--phase", default="known",
                   help="registered phase estimator, e.g. bip, particle")
    f.add_argument("--strategy", default="one-to-all",
                   help="registered multi-agent strategy, e.g. one-to-one")
    for kind in ("basis", "mixture", "phase", "strategy"):
        f.add_argument(f"--{kind}-param", action="append", default=[], metavar="KEY=VALUE",
                       help=f"a parameter of the {kind} backend (repeatable; VALUE is JSON "
                            f"or a string), e.g. "
                            + {"basis": "normalize=false", "mixture": "n_components=3",
                               "phase": "n_particles=500",
                               "strategy": "order=[\"a\",\"b\"]"}[kind])
    f.add_argument("--labels", default=None, metavar="LABELS",
                   help="task label of each demonstration, in file order: comma-separated "
                        "integers or a file of one integer per line (supervised mixture)")
    f.add_argument("--calibration", choices=["cv"], default=None,
                   help="calibrate the band by cross-validation (about six more fits)")
    f.add_argument("--observation-noise", type=float, default=None, metavar="ALPHA",
                   help="observation noise variance (default: chosen from the data)")
    f.add_argument("--noise-correlation", type=float, default=None, metavar="RHO",
                   help="AR(1) correlation of the reading noise (default: chosen from the "
                        "data)")
    f.add_argument("--noise-white-fraction", type=float, default=None, metavar="KAPPA",
                   help="white share of the reading noise's variance, in [0, 1] (default: "
                        "chosen from the data)")
    f.add_argument("--random-state", type=int, default=None, metavar="SEED",
                   help="seed of the fit's random choices (folds, mixture starts)")
    f.add_argument("--trim-rest", type=float, default=None, metavar="TOL",
                   help="drop leading/trailing rest rows that change by at most TOL (the "
                        "model remembers it and predict applies it)")
    f.add_argument("--prefix", default=None,
                   help="read numbered files PREFIX0.txt, PREFIX1.txt, ... (thesis 4.4.2)")
    f.add_argument("--start-index", type=int, default=0, help="first number with --prefix")
    f.add_argument("--count", type=int, default=None, help="number of files with --prefix")
    pr = sub.add_parser("predict", help="predict the controlled agents from a prefix",
                        formatter_class=fmt, description="Observe the first part of each "
                        "recording's observed agent and predict the controlled agents over "
                        "the whole movement. Recordings with every agent's columns are "
                        "scored against the truth; recordings of the observed agent alone "
                        "are predicted only.")
    pr.add_argument("model", help="model file written by 'mixip fit'")
    pr.add_argument("data", help="a folder of .txt/.csv recordings, or one such file")
    pr.add_argument("--observed-fraction", type=float, default=0.5, metavar="F",
                    help="fraction of each recording observed, in (0, 1]")
    pr.add_argument("--trim-rest", type=float, default=None, metavar="TOL",
                    help="trim rest rows with this tolerance (default: as the model's "
                         "training data were)")
    pr.add_argument("--output", default=None, metavar="PATH",
                    help="write the predicted mean and 95%% band: a folder (one CSV per "
                         "recording) or a .npz file")
    pr.add_argument("--plot", default=None, metavar="FILE",
                    help="plot the first recording's prediction (PNG, PDF or SVG)")
    pr.add_argument("--rate", type=float, default=None, metavar="HZ",
                    help="sampling rate of the recordings: time in seconds in the plot and "
                         "the CSV")
    pr.add_argument("--overwrite", action="store_true",
                    help="replace existing --output / --plot files")
    pr.add_argument("--json", action="store_true", help="machine-readable output")
    b = sub.add_parser("bench", help="run the benchmark table", formatter_class=fmt,
                       description="The benchmark table: accuracy beside the peers' "
                       "figures, and speed beside same-run baselines.")
    b.add_argument("--json", action="store_true", help="a JSON list of rows")
    b.add_argument("--repeats", type=int, default=7, help="timing repeats (medians)")
    b.add_argument("--quick", action="store_true", help="fewer repeats (smoke run)")
    b.add_argument("--only", default=None, metavar="GROUPS",
                   help="comma-separated groups of the table (default: all of them, or none "
                        "with --plots)")
    b.add_argument("--data", default=None, metavar="DIR",
                   help="folder of recorded data sets (e.g. DIR/coppelia_ur5_reach) for the "
                        "rows on recorded data; default $MIXIP_DATA; without either those "
                        "rows are left out")
    b.add_argument("--plots", default=None, metavar="DIR",
                   help="write figures of the mixtures vs the number of components K into "
                        "DIR (created if missing; only files it wrote are replaced) and print "
                        "their numbers")
    b.add_argument("--jobs", type=jobs_option, default=1, metavar="N",
                   help="with --plots: measure the sweep's points on N processes (-1: every "
                        "core; the times are then each worker's); default 1")
    b.add_argument("--scene", default=None, metavar="NAME",
                   help="with --plots: the reference's figures 6.1-6.8 from closed-loop "
                        "episodes of the simulated scene NAME (e.g. handover-tools; needs "
                        "mixip[sim]) instead of the synthetic K sweep")
    d = sub.add_parser("demo", help="the main job on the embedded synthetic handover",
                       formatter_class=fmt, description="Fit on 40 synthetic handovers, "
                       "predict 10 held-out ones, print the figures and plot one.")
    d.add_argument("--out", default=".", help="folder for mixip-demo.png")
    d.add_argument("--no-plot", action="store_true",
                   help="skip the figure (no matplotlib needed)")
    d.add_argument("--seed", type=int, default=0, help="seed of the synthetic data")
    d.add_argument("--scene", default=None, metavar="NAME",
                   help="instead: record, fit and evaluate a simulated scene (e.g. handover; "
                        "needs mixip[sim]) and write mixip-demo-NAME.png")
    r = sub.add_parser("run", help="run the control loop of a CONFIG.toml",
                       formatter_class=fmt, description="Run a saved model between a sensor "
                       "and robots at a fixed rate, as the configuration file says (format: "
                       "the docs' Runtime page). Ctrl-C or SIGTERM stops the robots, closes "
                       "the log and prints the loop's statistics.")
    r.add_argument("config", help="the run configuration (TOML)")
    r.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this long (default: the file's duration_s, else run "
                        "until stopped)")
    r.add_argument("--overwrite", action="store_true",
                   help="replace the log file if it exists (default: refuse)")
    r.add_argument("--json", action="store_true", help="print the statistics as JSON")
    r.add_argument("--quiet", action="store_true", help="no live status line")
    for name, command in _plugin_commands().items():
        parser = sub.add_parser(name, help=command.help, formatter_class=fmt,
                                description=command.help)
        command.add_arguments(parser)
        parser.set_defaults(plugin_command=command)
    return p


def _plugin_commands() -> dict[str, Any]:
    """The subcommands plugins register (``mixip_register_commands``)."""
    from .registry import default_registries

    registry = default_registries().command
    taken = set(_COMMANDS)
    return {name: registry.create(name) for name in registry.names() if name not in taken}


def _key_values(items: Sequence[str], option: str) -> dict[str, Any]:
    """``["a=1", "b=x"]`` -> ``{"a": 1, "b": "x"}`` (JSON values, else strings)."""
    params: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip().isidentifier():
            raise ValueError(f"{option} expects KEY=VALUE with KEY a parameter name, "
                             f"got {item!r}")
        try:
            params[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            params[key.strip()] = value
    return params


def _labels(text: str | None) -> list[int] | None:
    """Labels from ``"0,0,1"`` or from a file of one integer per line."""
    if text is None:
        return None
    from pathlib import Path

    path = Path(text)
    raw = path.read_text().split() if path.is_file() else text.split(",")
    try:
        return [int(v) for v in raw if v.strip()]
    except ValueError:
        raise ValueError(f"--labels expects integers, comma-separated or one per line in a "
                         f"file, got {text!r}") from None


def _plugins(out: Callable[[str], None]) -> int:
    from .registry import default_registries

    for kind, reg in default_registries().by_kind().items():
        out(f"{kind}:")
        entries = reg.entries()
        if not entries:
            out("  (none installed)")
        for e in entries:
            out(f"  {e.name:<14} {e.description}  [{e.plugin}]")
    return 0


def _say(message: str) -> None:
    """Progress and warnings: stderr, so that stdout stays the result."""
    print(message, file=sys.stderr, flush=True)


#: The metadata file of a recorded folder: ``{"agents": [{"name", "dofs"}], "observed"}``.
RECORDING_META = "recording.json"


def _agents_of(args: argparse.Namespace) -> tuple[list[Agent], str]:
    """``--agents`` and ``--observed``, or what the folder's recording.json says."""
    from pathlib import Path

    meta_file = Path(args.data) / RECORDING_META
    meta: dict[str, Any] = {}
    if args.agents is None or args.observed is None:
        if not meta_file.is_file():
            raise ValueError(f"give --agents and --observed: {args.data} has no "
                             f"{RECORDING_META} to read them from")
        try:
            meta = json.loads(meta_file.read_text(encoding="utf-8"))
            listed = [Agent(a["name"], int(a["dofs"])) for a in meta["agents"]]
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{meta_file} does not list the agents as "
                             f'{{"agents": [{{"name": ..., "dofs": ...}}]}}: {exc}') from None
    agents = parse_agents(args.agents) if args.agents is not None else listed
    observed = args.observed if args.observed is not None else meta.get("observed",
                                                                        agents[0].name)
    return agents, observed


def _fit(args: argparse.Namespace, out: Callable[[str], None]) -> int:
    import time
    from pathlib import Path

    from .loading import load_demonstrations
    from .model import InteractionPrimitives

    agents, observed = _agents_of(args)
    output = Path(args.output)
    if output.exists() and not args.overwrite:
        raise FileExistsError(f"'{output}' already exists; pass --overwrite to replace it")
    params = {f"{kind}_params": _key_values(getattr(args, f"{kind}_param"), f"--{kind}-param")
              or None for kind in ("basis", "mixture", "phase", "strategy")}
    demos = load_demonstrations(args.data, agents, prefix=args.prefix,
                                start_index=args.start_index, count=args.count,
                                labels=_labels(args.labels), trim_rest=args.trim_rest)
    model = InteractionPrimitives(observed=observed, basis=args.basis,
                                  n_basis=args.n_basis, mixture=args.mixture, phase=args.phase,
                                  strategy=args.strategy,
                                  observation_noise=args.observation_noise,
                                  noise_correlation=args.noise_correlation,
                                  noise_white_fraction=args.noise_white_fraction,
                                  calibration=args.calibration,
                                  random_state=args.random_state, **params)
    t0 = time.perf_counter()
    model.fit(demos, progress=_say)
    _say(f"fitted in {time.perf_counter() - t0:.1f} s")
    model.save(output, overwrite=args.overwrite)
    out(f"fitted {len(demos)} demonstrations of {demos!r}; "
        f"{model.mixture_.n_components} component(s), alpha = {model.observation_noise_:.4g}")
    out(f"wrote {output}")
    return 0


def _recordings(data: str, model: Any, trim_rest: float | None) -> tuple[Any, list, bool]:
    """The recordings to predict, their paths, and whether they hold the controlled agents.

    Files with every agent's columns are scored; files with the observed agent's columns
    only are predicted. Rest rows are trimmed as the model's training data were, unless
    ``trim_rest`` says otherwise.
    """
    from pathlib import Path

    from .agents import DemonstrationSet
    from .loading import demonstration_files, read_demonstration_file

    path = Path(data).expanduser()
    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = demonstration_files(path)
    else:
        raise FileNotFoundError(f"recordings '{data}' do not exist (a folder or a file)")
    arrays = [read_demonstration_file(f) for f in files]
    p, d = model.n_observed_dofs, sum(a.dofs for a in model.agents_)
    columns = arrays[0].shape[1] if arrays[0].ndim == 2 else 1
    scored = columns == d
    if not scored and columns == p:
        # the controlled columns are unknown: held at zero, they neither move the rest
        # trimming nor reach the prediction, which reads the observed columns only
        full = []
        for arr, source in zip(arrays, files, strict=True):
            if arr.ndim != 2 or arr.shape[1] != p:
                raise ValueError(f"file '{source}' has {arr.shape[-1]} columns, but the "
                                 f"first file has {p} (the observed agent alone)")
            padded = np.zeros((len(arr), d))
            padded[:, model.observed_dofs_] = arr
            full.append(padded)
        arrays = full
    elif not scored:
        raise ValueError(f"file '{files[0]}' has {columns} columns; this model needs {d} "
                         f"(every agent, to score the prediction) or {p} (the observed agent "
                         f"{model.observed!r} alone, to predict)")
    demos = DemonstrationSet(arrays, model.agents_, sources=[f"file '{f}'" for f in files])
    tolerance = model.rest_tolerance_ if trim_rest is None else trim_rest
    if trim_rest is not None and trim_rest != model.rest_tolerance_:
        trained = ("untrimmed" if model.rest_tolerance_ is None
                   else f"trimmed with --trim-rest {model.rest_tolerance_:g}")
        _say(f"warning: the model's demonstrations were {trained}; trimming these with "
             f"{trim_rest:g} changes what a phase means (the prediction suffers)")
    if tolerance is not None:
        demos = demos.trim_rest(tolerance)
    return demos, files, scored


def _targets(output: str | None, plot: str | None, files: list, overwrite: bool
             ) -> tuple[Any, list, Any]:
    """The files ``predict`` writes, checked before anything is computed or written."""
    from pathlib import Path

    out_files: list[Path] = []
    folder = None
    if output is not None:
        target = Path(output)
        if target.suffix == ".npz":
            out_files = [target]
        else:
            folder = target
            out_files = [target / f"{f.stem}.prediction.csv" for f in files]
            if target.exists() and not target.is_dir():
                raise FileExistsError(f"--output '{target}' is a file; give a folder or a "
                                      f".npz file")
    plot_path = None if plot is None else Path(plot)
    for target in out_files + ([plot_path] if plot_path else []):
        if target.exists() and not overwrite:
            raise FileExistsError(f"'{target}' already exists; pass --overwrite to replace it")
        parent = target.parent
        if parent != folder and not parent.is_dir():
            raise FileNotFoundError(f"the folder of '{target}' does not exist")
    if plot_path is not None:
        try:
            import matplotlib
        except ImportError as exc:
            raise RuntimeError("--plot needs matplotlib: pip install 'mixip[plot]'") from exc
        matplotlib.use("Agg")
    return folder, out_files, plot_path


def _predict(args: argparse.Namespace, out: Callable[[str], None]) -> int:
    import time

    from .persistence import load_model

    if not 0 < args.observed_fraction <= 1:
        raise ValueError(f"--observed-fraction must be in (0, 1], got {args.observed_fraction}")
    if args.rate is not None and not (np.isfinite(args.rate) and args.rate > 0):
        raise ValueError(f"--rate must be a sampling rate in Hz > 0, got {args.rate}")
    model = load_model(args.model)
    demos, files, scored = _recordings(args.data, model, args.trim_rest)
    folder, out_files, plot_path = _targets(args.output, args.plot, files, args.overwrite)
    obs, ctl = model.observed_dofs_, model.controlled_dofs_
    results, predictions = [], []
    t0 = last = time.perf_counter()
    for i, traj in enumerate(demos):
        phases = demos.phases(i)
        n = max(1, int(round(args.observed_fraction * len(traj))))
        pred = model.predict(traj[:n, obs], phases=phases[:n], at=phases)
        predictions.append((pred, n))
        row: dict[str, Any] = {"demonstration": demos.sources[i], "observed_rows": n,
                               "rows": len(traj), "component": pred.component,
                               "rmse": None, "rmse_unobserved": None}
        if scored:
            err = pred.mean - traj[:, ctl]
            row["rmse"] = float(np.sqrt(np.mean(err ** 2)))
            row["rmse_unobserved"] = (float(np.sqrt(np.mean(err[n:] ** 2)))
                                      if n < len(traj) else None)
        results.append(row)
        if time.perf_counter() - last > 2.0:
            last = time.perf_counter()
            _say(f"predicted {i + 1}/{len(demos)} recordings "
                 f"({last - t0:.0f} s)")
    if out_files:
        _write_predictions(folder, out_files, demos, predictions, args.rate)
    if plot_path is not None:
        _plot_first(plot_path, model, demos, predictions[0], obs, ctl if scored else None,
                    args.rate)
    summary = {"observed_fraction": args.observed_fraction, "scored": scored,
               "mean_rmse": (float(np.mean([r["rmse"] for r in results])) if scored
                             else None),
               "demonstrations": results,
               "written": [str(f) for f in out_files] + ([str(plot_path)] if plot_path
                                                         else [])}
    if args.json:
        out(json.dumps(summary, indent=2))
        return 0
    if scored:
        out(f"{'demonstration':<50} {'RMSE':>10} {'RMSE after':>10}")
        for r in results:
            after = "" if r["rmse_unobserved"] is None else f"{r['rmse_unobserved']:.4f}"
            out(f"{r['demonstration'][-50:]:<50} {r['rmse']:>10.4f} {after:>10}")
        out(f"mean RMSE of the controlled agents ({args.observed_fraction:.0%} observed): "
            f"{summary['mean_rmse']:.4f}")
    else:
        out(f"predicted {len(results)} recording(s) of {model.observed!r} alone from "
            f"{args.observed_fraction:.0%} of each (no controlled columns to score)")
    for path in summary["written"]:
        out(f"wrote {path}")
    return 0


def _write_predictions(folder: Any, out_files: list, demos: Any,
                       predictions: list, rate: float | None) -> None:
    """The predicted mean and 95 % band per recording: CSV files in ``folder`` or one npz."""
    if folder is None:
        arrays: dict[str, np.ndarray] = {}
        for i, (pred, n) in enumerate(predictions):
            low, high = pred.band()
            arrays.update({f"{i}_phases": pred.at, f"{i}_mean": pred.mean, f"{i}_low": low,
                           f"{i}_high": high, f"{i}_observed_rows": np.array(n)})
        arrays["dof_names"] = np.array(predictions[0][0].dof_names)
        arrays["sources"] = np.array(demos.sources)
        tmp = out_files[0].with_name(out_files[0].name + ".partial.npz")
        np.savez(tmp, **arrays)
        tmp.replace(out_files[0])
        return
    folder.mkdir(exist_ok=True)
    for (pred, n), target in zip(predictions, out_files, strict=True):
        low, high = pred.band()
        head = ["phase"] + (["time_s"] if rate else [])
        cols = [pred.at[:, None]] + ([pred.at[:, None] * (len(pred.at) - 1) / rate]
                                     if rate else [])
        for j, name in enumerate(pred.dof_names):
            head += [f"{name}_mean", f"{name}_low95", f"{name}_high95"]
            cols += [pred.mean[:, j:j + 1], low[:, j:j + 1], high[:, j:j + 1]]
        observed = (np.arange(len(pred.at)) < n).astype(float)[:, None]
        tmp = target.with_name(target.name + ".partial")
        np.savetxt(tmp, np.hstack(cols + [observed]), delimiter=",",
                   header=",".join(head + ["observed"]), comments="", fmt="%.10g")
        tmp.replace(target)


def _plot_first(path: Any, model: Any, demos: Any, first: tuple, obs: np.ndarray,
                ctl: np.ndarray | None, rate: float | None) -> None:
    import matplotlib.pyplot as plt

    from .plotting import plot_prediction

    pred, n = first
    traj = demos[0]
    fig = plot_prediction(pred, truth=None if ctl is None else traj[:, ctl],
                          observed=traj[:, obs], observed_phases=demos.phases(0),
                          observed_names=[model.dof_names_[d] for d in model.observed_dofs_],
                          duration=None if rate is None else (len(traj) - 1) / rate)
    fig.suptitle(f"{demos.sources[0]}: {n} of {len(traj)} rows observed")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _bench(args: argparse.Namespace, out: Callable[[str], None]) -> int:
    from .bench import GROUPS, format_table, run_benchmarks

    progress = None if args.json else (lambda msg: print(f"... {msg}", file=sys.stderr))
    if args.only is not None:
        groups = tuple(g.strip() for g in args.only.split(",") if g.strip())
    else:
        groups = () if args.plots else GROUPS
    if args.scene is not None:
        if not args.plots:
            raise ValueError("--scene needs --plots DIR (the folder of the figures)")
        return _scene_plots(args, out, progress)
    if args.plots:
        from .bench.plots import check_plots

        check_plots(args.plots)            # a bad folder or no matplotlib: fail before any run
    if args.data is not None and not os.path.isdir(args.data):
        raise FileNotFoundError(f"--data '{args.data}' is not a folder")
    rows = run_benchmarks(repeats=args.repeats, quick=args.quick, progress=progress,
                          groups=groups, data_dir=args.data)
    if groups or args.json:
        out(json.dumps([r.as_dict() for r in rows], indent=2) if args.json
            else format_table(rows))
    if args.plots:
        from .bench.plots import format_sweeps, write_plots

        sweeps, paths = write_plots(args.plots, quick=args.quick, repeats=args.repeats,
                                    say=progress or (lambda _m: None), n_jobs=args.jobs)
        if not args.json:
            out(format_sweeps(sweeps))
            out("\n".join(f"wrote {p}" for p in paths))
    return 0


def _scene_runner(option: str, method: str) -> Any:
    """The first plugin command offering ``method`` (mixip's own: ``sim``), for ``option``."""
    runners = [c for c in _plugin_commands().values() if callable(getattr(c, method, None))]
    if not runners:
        raise RuntimeError(f"{option} needs a plugin that runs simulated scenes, e.g. "
                           f"mixip's own: pip install 'mixip[sim]'")
    return runners[0]


def _scene_plots(args: argparse.Namespace, out: Callable[[str], None],
                 progress: Callable[[str], None] | None) -> int:
    sweeps, paths = _scene_runner("--scene", "scene_plots").scene_plots(
        args.scene, args.plots, quick=args.quick, n_jobs=args.jobs, repeats=args.repeats,
        say=progress or (lambda _m: None))
    if args.json:
        out(json.dumps([s.as_dict() for s in sweeps], indent=2))
    else:
        out("\n".join(f"wrote {p}" for p in paths))
    return 0


def _demo(args: argparse.Namespace, out: Callable[[str], None]) -> int:
    if args.scene is not None:      # a plugin command that runs scenes (mixip's own: sim)
        _scene_runner("--scene", "scene_demo").scene_demo(
            args.scene, args.out, plot=not args.no_plot, seed=args.seed, say=out)
        return 0
    from .bench.demo import run_demo

    run_demo(args.out, plot=not args.no_plot, seed=args.seed, say=out)
    return 0


def _run(args: argparse.Namespace, out: Callable[[str], None]) -> int:
    from .run_config import load_run_config

    config = load_run_config(args.config)

    def status(line: str) -> None:
        print(f"\r{line}", end="", file=sys.stderr, flush=True)

    loop, opened = config.build(overwrite=args.overwrite,
                                status=None if args.quiet else status)
    try:
        stats = loop.run(duration_s=args.duration or config.duration_s)
    finally:
        for backend in opened:
            backend.close()
    if not args.quiet:
        print(file=sys.stderr)
    if args.json:
        out(json.dumps(stats.as_dict(), indent=2))
    else:
        out(f"{stats.ticks} ticks, {stats.readings} readings, {stats.commands} commands in "
            f"{stats.duration_s:.1f} s; period p50 {stats.period_p50_ms:.2f} ms, p99 "
            f"{stats.period_p99_ms:.2f} ms; missed {stats.missed} ({stats.missed_own} by the "
            f"loop's own work); stopped by {stats.stopped_by}")
        for reason in stats.reasons:
            out(f"halt: {reason}")
    return 0


_COMMANDS = {"plugins": lambda a, o: _plugins(o), "fit": _fit, "predict": _predict,
             "bench": _bench, "demo": _demo, "run": _run}


def main(argv: Sequence[str] | None = None, *, out: Callable[[str], None] = print) -> int:
    """Run the command line; returns the exit status (2 on a user error, with a message)."""
    args = _parser().parse_args(argv)
    try:
        if args.command in _COMMANDS:
            return _COMMANDS[args.command](args, out)
        return int(args.plugin_command.run(args, out))
    except (MixipError, ValueError, FileNotFoundError, FileExistsError, RuntimeError) as exc:
        print(f"mixip {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader stopped (``mixip predict ... | head``): not an error; point stdout at
        # devnull so that the interpreter's final flush does not fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
