"""Exception types raised by mixip.

Every error a user can trigger is one of these (or a built-in ``ValueError`` /
``FileNotFoundError`` subclass of them), with a message that names what was wrong and
what was expected.
"""

from __future__ import annotations

__all__ = [
    "MixipError",
    "DataError",
    "ModelFileError",
    "NotFittedError",
    "UnknownPluginError",
]


class MixipError(Exception):
    """Base class of every error raised by mixip."""


class DataError(MixipError, ValueError):
    """Demonstration data that cannot be used (bad file, ragged rows, NaN, wrong columns)."""


class ModelFileError(MixipError, ValueError):
    """A model file that is missing, truncated, corrupted, foreign or from a newer schema."""


class NotFittedError(MixipError, RuntimeError):
    """A model was used before :meth:`~mixip.InteractionPrimitives.fit`."""


class UnknownPluginError(MixipError, ValueError, LookupError):
    """A backend name that no installed plugin registered (a bad parameter value)."""
