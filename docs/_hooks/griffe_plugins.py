"""griffe extension: make the modules of mixip's subpackages collectable by mkdocstrings.

The package maps ``mixip`` to ``core/``, ``mixip.plugins`` to ``plugins/`` and
``mixip.sensors`` to ``sensors/``; griffe's finder looks for ``mixip/plugins`` inside
``core/`` and, inspecting ``mixip``, finds no ``plugins`` attribute (core never imports
its subpackages). As soon as the members of ``mixip`` are loaded, this extension imports
the documented modules and attaches their inspected models.
"""

from __future__ import annotations

import griffe

#: subpackage -> the modules of it the API reference documents
MODULES = {
    "plugins": ("safety",),
    "sensors": ("skeleton", "skeleton_osc", "lsl", "ur_rtde", "ur_rtde_backend", "fake_ur",
                "mcap_log", "replay", "kinematic"),
    "simulators": ("scene", "handover", "high_five", "relay", "recording", "episodes",
                   "evaluation", "experiments", "video", "ur_models", "kinematics",
                   "task_space"),
}


class PluginModules(griffe.Extension):
    """Attach the inspected modules of ``mixip``'s subpackages to ``mixip``."""

    def on_module_members(self, *, mod: griffe.Module, **kwargs) -> None:  # noqa: D102
        if mod.path != "mixip":
            return
        for package, modules in MODULES.items():
            if package in mod.members:
                continue
            inspected = griffe.inspect(f"mixip.{package}")
            mod.set_member(package, inspected)
            for name in modules:
                path = f"mixip.{package}.{name}"
                griffe.dynamic_import(path)
                inspected.set_member(name, griffe.inspect(path))
