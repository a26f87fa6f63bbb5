"""Every script of examples/ runs (with --small) and shows what it says it shows."""

import importlib
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.fixture()
def run(tmp_path, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(EXAMPLES))

    def run_example(name):
        module = importlib.import_module(name)
        try:
            result = module.main(["--small", "--out", str(tmp_path)])
        finally:
            sys.modules.pop(name, None)
        return result, capsys.readouterr().out

    return run_example


def test_every_script_is_tested():
    scripts = {p.stem for p in EXAMPLES.glob("*.py") if not p.stem.startswith("_")}
    tested = {"fit_recordings", "task_recognition", "online_phase", "three_agents",
              "custom_monitor", "plugin_basis", "log_replay", "simulated_handover"}
    assert scripts == tested


def _check_figure(result, name):
    """The example wrote its figure (the docs show it) as a PNG named after it."""
    pytest.importorskip("matplotlib")
    assert result["figure"].name == f"{name}.png"
    assert result["figure"].read_bytes()[:4] == b"\x89PNG"


def test_every_example_has_its_figure_in_the_docs():
    docs = (EXAMPLES.parent / "docs" / "examples.md").read_text(encoding="utf-8")
    for script in EXAMPLES.glob("[!_]*.py"):
        assert f"](img/{script.stem}.png)" in docs, script.stem
        assert (EXAMPLES.parent / "docs" / "img" / f"{script.stem}.png").is_file()
        assert f'--8<-- "examples/{script.name}"' in docs, script.name


def test_fit_recordings(run):
    result, out = run("fit_recordings")
    assert 0 < result["rmse"] < 0.15 and "follower RMSE after 40 % observed" in out
    _check_figure(result, "fit_recordings")


def test_task_recognition(run):
    result, out = run("task_recognition")
    assert result["correct"] >= 5 and "recognised" in out
    _check_figure(result, "task_recognition")


def test_online_phase(run):
    result, _ = run("online_phase")
    assert result["mean_phase_error"] < 0.08
    _check_figure(result, "online_phase")


def test_three_agents(run):
    result, _ = run("three_agents")
    assert set(result) == {"one-to-all", "one-to-one", "figure"}
    assert all(0 < result[s] < 0.3 for s in ("one-to-all", "one-to-one"))
    _check_figure(result, "three_agents")


def test_custom_monitor(run):
    result, _ = run("custom_monitor")
    assert result["halted"] and result["reason"].startswith("jump: command jumped")
    assert result["resumed"]
    _check_figure(result, "custom_monitor")


def test_plugin_basis(run):
    result, _ = run("plugin_basis")
    assert "bernstein" in result["names"] and "gaussian" in result["names"]
    _check_figure(result, "plugin_basis")


def test_log_replay(run):
    pytest.importorskip("mcap", reason="mcap is not installed (pip install 'mixip[sensors]')")
    result, out = run("log_replay")
    assert result["replayed"] == result["readings"] > 100
    assert result["final_phase"] > 0.9
    assert result["demonstrations"] == 21 and "learned the logged run" in out
    _check_figure(result, "log_replay")


def test_simulated_handover(run):
    pytest.importorskip("pybullet", reason="pybullet is not installed (pip install 'mixip[sim]')")
    result, out = run("simulated_handover")
    assert 0.0 <= result["success_rate"] <= 1.0 and result["realtime_factor"] > 1.0
    assert "held-out episodes" in out
    _check_figure(result, "simulated_handover")
