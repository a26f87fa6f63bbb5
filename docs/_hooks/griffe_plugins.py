"""griffe extension: make the ``mixip.plugins`` modules collectable by mkdocstrings.

The package maps ``mixip`` to ``core/`` and ``mixip.plugins`` to ``plugins/``; griffe's
finder looks for ``mixip/plugins`` inside ``core/`` and, inspecting ``mixip``, finds no
``plugins`` attribute (core never imports the plugins). As soon as the members of
``mixip`` are loaded, this extension imports the documented plugin modules and attaches
their inspected models.
"""

from __future__ import annotations

import griffe

#: the plugin modules the API reference documents
MODULES = ("mixip.plugins.safety",)


class PluginModules(griffe.Extension):
    """Attach inspected ``mixip.plugins.*`` modules to the ``mixip`` package."""

    def on_module_members(self, *, mod: griffe.Module, **kwargs) -> None:  # noqa: D102
        if mod.path != "mixip" or "plugins" in mod.members:
            return
        plugins = griffe.inspect("mixip.plugins")
        mod.set_member("plugins", plugins)
        for path in MODULES:
            griffe.dynamic_import(path)
            plugins.set_member(path.rsplit(".", 1)[1], griffe.inspect(path))
