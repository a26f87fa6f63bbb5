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
    code, out, err = run(["fit", str(folder / "train"), "--agents", "leader:6,follower:6",
                          "--observed", "leader", "-o", str(model), "--n-basis", "8"], capsys)
    assert code == 0 and "fitted 12 demonstrations" in out and model.exists()
    # progress on stderr as each stage starts, with the seconds so far
    stages = [line for line in err.splitlines() if line.startswith("[")]
    assert [s.split("] ", 1)[1].split(" ")[0:2] for s in stages] == [
        ["basis", "weights"], ["the", "covariance"], ["the", "weight"]]
    assert stages[0].startswith("[   0.0 s] basis weights of 12 demonstrations")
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
    handlers = [c for c in rows if c.startswith("  in handler ")]
    assert handlers == [f"  in handler {n!r}" for n in
                        ("validate", "phase", "condition", "strategy", "safety", "command")]
    assert all(rows[c]["unit"] == "us" and rows[c]["value"] > 0 for c in handlers)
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


# ----------------------------------------------------------- the defects of a new user
def _fit(folder, capsys, *extra):
    model = folder / "model.npz"
    code, out, err = run(["fit", str(folder / "train"), "--agents", "leader:6,follower:6",
                          "--observed", "leader", "-o", str(model), "--n-basis", "8",
                          "--overwrite", *extra], capsys)
    assert code == 0, err
    return model


def test_version_and_python_dash_m(capsys):
    import subprocess
    import sys

    import mixip

    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"mixip {mixip.__version__}"
    done = subprocess.run([sys.executable, "-m", "mixip", "--version"], capture_output=True,
                          text=True, check=True)
    assert done.stdout.strip() == f"mixip {mixip.__version__}"


