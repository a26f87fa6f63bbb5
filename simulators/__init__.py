"""Simulated work environments: pybullet scenes of UR arms, experts, recording, evaluation.

Every scene is a ``gymnasium.Env`` and also serves the runtime loop (its sensor, robots,
clock and sleep), so the loop that drives real arms drives a simulation unchanged::

    import mixip.simulators as sim
    demos = sim.record("handover", n=60, seed=0)
    model = mixip.InteractionPrimitives(observed="giver", n_basis=12).fit(demos)
    result = sim.evaluate("handover", model, episodes=100, seed=0, known_phase=True)

Importing this package loads neither pybullet nor gymnasium: the scene modules
(:mod:`~mixip.simulators.scene`, :mod:`~mixip.simulators.handover`) and the functions
below that need them are loaded on first use. The scenes' gymnasium ids are registered by
:mod:`mixip.simulators.registration`, imported here when gymnasium already is.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

from mixip.registry import default_registries

__all__ = ["Brigade", "Handover", "HandoverTools", "HighFive", "MobileMeet", "Recording",
           "Scene", "episode_seeds",
           "evaluate",
           "load_recording", "make", "names", "record", "write_recording"]

_LAZY = {
    "Scene": "scene", "Handover": "handover", "HandoverTools": "handover",
    "HighFive": "high_five", "Brigade": "relay", "MobileMeet": "relay",
    "Recording": "recording", "record": "recording", "write_recording": "recording",
    "load_recording": "recording", "episode_seeds": "recording", "evaluate": "evaluation",
}


def names() -> list[str]:
    """Names of the registered scenes (mixip's and the installed plugins'), sorted."""
    return default_registries().scene.names()


def make(name: str, **params: Any) -> Any:
    """Build the registered scene ``name`` with keyword ``params`` (e.g. ``render_mode``).

    Raises
    ------
    mixip.UnknownPluginError
        For a name no plugin registered (with close-name suggestions).
    """
    return default_registries().scene.create(name, **params)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


if "gymnasium" in sys.modules:
    from . import registration  # noqa: F401  (the gymnasium ids)
