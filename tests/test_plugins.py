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


_PACKAGES = {"core": "mixip", "plugins": "mixip.plugins", "simulators": "mixip.simulators",
             "sensors": "mixip.sensors"}


def _imports(path: Path):
    """(module imported, whether at module top level) for every import in a file."""
    folders = path.relative_to(ROOT).parts[:-1]
    package = [*_PACKAGES[folders[0]].split("."), *folders[1:]]
    tree = ast.parse(path.read_text())
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, id(node) in top
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                yield ".".join([*base, *([node.module] if node.module else [])]), id(node) in top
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
    for path in (ROOT / folder).rglob("*.py"):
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


def test_no_plugin_reads_a_private_attribute_of_the_model():
    """Plugins see the model only through mixip.interfaces.FittedModel and public names."""
    import ast
    from pathlib import Path

    import mixip.plugins

    offences = []
    for path in sorted(Path(mixip.plugins.__file__).parent.glob("*.py")):
        source = path.read_text()
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") \
                    and not node.attr.startswith("__"):
                owner = ast.get_source_segment(source, node.value) or ""
                if "model" in owner or "session" in owner:
                    offences.append(f"{path.name}:{node.lineno}: {owner}.{node.attr}")
    assert offences == []


def test_sessions_start_phase_estimators_with_the_fitted_view(fitted):
    import copy
    import dataclasses

    from mixip.interfaces import FittedModel, as_fitted

    seen = []
    known = fitted.backends_["phase"][1]

    class Spy:
        def start(self, model):
            seen.append(model)
            return known.start(model)

        def params(self):
            return {}

    spied = copy.copy(fitted)
    spied.backends_ = {**fitted.backends_, "phase": ("spy", Spy())}
    spied.session().step(np.zeros(6), phase=0.5)
    spied.predict(np.zeros((2, 6)), phases=[0.1, 0.2])
    view = fitted.fitted_
    assert len(seen) == 2 and all(s is view for s in seen)
    assert isinstance(view, FittedModel) and as_fitted(fitted) is view
    assert view.observation_noise == fitted.observation_noise_
    assert view.noise_correlation == fitted.noise_correlation_
    assert view.noise_white_fraction == fitted.noise_white_fraction_
    np.testing.assert_array_equal(view.observed_weights, fitted.weights_[:, fitted._obs_idx])
    assert view.n_observed_dofs == 6 and view.dof_names == tuple(fitted.dof_names_)
    with pytest.raises(ValueError, match="expected a fitted InteractionPrimitives or a "
                                         "mixip.interfaces.FittedModel, got int"):
        as_fitted(3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        view.observation_noise = 1.0
