"""The command line: fit, predict, plugins, bench, demo and their errors."""

import json

import numpy as np
import pytest

from mixip.cli import main, parse_agents
from mixip.datasets import synthetic_handover


@pytest.fixture()
def folder(tmp_path):
    data = synthetic_handover(14, rng=4)
    train, held = tmp_path / "train", tmp_path / "held"
    train.mkdir()
    held.mkdir()
    for i, traj in enumerate(data.trajectories):
        target = train if i < 12 else held
        np.savetxt(target / f"demo_{i}.csv", traj, delimiter=",")
    return tmp_path


def run(argv, capsys):
    lines = []
    code = main(argv, out=lines.append)
    return code, "\n".join(lines), capsys.readouterr().err


def test_fit_then_predict(folder, capsys):
    model = folder / "model.npz"
    code, out, _ = run(["fit", str(folder / "train"), "--agents", "leader:6,follower:6",
                        "--observed", "leader", "-o", str(model), "--n-basis", "8"], capsys)
    assert code == 0 and "fitted 12 demonstrations" in out and model.exists()
    code, out, _ = run(["predict", str(model), str(folder / "held"), "--observed-fraction",
                        "0.5", "--json"], capsys)
    assert code == 0
    result = json.loads(out)
    assert result["observed_fraction"] == 0.5 and len(result["demonstrations"]) == 2
    assert 0 < result["mean_rmse"] < 0.3
    code, out, _ = run(["predict", str(model), str(folder / "held")], capsys)
    assert code == 0 and "mean RMSE of the controlled agents (50% observed)" in out


def test_fit_refuses_to_overwrite(folder, capsys):
    model = folder / "model.npz"
    model.write_text("precious")
    code, _, err = run(["fit", str(folder / "train"), "--agents", "leader:6,follower:6",
                        "--observed", "leader", "-o", str(model)], capsys)
    assert code == 2 and "already exists; pass --overwrite" in err
    assert model.read_text() == "precious"
    code, _, err = run(["fit", str(folder / "train"), "--agents", "leader:6,follower:6",
                        "--observed", "leader", "-o", str(model), "--overwrite"], capsys)
    assert code == 2 and "it is not a mixip model file" in err
    assert model.read_text() == "precious"


@pytest.mark.parametrize(("argv", "message"), [
    (["fit", "nowhere", "--agents", "a:6,b:6", "--observed", "a", "-o", "m.npz"],
     "demonstration folder 'nowhere' does not exist"),
    (["fit", ".", "--agents", "a6,b:6", "--observed", "a", "-o", "m.npz"],
     "--agents expects NAME:DOFS"),
    (["predict", "missing.npz", "."], "model file 'missing.npz' does not exist"),
])
def test_errors_are_one_clear_line(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(argv, capsys)
    assert code == 2
    assert message in err and "Traceback" not in err


def test_predict_fraction_checked(folder, capsys):
    model = folder / "m.npz"
    run(["fit", str(folder / "train"), "--agents", "leader:6,follower:6", "--observed",
         "leader", "-o", str(model)], capsys)
    code, _, err = run(["predict", str(model), str(folder / "held"), "--observed-fraction",
                        "1.5"], capsys)
    assert code == 2 and "--observed-fraction must be in (0, 1], got 1.5" in err


def test_parse_agents():
    agents = parse_agents("leader:6, follower:7")
    assert [(a.name, a.dofs) for a in agents] == [("leader", 6), ("follower", 7)]


def test_bench_json_has_every_case_and_baselines(capsys):
    """Every group but ``agents`` (its rows are checked in tests/test_bench_agents.py)."""
    code, out, _ = run(["bench", "--quick", "--json", "--only", "core,family,mixtures,phase"],
                       capsys)
    assert code == 0
    rows = {r["case"]: r for r in json.loads(out)}
    assert any(c.startswith("few, cv floor (default)") for c in rows)
    assert any(c.startswith("handover, phase=bip: RMSE at 50%") for c in rows)
    update = rows["sequential update, 12 DOF x 15 bases (180 weights)"]
    assert update["unit"] == "us" and update["baseline"] > 0 and update["ratio"] > 0
    assert any(c.startswith("batch conditioning") for c in rows)
    assert any(c.startswith("fit 200 demonstrations") for c in rows)
    assert "import mixip" in rows
    coverage = [r for c, r in rows.items() if c.lstrip().startswith("coverage")]
    assert len(coverage) == 6 and all(50 < r["value"] <= 100 for r in coverage)
    for pct in (30, 50, 80):
        plain = rows[f"  coverage of the 95% band at {pct}%"]["value"]
        assert rows[f"  coverage at {pct}% with calibration='cv'"]["value"] >= plain


def test_demo_prints_figures_and_writes_the_plot(tmp_path, capsys):
    code, out, _ = run(["demo", "--out", str(tmp_path)], capsys)
    assert code == 0
    assert "30%" in out and "50%" in out and "80%" in out and "Hz" in out
    png = tmp_path / "mixip-demo.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
