"""``mixip sim``: record expert demonstrations of a scene, evaluate a model in closed loop.

Registered as a subcommand of the ``mixip`` command line through the
``mixip_register_commands`` hook (:mod:`mixip.simulators.plugin`)::

    mixip sim record handover -n 60 -o demos/ --seed 0
    mixip fit demos/ -o handover.npz            # the agents come from demos/recording.json
    mixip sim eval handover handover.npz -n 100 --seed 1 --json
    mixip sim record handover -n 60 -o joints/ --param space=joint   # a scene parameter
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mixip.cli import jobs_option

__all__ = ["SimCommand"]

VIDEO_FRAME_S = 0.1
"""Simulated seconds between the frames of ``--video``."""


def _bar(label: str) -> Callable[[int, int], None]:
    """A progress bar on stderr: ``label [#####.....] done/n``."""
    def show(done: int, n: int) -> None:
        filled = int(30 * done / max(n, 1))
        end = "\n" if done >= n else ""
        print(f"\r{label} [{'#' * filled}{'.' * (30 - filled)}] {done}/{n}", end=end,
              file=sys.stderr, flush=True)
    return show


def scene_param(text: str) -> tuple[str, Any]:
    """``--param KEY=VALUE`` as the pair ``(KEY, VALUE)``.

    ``VALUE`` is read as a Python literal (``0.1``, ``(0.9, 1.1)``), or else kept as the text
    itself (``space=joint``).
    """
    key, sep, value = text.partition("=")
    if not sep or not key.strip().isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE with KEY a parameter name, got "
                                         f"{text!r}")
    try:
        return key.strip(), ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key.strip(), value


def _params(pairs: list[tuple[str, Any]] | None) -> dict[str, Any]:
    return dict(pairs or [])


