"""Hook specifications of the ``mixip`` plugin system (pluggy).

A plugin is a module (or object) with functions marked ``@mixip.hookimpl`` whose names
are the hooks below. Each hook receives a :class:`~mixip.registry.Registry` and registers
factories on it with ``registry.add(name, factory)``. Plugins are found through the
``mixip`` entry-point group::

    [project.entry-points.mixip]
    myplugin = "mypkg.plugin"
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from .registry import Registry

__all__ = ["hookspec", "hookimpl", "HOOK_KINDS"]

PROJECT = "mixip"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)

#: hook name -> the kind of backend it registers
HOOK_KINDS = {
    "mixip_register_bases": "basis",
    "mixip_register_mixtures": "mixture",
    "mixip_register_phase_estimators": "phase",
    "mixip_register_strategies": "strategy",
    "mixip_register_safety_monitors": "safety",
    "mixip_register_sensors": "sensor",
    "mixip_register_robots": "robot",
    "mixip_register_recorders": "recorder",
    "mixip_register_scenes": "scene",
    "mixip_register_commands": "command",
}


@hookspec
def mixip_register_bases(registry: Registry) -> None:
    """Register basis-function factories (called once when the registries are built).

    A factory takes ``n_basis`` and keyword parameters and returns a
    :class:`~mixip.interfaces.Basis`.
    """


@hookspec
def mixip_register_mixtures(registry: Registry) -> None:
    """Register weight-distribution estimators (called once when the registries are built).

    A factory takes keyword parameters and returns a
    :class:`~mixip.interfaces.MixtureEstimator`.
    """


@hookspec
def mixip_register_phase_estimators(registry: Registry) -> None:
    """Register phase estimators (called once when the registries are built).

    A factory takes keyword parameters and returns a
    :class:`~mixip.interfaces.PhaseEstimator`.
    """


@hookspec
def mixip_register_strategies(registry: Registry) -> None:
    """Register multi-agent strategies (called once when the registries are built).

    A factory takes keyword parameters and returns a :class:`~mixip.interfaces.Strategy`.
    """


@hookspec
def mixip_register_safety_monitors(registry: Registry) -> None:
    """Register safety monitors (called once when the registries are built).

    A factory takes keyword parameters and returns a
    :class:`~mixip.interfaces.SafetyMonitor`.
    """


@hookspec
def mixip_register_sensors(registry: Registry) -> None:
    """Register sensors (called once when the registries are built).

    A factory takes keyword parameters (a port, a log's path) and returns a
    :class:`~mixip.interfaces.Sensor`; ``mixip run`` builds one from its configuration's
    ``[sensor]`` table.
    """


@hookspec
def mixip_register_robots(registry: Registry) -> None:
    """Register robots (called once when the registries are built).

    A factory takes keyword parameters (a host, ports) and returns a
    :class:`~mixip.interfaces.Robot`; ``mixip run`` builds one from its configuration's
    ``[robot]`` table.
    """


@hookspec
def mixip_register_recorders(registry: Registry) -> None:
    """Register recorders (called once when the registries are built).

    A factory takes keyword parameters (a path) and returns a
    :class:`~mixip.interfaces.Recorder`; ``mixip run`` builds one from its configuration's
    ``[log]`` table.
    """


@hookspec
def mixip_register_scenes(registry: Registry) -> None:
    """Register simulated scenes (called once when the registries are built).

    A factory takes keyword parameters (``render_mode``, scene options) and returns a
    scene: a ``gymnasium.Env`` that also serves the runtime loop (``sensor()``,
    ``robots()``, ``clock()``, ``sleep(seconds)``), as :class:`mixip.simulators.scene.Scene`
    does; ``mixip.simulators.make(name)`` builds one.
    """


@hookspec
def mixip_register_commands(registry: Registry) -> None:
    """Register subcommands of the ``mixip`` command line (called when it starts).

    A factory takes no arguments and returns an object with ``help`` (one line),
    ``add_arguments(parser)`` (an ``argparse.ArgumentParser`` to fill) and
    ``run(args, out) -> int`` (``out`` prints one line of the result; return the exit
    status). A name of a built-in command (``fit``, ``run``, ...) is left to the built-in
    one. ``mixip sim`` is registered this way by mixip's simulators. A command that also
    has ``scene_demo(scene, out_dir, *, plot, seed, say) -> dict`` runs
    ``mixip demo --scene NAME`` (``say`` prints a line of progress).
    """
