"""Registration of mixip's own simulated scenes (the ``simulators`` entry point).

The factories import pybullet and gymnasium only when a scene is built, so building the
registries stays light.
"""

from __future__ import annotations

from typing import Any

from mixip.hookspecs import hookimpl


def handover(**params: Any) -> Any:
    """Two UR10 arms hand a tool over: picked from a rack, taken, put on the other rack."""
    from .handover import Handover

    return Handover(**params)


def handover_tools(**params: Any) -> Any:
    """The handover with three tools on three racks: three tasks, no labels needed."""
    from .handover import HandoverTools

    return HandoverTools(**params)


def high_five(**params: Any) -> Any:
    """A person raises a hand (a skeleton at 30 Hz); a UR5 meets the palm with its paddle."""
    from .high_five import HighFive

    return HighFive(**params)


def mobile_meet(**params: Any) -> Any:
    """Two mobile manipulators meet at a random point on a 1.5 m circle to pass a tool."""
    from .relay import MobileMeet

    return MobileMeet(**params)


def brigade(**params: Any) -> Any:
    """3-5 mobile manipulators pass a tool from a random platform down a chain."""
    from .relay import Brigade

    return Brigade(**params)


@hookimpl
def mixip_register_scenes(registry: Any) -> None:
    """The pybullet scenes: the handovers, the high five and the mobile relays."""
    registry.add("handover", handover)
    registry.add("handover-tools", handover_tools)
    registry.add("high-five", high_five)
    registry.add("mobile-meet", mobile_meet)
    registry.add("brigade", brigade)


@hookimpl
def mixip_register_commands(registry: Any) -> None:
    """``mixip sim record`` and ``mixip sim eval``."""
    from .cli import SimCommand

    registry.add("sim", SimCommand, description=SimCommand.help)
