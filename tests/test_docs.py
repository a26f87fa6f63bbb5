"""Hold the documentation to the code.

- the site builds with ``mkdocs build --strict`` (broken links, anchors and API directives
  fail the build);
- every Python block of the tutorial pages runs, in order, in an empty folder;
- every hook is documented and named in the plugin guide;
- every public name is in the API reference;
- the worked plugin example of the plugin guide works when installed through the ``mixip``
  entry-point group;
- the methods the pages name exist.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mixip
import mixip.hookspecs
from mixip.registry import DISABLE_AUTOLOAD_ENV, default_registries

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
RUNNABLE_PAGES = ("index.md", "getting-started.md", "mixtures.md", "agents.md", "runtime.md")
SKIP_MARK = "<!-- skip -->"

_FENCE = re.compile(r"^(?P<indent>[ \t]*)```(?P<lang>[\w+-]*)[^\n]*\n(?P<body>.*?)^(?P=indent)```",
                    re.S | re.M)


def _read(page: str) -> str:
    return (DOCS / page).read_text(encoding="utf-8")


def code_blocks(text: str, lang: str = "python") -> list[tuple[int, str, bool]]:
    """Return ``(line, code, skipped)`` of every fenced block in language ``lang``."""
    blocks = []
    for match in _FENCE.finditer(text):
        if match.group("lang") != lang:
            continue
        before = text[:match.start()].rstrip("\n").split("\n")
        previous = next((line.strip() for line in reversed(before) if line.strip()), "")
        indent = match.group("indent")
        body = "\n".join(line[len(indent):] if line.startswith(indent) else line
                         for line in match.group("body").split("\n"))
        line_no = text.count("\n", 0, match.start()) + 2
        blocks.append((line_no, body, previous == SKIP_MARK))
    return blocks


# --------------------------------------------------------------------------- (a) build
def _mkdocs_command() -> list[str]:
    """The ``mkdocs`` script next to the interpreter (as users run it), else ``-m mkdocs``."""
    script = Path(sys.executable).with_name("mkdocs")
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, "-m", "mkdocs"]


def test_site_builds_strict(tmp_path):
    for module in ("mkdocs", "mkdocstrings", "mkdocstrings_handlers.python", "material",
                   "pymdownx"):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{module} is not installed (pip install 'mixip[docs]' mkdocs-material)")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run(
        [*_mkdocs_command(), "build", "--strict", "--config-file", str(ROOT / "mkdocs.yml"),
         "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 0, f"mkdocs build --strict failed:\n{result.stderr[-4000:]}"
    api = (tmp_path / "site" / "api" / "index.html").read_text(encoding="utf-8")
    assert 'id="mixip.InteractionPrimitives"' in api
    assert ":meth:" not in api and ":class:" not in api, "unconverted Sphinx role in the API"


# ------------------------------------------------------------------ (b) runnable pages
@pytest.mark.parametrize("page", RUNNABLE_PAGES)
def test_page_code_blocks_run(page, tmp_path, monkeypatch):
    blocks = code_blocks(_read(page))
    assert blocks, f"{page} has no python blocks"
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(DISABLE_AUTOLOAD_ENV, raising=False)
    namespace = {"__name__": "__main__"}
    for line_no, code, skipped in blocks:
        if skipped:
            continue
        try:
            exec(compile(code, f"docs/{page}:{line_no}", "exec"), namespace)
        except Exception as exc:  # pragma: no cover - the message is the point
            pytest.fail(f"docs/{page}, block at line {line_no} raised "
                        f"{type(exc).__name__}: {exc}\n\n{code}")


OTHER_PAGES = ("README.md", "docs/thesis-api.md", "docs/plugins.md")
#: Pages whose Python blocks include the scripts of examples/ (tests/test_examples.py runs them)
INCLUDING_PAGES = ("docs/examples.md",)


def test_every_page_with_python_is_run():
    pages = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
    with_code = {str(p.relative_to(ROOT)) for p in pages
                 if code_blocks(p.read_text(encoding="utf-8"))}
    run = {f"docs/{p}" for p in RUNNABLE_PAGES} | set(OTHER_PAGES) | set(INCLUDING_PAGES)
    assert with_code <= run, f"pages whose examples no test runs: {sorted(with_code - run)}"


def _user_files(folder: Path) -> None:
    """What the other pages' examples assume a user has: recordings and the worked plugin."""
    import mixip.datasets

    data = mixip.datasets.synthetic_handover(200, rng=0)
    (folder / "recordings").mkdir()
    (folder / "data").mkdir()
    for i, traj in enumerate(data.trajectories):
        np.savetxt(folder / "data" / f"jointAngles{i}.txt", traj)
        if i < 20:
            np.savetxt(folder / "recordings" / f"demo_{i}.txt", traj)
    ep_name, module_path, module_code = _plugin_example()
    package, _, module = module_path.rpartition(".")
    (folder / package).mkdir()
    (folder / package / "__init__.py").write_text("")
    (folder / package / f"{module}.py").write_text(module_code)
    dist = folder / "mixip_mybasis-0.1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mixip-mybasis\n"
                                   "Version: 0.1.0\n")
    (dist / "entry_points.txt").write_text(f"[mixip]\n{ep_name} = {module_path}\n")