class SimCommand:
    """The ``mixip sim`` subcommand: ``record`` and ``eval``."""

    help = "record demonstrations of a simulated scene, or evaluate a model in it"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """Fill ``parser`` with the ``record`` and ``eval`` subcommands."""
        fmt = argparse.ArgumentDefaultsHelpFormatter
        sub = parser.add_subparsers(dest="sim_command", required=True, metavar="ACTION")
        rec = sub.add_parser("record", formatter_class=fmt,
                             help="record expert episodes to numbered text files",
                             description="Run the scene's scripted experts and write one "
                             "demo<i>.txt per episode and recording.json (the agents, "
                             "rate, seeds) into OUT.")
        rec.add_argument("scene", help="a registered scene (mixip plugins lists them)")
        rec.add_argument("-n", type=int, default=60, help="episodes to record")
        rec.add_argument("-o", "--out", required=True, help="folder to write into")
        rec.add_argument("--seed", type=int, default=0, help="seed of the recording")
        rec.add_argument("--jobs", type=jobs_option, default=None, metavar="N",
                         help="episodes on N processes (-1: every core; default serial); "
                              "the recording is the same however it runs")
        rec.add_argument("--labels", action="store_true",
                         help="write each episode's task as its label")
        rec.add_argument("--param", type=scene_param, action="append", metavar="KEY=VALUE",
                         help="a parameter of the scene, e.g. space=joint or radius=0.1 "
                              "(repeatable; kept in recording.json)")
        ev = sub.add_parser("eval", formatter_class=fmt,
                            help="drive the scene's controlled agents with a model",
                            description="Closed-loop evaluation: the observed agent runs its "
                            "expert, every controlled agent follows the session's commands "
                            "through the runtime loop; prints success rate, realtime "
                            "factor and the per-episode rows.")
        ev.add_argument("scene", help="a registered scene")
        ev.add_argument("model", help="a model saved with mixip fit / model.save")
        ev.add_argument("-n", type=int, default=20, help="held-out episodes")
        ev.add_argument("--seed", type=int, default=0,
                        help="seed of the evaluation (a stream disjoint from recordings')")
        ev.add_argument("--known-phase", action="store_true",
                        help="give the session the true phase (the loss due to phase "
                             "estimation is the difference)")
        ev.add_argument("--jobs", type=jobs_option, default=None, metavar="N",
                        help="episodes on N processes (-1: every core; default serial)")
        ev.add_argument("--video", default=None, metavar="DIR",
                        help="write an animated GIF of every episode (10 frames per "
                             "simulated second) into DIR, created if missing; existing files "
                             "are never replaced")
        ev.add_argument("--param", type=scene_param, action="append", metavar="KEY=VALUE",
                        help="a parameter of the scene, as recorded (repeatable)")
        ev.add_argument("--json", action="store_true", help="print every number as JSON")

    @staticmethod
    def scene_demo(scene: str, out_dir: str, *, plot: bool, seed: int,
                   say: Callable[[str], None]) -> dict:
        """``mixip demo --scene NAME``: :func:`mixip.simulators.demo.run_scene_demo`."""
        try:
            import pybullet  # noqa: F401
        except ImportError as exc:
            raise RuntimeError("--scene needs the simulators: pip install 'mixip[sim]'") from exc
        from .demo import run_scene_demo

        return run_scene_demo(scene, out_dir, plot=plot, seed=seed, say=say)

    @staticmethod
    def scene_plots(scene: str, out_dir: str, *, quick: bool, n_jobs: int | None,
                    repeats: int, say: Callable[[str], None]) -> tuple[list, list]:
        """``mixip bench --plots DIR --scene NAME``: figures 6.1-6.8 of the scene.

        See :func:`mixip.simulators.experiments.write_scene_plots`.
        """
        try:
            import pybullet  # noqa: F401
        except ImportError as exc:
            raise RuntimeError("--scene needs the simulators: pip install 'mixip[sim]'") from exc
        from .experiments import write_scene_plots

        return write_scene_plots(out_dir, scene, quick=quick, n_jobs=n_jobs, repeats=repeats,
                                 say=say)

    def run(self, args: argparse.Namespace, out: Callable[[str], None]) -> int:
        """Run ``mixip sim record`` or ``mixip sim eval``; returns the exit status."""
        if args.sim_command == "record":
            return self._record(args, out)
        return self._evaluate(args, out)

    @staticmethod
    def _record(args: argparse.Namespace, out: Callable[[str], None]) -> int:
        from .recording import record, write_recording

        demos = record(args.scene, n=args.n, seed=args.seed, labels=args.labels,
                       n_jobs=args.jobs, progress=_bar(f"recording {args.scene}"),
                       **_params(args.param))
        meta = write_recording(demos, args.out)
        if demos.failed:
            listed = "; ".join(f"seed {s}: {why}" for s, why in demos.failed)
            out(f"the expert failed {len(demos.failed)} episode(s) ({listed}); the seed's "
                f"next episodes were recorded instead")
        out(f"wrote {len(demos)} demonstrations of {args.scene} ({demos!r}) and {meta}")
        return 0

    @staticmethod
    def _evaluate(args: argparse.Namespace, out: Callable[[str], None]) -> int:
        from mixip import load_model

        from .evaluation import evaluate

        model = load_model(args.model)
        videos = None if args.video is None else _video_paths(args.video, args.n)
        result = evaluate(args.scene, model, episodes=args.n, seed=args.seed,
                          known_phase=args.known_phase, n_jobs=args.jobs,
                          frame_every=None if videos is None else VIDEO_FRAME_S,
                          progress=None if args.json else _bar(f"evaluating {args.scene}"),
                          **_params(args.param))
        if videos is not None:
            from .video import write_gif

            for frames, path in zip(result.pop("frames"), videos, strict=True):
                write_gif(frames, path)
            result["videos"] = [str(p) for p in videos]
        if args.json:
            out(json.dumps(result, indent=2, default=_plain))
            return 0
        out(f"{args.scene}: success {100 * result['success_rate']:.1f} % over "
            f"{len(result['episodes'])} episodes; realtime x{result['realtime_factor']:.1f}, "
            f"{result['control_rate_hz']:.0f} ticks per second")
        keys = [k for k in result["episodes"][0] if k != "halt_reasons"]
        out("  ".join(f"{k:>12s}" for k in keys))
        for row in result["episodes"]:
            out("  ".join(f"{_cell(row[k]):>12s}" for k in keys))
        if videos is not None:
            out(f"wrote {len(videos)} videos into {args.video}")
        return 0


def _video_paths(folder: str, n: int) -> list[Path]:
    """``episode-000.gif``... in ``folder`` (created), checked before any episode runs."""
    directory = Path(folder)
    if directory.exists() and not directory.is_dir():
        raise FileExistsError(f"--video expects a folder, but '{directory}' is a file")
    if not directory.absolute().parent.is_dir():
        raise FileNotFoundError(f"--video folder '{directory}' cannot be created: its parent "
                                f"does not exist")
    paths = [directory / f"episode-{i:03d}.gif" for i in range(n)]
    taken = [str(p) for p in paths if p.exists()]
    if taken:
        raise FileExistsError(f"--video would replace {taken[0]}"
                              f"{f' and {len(taken) - 1} more' if len(taken) > 1 else ''}; "
                              f"choose another folder")
    directory.mkdir(exist_ok=True)
    return paths


def _cell(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _plain(value: Any) -> Any:
    """Arrays and scalars of numpy as JSON lists and numbers."""
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
