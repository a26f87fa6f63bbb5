"""The scenes' gymnasium ids, registered on import.

``import mixip.simulators.registration`` (or ``import mixip.simulators`` once gymnasium is
imported) makes ``gymnasium.make("mixip/Handover-v0")`` work; without any import first,
``gymnasium.make("mixip.simulators.registration:mixip/Handover-v0")`` does. gymnasium 1.x
finds third-party environments only through such imports (it dropped the ``gymnasium.envs``
entry-point group in 1.0).
"""

from __future__ import annotations

import gymnasium

__all__ = ["GYMNASIUM_IDS"]

GYMNASIUM_IDS = {
    "handover": ("mixip/Handover-v0", "mixip.simulators.handover:Handover"),
    "handover-tools": ("mixip/HandoverTools-v0", "mixip.simulators.handover:HandoverTools"),
    "high-five": ("mixip/HighFive-v0", "mixip.simulators.high_five:HighFive"),
    "mobile-meet": ("mixip/MobileMeet-v0", "mixip.simulators.relay:MobileMeet"),
    "brigade": ("mixip/Brigade-v0", "mixip.simulators.relay:Brigade"),
}
"""Scene name -> (gymnasium id, entry point)."""

for _id, _entry_point in GYMNASIUM_IDS.values():
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point=_entry_point)