def test_every_option_has_help_and_its_default(capsys):
    for command in ("fit", "predict", "bench", "demo"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = capsys.readouterr().out
        assert "(default:" in text, command
    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    text = capsys.readouterr().out
    for option in ("--strategy", "--labels", "--calibration", "--mixture-param",
                   "--phase-param", "--random-state", "--noise-correlation"):
        assert option in text


def test_fit_sets_strategy_labels_calibration_and_backend_parameters(folder, capsys):
    import mixip

    labels = ",".join(["0"] * 6 + ["1"] * 6)
    model = _fit(folder, capsys, "--mixture", "gmm", "--mixture-param", "n_components=2",
                 "--labels", labels, "--phase", "bip", "--phase-param", "n_velocities=3",
                 "--random-state", "5", "--noise-correlation", "0")
    loaded = mixip.load_model(model)
    assert loaded.mixture_.n_components == 2
    assert loaded.backends_["phase"][1].params()["n_velocities"] == 3
    assert loaded.random_state == 5 and loaded.noise_correlation_ == 0.0
    (folder / "labels.txt").write_text("\n".join(labels.split(",")))
    model = _fit(folder, capsys, "--labels", str(folder / "labels.txt"), "--strategy",
                 "one-to-one", "--calibration", "cv")
    loaded = mixip.load_model(model)
    assert loaded.strategy == "one-to-one" and loaded.calibration_ is not None


@pytest.mark.parametrize(("extra", "message"), [
    (["--mixture-param", "n_components"], "--mixture-param expects KEY=VALUE"),
    (["--labels", "0,1,x"], "--labels expects integers"),
    (["--labels", "0,1"], "expected 12 labels (one per demonstration), got shape (2,)"),
    (["--n-basis", "1000"], "n_basis=1000 gives more weights per DOF than the"),
])
def test_fit_errors(folder, capsys, extra, message):
    code, _, err = run(["fit", str(folder / "train"), "--agents", "leader:6,follower:6",
                        "--observed", "leader", "-o", str(folder / "m.npz"), *extra], capsys)
    assert code == 2 and message in err and "Traceback" not in err
    assert not (folder / "m.npz").exists()


def test_predict_one_recording_and_write_its_prediction(folder, capsys):
    model = _fit(folder, capsys)
    one = folder / "held" / "demo_12.csv"
    code, out, _ = run(["predict", str(model), str(one), "--json"], capsys)
    assert code == 0 and len(json.loads(out)["demonstrations"]) == 1
    single = folder / "single"
    single.mkdir()
    (single / "run.csv").write_text(one.read_text())
    outdir = folder / "pred"
    code, out, _ = run(["predict", str(model), str(single), "--output", str(outdir),
                        "--rate", "50"], capsys)
    assert code == 0 and f"wrote {outdir / 'run.prediction.csv'}" in out
    table = np.genfromtxt(outdir / "run.prediction.csv", delimiter=",", names=True)
    traj = np.loadtxt(one, delimiter=",")
    assert len(table) == len(traj)
    assert table.dtype.names[:3] == ("phase", "time_s", "follower0_mean")
    np.testing.assert_allclose(table["time_s"][-1], (len(traj) - 1) / 50)
    assert np.all(table["follower0_low95"] < table["follower0_mean"])
    assert np.all(table["follower0_mean"] < table["follower0_high95"])
    assert table["observed"].sum() == round(0.5 * len(traj))
    # the same as the Python API
    import mixip

    m = mixip.load_model(model)
    phases = mixip.DemonstrationSet([traj], m.agents_).phases(0)
    n = round(0.5 * len(traj))
    pred = m.predict(traj[:n, :6], phases=phases[:n], at=phases)
    np.testing.assert_allclose(table["follower0_mean"], pred.mean[:, 0], rtol=1e-8, atol=1e-9)
    # nothing is overwritten without --overwrite
    before = (outdir / "run.prediction.csv").read_text()
    code, _, err = run(["predict", str(model), str(single), "--output", str(outdir)], capsys)
    assert code == 2 and "already exists; pass --overwrite" in err
    assert (outdir / "run.prediction.csv").read_text() == before


def test_predict_from_the_observed_agent_alone_with_npz_and_plot(folder, capsys):
    model = _fit(folder, capsys)
    leader = folder / "leader"
    leader.mkdir()
    for f in sorted((folder / "held").iterdir()):
        np.savetxt(leader / f.name, np.loadtxt(f, delimiter=",")[:, :6], delimiter=",")
    npz, png = folder / "pred.npz", folder / "pred.png"
    code, out, _ = run(["predict", str(model), str(leader), "--output", str(npz), "--plot",
                        str(png), "--json"], capsys)
    assert code == 0
    summary = json.loads(out)
    assert summary["scored"] is False and summary["mean_rmse"] is None
    assert summary["written"] == [str(npz), str(png)]
    with np.load(npz, allow_pickle=False) as saved:
        assert saved["0_mean"].shape[1] == 6 and list(saved["dof_names"])[0] == "follower[0]"
        assert np.all(saved["0_low"] < saved["0_high"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, _, err = run(["predict", str(model), str(folder / "train" / "demo_0.csv"),
                        "--plot", str(png)], capsys)
    assert code == 2 and "already exists" in err
    bad = folder / "bad"
    bad.mkdir()
    np.savetxt(bad / "x.csv", np.zeros((20, 4)), delimiter=",")
    code, _, err = run(["predict", str(model), str(bad)], capsys)
    assert code == 2 and ("has 4 columns; this model needs 12 (every agent, to score the "
                          "prediction) or 6 (the observed agent 'leader' alone") in err


def test_the_model_remembers_trim_rest(folder, capsys):
    import mixip

    rest = folder / "rest"
    for part in ("train", "held"):
        (rest / part).mkdir(parents=True)
        for f in (folder / part).iterdir():
            traj = np.loadtxt(f, delimiter=",")
            padded = np.vstack([np.repeat(traj[:1], 25, axis=0), traj,
                                np.repeat(traj[-1:], 25, axis=0)])
            np.savetxt(rest / part / f.name, padded, delimiter=",")
    model = rest / "model.npz"
    code, _, err = run(["fit", str(rest / "train"), "--agents", "leader:6,follower:6",
                        "--observed", "leader", "-o", str(model), "--n-basis", "8",
                        "--trim-rest", "1e-9"], capsys)
    assert code == 0, err
    assert mixip.load_model(model).rest_tolerance_ == 1e-9
    code, remembered, err = run(["predict", str(model), str(rest / "held"), "--json"], capsys)
    assert code == 0 and "warning" not in err
    code, explicit, _ = run(["predict", str(model), str(rest / "held"), "--json",
                             "--trim-rest", "1e-9"], capsys)
    assert json.loads(remembered)["mean_rmse"] == json.loads(explicit)["mean_rmse"]
    code, _, err = run(["predict", str(model), str(rest / "held"), "--trim-rest", "0.5"],
                       capsys)
    assert code == 0 and "warning: the model's demonstrations were trimmed with" in err


def test_predict_into_a_closed_pipe_is_quiet(folder, capsys):
    import subprocess
    import sys

    model = _fit(folder, capsys)
    cmd = (f"{sys.executable} -m mixip predict {model} {folder / 'held'} --json | head -2")
    done = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], capture_output=True,
                          text=True)
    assert done.stdout.splitlines() == ["{", '  "observed_fraction": 0.5,']
    assert "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr
    assert done.returncode == 0


def test_a_plugin_adds_a_subcommand(monkeypatch, capsys):
    import mixip
    import mixip.registry
    from mixip.registry import build_registries, get_plugin_manager

    class Hello:
        help = "say hello"

        def add_arguments(self, parser):
            parser.add_argument("--name", default="world")

        def run(self, args, out):
            out(f"hello {args.name}")
            return 3

    class Plugin:
        @mixip.hookimpl
        def mixip_register_commands(self, registry):
            registry.add("hello", Hello)
            registry.add("fit", Hello)              # a built-in name is not taken over

    regs = build_registries(get_plugin_manager(plugins=[Plugin()]))
    monkeypatch.setattr(mixip.registry, "_DEFAULT", regs)
    code, out, _ = run(["hello", "--name", "you"], capsys)
    assert (code, out) == (3, "hello you")
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "say hello" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["bench", "--plots", "figures", "--jobs", "0"],
                                  ["bench", "--plots", "figures", "--jobs", "two"]])
def test_jobs_is_checked_as_the_option_it_is(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "argument --jobs: expected a non-zero integer (-1: every core), got" in err
    assert not (tmp_path / "figures").exists()          # nothing ran
