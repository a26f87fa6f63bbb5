"""Multi-agent strategies (thesis §3.4). ``one-to-all``: one joint distribution (eq. 3.51)."""

from __future__ import annotations

from typing import Any

from mixip.hookspecs import hookimpl
from mixip.interfaces import Link

__all__ = ["OneToAll"]


class OneToAll:
    """A single interaction primitive over the observed agent and all controlled agents.

    The weight vector stacks every agent's weights (eq. 3.51); one conditioning on the
    observed agent predicts all controlled agents at once.
    """

    def plan(self, agent_names: tuple[str, ...], observed: str) -> list[Link]:
        """One link from ``observed`` to every other agent, in agent order."""
        return [Link(observed, tuple(n for n in agent_names if n != observed))]

    def params(self) -> dict[str, Any]:
        """No parameters."""
        return {}


@hookimpl
def mixip_register_strategies(registry) -> None:
    """Register the built-in strategies."""
    registry.add("one-to-all", OneToAll,
                 description="one joint distribution over all agents (eq. 3.51)")
