"""Shared command-line options of the examples: ``--small`` and ``--out DIR``."""

from __future__ import annotations

import argparse
from pathlib import Path


def options(description: str, argv: list[str] | None = None) -> argparse.Namespace:
    """``--small`` (a quick run, as the test suite does) and ``--out DIR`` (figures)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--small", action="store_true", help="fewer demonstrations (quick)")
    parser.add_argument("--out", type=Path, default=Path("."), help="folder for figures")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    return args
