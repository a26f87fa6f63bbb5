"""Phase estimators. ``known``: the caller gives the phase of every reading."""

from __future__ import annotations

from typing import Any

import numpy as np

from mixip.hookspecs import hookimpl
from mixip.interfaces import PhaseEstimate
from mixip.validation import check_phase

__all__ = ["KnownPhase", "KnownPhaseTracker"]


class KnownPhaseTracker:
    """Per-session state of :class:`KnownPhase`: it passes the given phases through."""

    def __init__(self) -> None:
        self.last_phase: float | None = None

    def update(self, reading: np.ndarray, *, phase: float | None = None,
               t: float | None = None, posterior: Any = None) -> PhaseEstimate:
        """Return the given ``phase`` (one number in [0, 1]), with its velocity per reading."""
        if phase is None:
            raise ValueError("the 'known' phase estimator needs the phase of every reading: "
                             "call step(reading, phase=...) or choose phase='particle'")
        value = check_phase(phase, "phase")
        velocity = float("nan") if self.last_phase is None else value - self.last_phase
        self.last_phase = value
        return PhaseEstimate(value, 0.0, velocity)

    def batch(self, observed_rows: np.ndarray, phases: np.ndarray | None) -> np.ndarray:
        """Return ``phases`` (required) clamped to [0, 1], shape ``(n_steps,)``."""
        if phases is None:
            raise ValueError("phases=None needs a phase estimator; this model uses "
                             "phase='known', so pass phases= (one per observed row)")
        return np.clip(np.asarray(phases, dtype=float), 0.0, 1.0)


class KnownPhase:
    """The phase of every reading is given by the caller (e.g. from a clock or a marker)."""

    def start(self, model: Any) -> KnownPhaseTracker:
        """Return a fresh tracker."""
        return KnownPhaseTracker()

    def params(self) -> dict[str, Any]:
        """No parameters."""
        return {}


@hookimpl
def mixip_register_phase_estimators(registry) -> None:
    """Register the built-in phase estimators."""
    registry.add("known", KnownPhase, description="phases given by the caller")
