"""Plugin manager, registries, third-party discovery and the layering rule."""

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pluggy
import pytest

import mixip
from mixip import hookspecs
from mixip.registry import Registry, build_registries, default_registries, get_plugin_manager

ROOT = Path(__file__).resolve().parents[1]


def test_builtin_backends_are_registered_through_entry_points():
    regs = build_registries(get_plugin_manager(autoload=False))
    assert {"gaussian", "vonmises"} <= set(regs.basis.names())
    assert "gaussian" in regs.mixture
    assert "known" in regs.phase
    assert "one-to-all" in regs.strategy
    assert regs.basis.get("gaussian").plugin == "bases"


def test_get_plugin_manager_is_a_fresh_factory():
    assert get_plugin_manager() is not get_plugin_manager()


def test_registry_errors():
    reg = Registry("basis")
    reg.add("gaussian", dict)
    with pytest.raises(ValueError, match="basis 'gaussian' is already registered by <direct>"):
        reg.add("gaussian", dict)
    with pytest.raises(mixip.UnknownPluginError,
                       match=r"unknown basis 'gausian'; did you mean 'gaussian'\? "
                             r"\(registered: gaussian\)"):
        reg.get("gausian")
    with pytest.raises(mixip.UnknownPluginError, match=r"unknown basis 'zzz' \(registered"):
        reg.get("zzz")
    with pytest.raises(ValueError, match="factory must be callable"):
        reg.add("x", 3)


def test_misspelled_hook_is_caught():
    class Bad:
        @mixip.hookimpl
        def mixip_register_basis(self, registry):  # missing "es"
            pass

    with pytest.raises(pluggy.PluginValidationError, match="mixip_register_basis"):
        get_plugin_manager(plugins=[Bad()])


def test_every_hook_is_documented_and_registers_a_kind():
    hooks = [n for n in dir(hookspecs) if n.startswith("mixip_")]
    assert sorted(hooks) == sorted(hookspecs.HOOK_KINDS)
    for name in hooks:
        doc = getattr(hookspecs, name).__doc__
        assert doc and "called" in doc, name


PLUGIN = '''
import numpy as np
import mixip


class StepBasis:
    """Piecewise-constant basis (a third-party example)."""

    def __init__(self, n_basis=4):
        self.n_basis = n_basis

    def __call__(self, phases):
        phases = np.atleast_1d(np.asarray(phases, dtype=float))
        idx = np.minimum((phases * self.n_basis).astype(int), self.n_basis - 1)
        return np.eye(self.n_basis)[idx]

    def derivative(self, phases):
        return np.zeros((np.atleast_1d(phases).size, self.n_basis))

    def params(self):
        return {"n_basis": self.n_basis}


@mixip.hookimpl
def mixip_register_bases(registry):
    registry.add("steps", StepBasis)
'''


@pytest.fixture()
def third_party(tmp_path, monkeypatch):
    """An installed third-party distribution: a module plus its dist-info entry point."""
    (tmp_path / "mixip_steps.py").write_text(PLUGIN)
    info = tmp_path / "mixip_steps-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mixip-steps\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[mixip]\nsteps = mixip_steps\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    default_registries(refresh=True)
    yield
    sys.modules.pop("mixip_steps", None)
    default_registries(refresh=True)


def test_third_party_plugin_is_found_and_usable_by_name(third_party, handover, monkeypatch):
    regs = default_registries(refresh=True)
    assert "steps" in regs.basis
    assert regs.basis.get("steps").plugin == "steps"
    model = mixip.InteractionPrimitives(observed="leader", basis="steps", n_basis=5)
    model.fit(handover.subset(range(10)))
    assert model.weights_.shape == (10, 12 * 5)
    monkeypatch.setenv("MIXIP_DISABLE_PLUGIN_AUTOLOAD", "1")
    assert "steps" not in default_registries(refresh=True).basis
    assert "gaussian" in default_registries().basis


def test_cli_lists_third_party_plugins(third_party):
    from mixip.cli import main

    lines = []
    assert main(["plugins"], out=lines.append) == 0
    text = "\n".join(lines)
    assert "steps" in text and "gaussian" in text and "basis" in text


# ------------------------------------------------------------------ layering (DESIGN §1)
HEAVY = {"sklearn", "statsmodels", "matplotlib", "pybullet", "filterpy", "mcap", "joblib"}


def _imports(path: Path):
    """(module imported, whether at module top level) for every import in a file."""
    tree = ast.parse(path.read_text())
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, id(node) in top
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                yield ("mixip." + (node.module or "")) if path.parent.name == "core" else (
                    "mixip.plugins." + (node.module or "")), id(node) in top
            else:
                yield node.module or "", id(node) in top


@pytest.mark.parametrize("folder", ["core", "plugins", "simulators", "sensors"])
def test_layering(folder):
    forbidden = {
        "core": ("mixip.plugins", "mixip.simulators", "mixip.sensors"),
        "plugins": ("mixip.simulators", "mixip.sensors"),
        "simulators": ("mixip.plugins",),
        "sensors": ("mixip.plugins",),
    }[folder]
    for path in (ROOT / folder).glob("*.py"):
        for module, at_top in _imports(path):
            assert not module.startswith(forbidden), f"{path.name} imports {module}"
            if at_top:
                assert module.split(".")[0] not in HEAVY, (
                    f"{folder}/{path.name} imports {module} at module level (import it lazily)")


def test_import_mixip_stays_light():
    code = textwrap.dedent("""
        import sys, mixip
        heavy = [m for m in ("scipy", "sklearn", "statsmodels", "matplotlib", "mixip.plugins")
                 if m in sys.modules]
        print(",".join(heavy))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == ""


def test_unregistered_backend_objects_work_but_cannot_be_saved(handover, tmp_path):
    class Basis:
        n_basis = 4

        def __call__(self, phases):
            return np.vander(np.atleast_1d(phases), 4, increasing=True)

        def derivative(self, phases):
            return np.zeros((np.atleast_1d(phases).size, 4))

        def params(self):
            return {}

    model = mixip.InteractionPrimitives(observed="leader", basis=Basis()).fit(
        handover.subset(range(10)))
    with pytest.raises(ValueError, match="cannot save a model whose basis is an unregistered"):
        model.save(tmp_path / "m.npz")
