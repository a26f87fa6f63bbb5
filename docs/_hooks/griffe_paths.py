"""MkDocs hook: keep the ``mixip`` console script from shadowing the package for griffe.

When MkDocs runs as the ``mkdocs`` script, ``sys.path[0]`` is the script folder (e.g.
``venv/bin``), which also holds the ``mixip`` console script. griffe's finder takes that
extension-less file for a namespace package called ``mixip`` and stops looking, so
mkdocstrings cannot collect ``mixip.*``. No importable code lives in a scripts folder, so
the hook drops such folders from ``sys.path`` before the docs are collected; mkdocstrings
then imports (inspects) the installed package, editable or not.
"""

from __future__ import annotations

import sys
from pathlib import Path


def _is_script_dir(entry: str) -> bool:
    folder = Path(entry or ".")
    candidate = folder / "mixip"
    return candidate.is_file() and not (folder / "mixip.py").exists()


def on_startup(command, dirty) -> None:  # noqa: D103, ARG001
    sys.path[:] = [p for p in sys.path if not _is_script_dir(p)]
