"""Shared parts of the examples: ``--small``, ``--out DIR`` and writing a figure."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any


def options(description: str, argv: list[str] | None = None) -> argparse.Namespace:
    """``--small`` (a quick run, as the test suite does) and ``--out DIR`` (figures)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--small", action="store_true", help="fewer demonstrations (quick)")
    parser.add_argument("--out", type=Path, default=Path("."), help="folder for figures")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def save_figure(draw: Callable[[], Any], path: Path) -> Path | None:
    """Save the figure ``draw()`` returns as ``path``; ``None`` without matplotlib."""
    try:
        import matplotlib
    except ImportError:
        print("matplotlib is not installed: no figure")
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = draw()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    print(f"wrote {path}")
    return path