@pytest.mark.parametrize("page", OTHER_PAGES)
def test_every_other_page_runs_with_a_users_files(page, tmp_path, monkeypatch):
    """The examples of the other pages run too, beside the files they say a user has."""
    blocks = [b for b in code_blocks((ROOT / page).read_text(encoding="utf-8"))
              if not b[2]]
    assert blocks, f"{page} has no python blocks"
    _user_files(tmp_path)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv(DISABLE_AUTOLOAD_ENV, raising=False)
    importlib.invalidate_caches()
    default_registries(refresh=True)
    namespace = {"__name__": "__main__"}
    try:
        for line_no, code, _ in blocks:
            try:
                exec(compile(code, f"{page}:{line_no}", "exec"), namespace)
            except Exception as exc:  # pragma: no cover - the message is the point
                pytest.fail(f"{page}, block at line {line_no} raised "
                            f"{type(exc).__name__}: {exc}\n\n{code}")
    finally:
        monkeypatch.undo()
        for name in [m for m in sys.modules if m == "mypkg" or m.startswith("mypkg.")]:
            del sys.modules[name]
        importlib.invalidate_caches()
        default_registries(refresh=True)


def test_code_block_extraction():
    text = ("a\n```python\nx = 1\n```\n<!-- skip -->\n\n```python\nboom()\n```\n"
            "  ```python\n  y = 2\n  ```\n")
    assert code_blocks(text) == [(3, "x = 1\n", False), (8, "boom()\n", True),
                                 (11, "y = 2\n", False)]


# ------------------------------------------------------------------------- (c) hooks
def _hooks() -> dict[str, object]:
    return {name: fn for name, fn in inspect.getmembers(mixip.hookspecs, inspect.isfunction)
            if name.startswith("mixip_")}


def test_every_hook_has_a_docstring_and_is_in_the_plugin_guide():
    hooks = _hooks()
    assert hooks, "no hook specifications found"
    guide = _read("plugins.md")
    for name, fn in hooks.items():
        assert (fn.__doc__ or "").strip(), f"hook {name} has no docstring"
        assert re.search(rf"\b{name}\b", guide), f"hook {name} is not named in docs/plugins.md"
    assert set(hooks) == set(mixip.hookspecs.HOOK_KINDS), "HOOK_KINDS and the hooks differ"


def test_plugin_guide_names_only_real_hooks():
    named = set(re.findall(r"\bmixip_register_\w+", _read("plugins.md")))
    # a misspelled hook is shown on purpose in the "Errors" section
    unknown = named - set(_hooks()) - {"mixip_register_base"}
    assert not unknown, f"docs/plugins.md names hooks that do not exist: {sorted(unknown)}"


def test_plugin_guide_names_the_environment_variable():
    assert DISABLE_AUTOLOAD_ENV in _read("plugins.md")


# -------------------------------------------------------------------- (d) API reference
def _directives() -> list[str]:
    return re.findall(r"^:::\s*([\w.]+)", _read("api.md"), flags=re.M)


def _resolve(target: str) -> object:
    """The module or object a ``::: target`` directive documents."""
    try:
        return importlib.import_module(target)
    except ModuleNotFoundError:
        module_name, _, attr = target.rpartition(".")
        return getattr(importlib.import_module(module_name), attr)


def test_api_directives_resolve():
    for target in _directives():
        try:
            _resolve(target)
        except (ImportError, AttributeError) as exc:
            pytest.fail(f"docs/api.md: ::: {target} does not resolve ({exc})")


def test_every_public_name_is_in_the_api_reference():
    documented = [_resolve(target) for target in _directives()]
    modules = [obj for obj in documented if inspect.ismodule(obj)]
    missing = [name for name in mixip.__all__
               if not any(getattr(mixip, name) is obj for obj in documented)
               and not any(getattr(module, name, None) is getattr(mixip, name)
                           for module in modules)]
    assert not missing, f"not in docs/api.md (directly or through a module): {missing}"


