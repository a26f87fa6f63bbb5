"""mixip: Mixtures of Interaction Primitives for multiple agents.

Learn an interaction from demonstrations of several agents, then predict and drive the
controlled agents online from a partial observation of the observed agent::

    import mixip
    agents = [mixip.Agent("leader", dofs=6), mixip.Agent("follower", dofs=6)]
    demos = mixip.load_demonstrations("data/", agents=agents)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=15).fit(demos)
    pred = model.predict(observed_rows, phases=phases)
"""

from .agents import Agent, DemonstrationSet
from .errors import (
    DataError,
    MixipError,
    ModelFileError,
    NotFittedError,
    UnknownPluginError,
)
from .hookspecs import hookimpl
from .interfaces import Link, PhaseEstimate, WeightMixture
from .loading import load_demonstrations
from .model import InteractionPrimitives
from .persistence import load_model
from .pipeline import Pipeline, Session, StepContext, StepResult
from .prediction import Prediction
from .registry import default_registries, get_plugin_manager

__version__ = "0.1.0"

__all__ = [
    "Agent",
    "DataError",
    "DemonstrationSet",
    "InteractionPrimitives",
    "Link",
    "MixipError",
    "ModelFileError",
    "NotFittedError",
    "PhaseEstimate",
    "Pipeline",
    "Prediction",
    "Session",
    "StepContext",
    "StepResult",
    "UnknownPluginError",
    "WeightMixture",
    "default_registries",
    "get_plugin_manager",
    "hookimpl",
    "load_demonstrations",
    "load_model",
]