# ------------------------------------------------- (e) the worked plugin example works
def _plugin_example() -> tuple[str, str, str]:
    guide = _read("plugins.md")
    entry = re.search(r'^(\w+)\s*=\s*"([\w.]+)"\s*$', next(
        code for _, code, _ in code_blocks(guide, "toml") if "entry-points.mixip" in code),
        flags=re.M)
    assert entry, "no entry point in the pyproject example of docs/plugins.md"
    module_code = next(code for _, code, _ in code_blocks(guide)
                       if code.startswith("# mypkg/plugin.py"))
    return entry.group(1), entry.group(2), module_code


def test_worked_plugin_example_installs_through_the_entry_point(tmp_path, monkeypatch):
    ep_name, module_path, module_code = _plugin_example()
    package, _, module = module_path.rpartition(".")
    pkg_dir = tmp_path / package
    pkg_dir.mkdir()
    (pkg_dir / "__init__.py").write_text("")
    (pkg_dir / f"{module}.py").write_text(module_code)
    dist = tmp_path / "mixip_mybasis-0.1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mixip-mybasis\n"
                                   "Version: 0.1.0\n")
    (dist / "entry_points.txt").write_text(f"[mixip]\n{ep_name} = {module_path}\n")
    monkeypatch.delenv(DISABLE_AUTOLOAD_ENV, raising=False)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    importlib.invalidate_caches()
    try:
        registries = default_registries(refresh=True)
        assert "mybasis" in registries.basis
        assert registries.basis.get("mybasis").plugin == ep_name
        import mixip.datasets

        demos = mixip.datasets.synthetic_handover(12, rng=0).demonstrations()
        model = mixip.InteractionPrimitives(observed="leader", basis="mybasis",
                                            n_basis=10).fit(demos)
        model.save("mybasis.npz")
        again = mixip.load_model("mybasis.npz")
        assert type(again.basis_) is type(model.basis_)
        assert again.basis_.params() == model.basis_.params()
        if importlib.util.find_spec("mixip.testing") is not None:
            from mixip.testing import check_basis

            check_basis(registries.basis.create("mybasis", n_basis=10))
        cli = importlib.util.find_spec("mixip.cli")
        if cli is not None:
            from mixip.cli import main

            lines: list[str] = []
            assert main(["plugins"], out=lines.append) == 0
            assert any("mybasis" in line and f"[{ep_name}]" in line for line in lines)
    finally:
        monkeypatch.undo()
        for name in [m for m in sys.modules if m == package or m.startswith(package + ".")]:
            del sys.modules[name]
        importlib.invalidate_caches()
        default_registries(refresh=True)
    assert "mybasis" not in default_registries().basis


# -------------------------------------------- (f) the methods the pages name do exist
@pytest.fixture(scope="module")
def examples() -> dict[str, object]:
    """One instance of every class the pages talk about, keyed by the names they use."""
    import mixip.datasets
    from mixip.gaussian import BlockPosterior

    demos = mixip.datasets.synthetic_handover(12, rng=0).demonstrations()
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8).fit(demos)
    rows = demos[0][:20, demos.columns("leader")]
    pred = model.predict(rows, phases=demos.phases(0)[:20])
    session = model.session()
    out = session.step(rows[0], phase=0.0)
    context = mixip.StepContext(session, rows[0], 0.0, None)
    by_class = {"InteractionPrimitives": model, "Session": session, "Prediction": pred,
                "DemonstrationSet": demos, "BlockPosterior": model.observed_prior_,
                "Pipeline": session.pipeline, "StepResult": out, "StepContext": context,
                "Registry": default_registries().basis}
    assert isinstance(model.observed_prior_, BlockPosterior)
    by_variable = {"model": model, "session": session, "pred": pred, "demos": demos,
                   "out": out, "context": context}
    return {**by_class, **by_variable}


@pytest.mark.parametrize("page", sorted(p.name for p in DOCS.glob("*.md")))
def test_methods_named_in_the_pages_exist(page, examples):
    text = _read(page)
    checked = 0
    for owner, attr in re.findall(r"`(?:mixip\.(?:pipeline\.)?)?(\w+)\.(\w+)[(`\[]", text):
        if owner not in examples:
            continue
        checked += 1
        assert hasattr(examples[owner], attr), \
            f"docs/{page} names {owner}.{attr}, which does not exist"
    if page in ("getting-started.md", "thesis-api.md", "theory.md"):
        assert checked, f"no method references found in docs/{page}"
