"""``mixip bench --plots``: the K sweep, its figures, its files, and the 240-D bench rows."""

import json
import sys

import numpy as np
import pytest

import mixip
import mixip.bench.plots as bp
from mixip.bench.mixtures import _responsibility_rows, responsibility_case
from mixip.cli import main

TINY = bp.SweepSettings(n_tasks=(3,), ks=(1, 3), train_per_task=8, test_per_task=3,
                        n_basis=8, fit_repeats=1)


@pytest.fixture(scope="module")
def sweeps():
    return bp.sweep_components(TINY, repeats=1)


def test_sweep_measures_every_estimator_and_k(sweeps):
    assert [(s.mixture, s.n_tasks) for s in sweeps] == [("gmm", 3), ("mppca", 3)]
    for s in sweeps:
        assert s.fraction == TINY.fraction
        np.testing.assert_array_equal(s.ks, [1, 3])
        for values in (s.rmse, s.accuracy, s.fit_time, s.update_time):
            assert values.shape == (2,) and np.all(np.isfinite(values))
        assert np.all(s.fit_time > 0) and np.all(s.update_time > 0)
        assert np.all((s.accuracy >= 0) & (s.accuracy <= 1))
        assert np.all(s.rmse > 0)
        # one component stands for one task: exactly the third of the held-out demos
        assert s.accuracy[0] == pytest.approx(1 / 3)
        # as many components as tasks: the tasks are recognised, the prediction improves
        assert s.accuracy[1] >= 0.9 and s.rmse[1] < s.rmse[0]


def test_sweep_on_two_processes_measures_the_same_errors(sweeps):
    pytest.importorskip("joblib")
    parallel = bp.sweep_components(TINY, repeats=1, n_jobs=2)
    assert [(s.mixture, s.n_tasks) for s in parallel] == [(s.mixture, s.n_tasks) for s in sweeps]
    for a, b in zip(parallel, sweeps, strict=True):
        np.testing.assert_array_equal(a.rmse, b.rmse)
        np.testing.assert_array_equal(a.accuracy, b.accuracy)
        assert np.all(a.fit_time > 0) and np.all(a.update_time > 0)


def test_component_sweep_figure_has_a_panel_per_metric_and_a_line_per_sweep(sweeps):
    import matplotlib

    matplotlib.use("Agg")
    from mixip.plotting import plot_component_sweep

    fig = plot_component_sweep(sweeps, [["rmse", "accuracy", "fit_time"]], title="t")
    axes = fig.get_axes()
    assert len(axes) == 3 and fig._suptitle.get_text() == "t"
    for ax, metric in zip(axes, ("rmse", "accuracy", "fit_time"), strict=True):
        data = [line for line in ax.get_lines() if line.get_marker() == "o"]
        assert len(data) == len(sweeps)            # plus one dotted line per task count
        scale = mixip.plotting.SWEEP_METRICS[metric][0]
        np.testing.assert_allclose(data[0].get_ydata(), getattr(sweeps[0], metric) * scale)
    assert axes[2].get_yscale() == "log"
    assert [t.get_text() for t in axes[0].get_legend().get_texts()] == ["gmm, 3 tasks",
                                                                       "mppca, 3 tasks"]
    again = plot_component_sweep(sweeps, [["update_time"]], fig=fig)
    assert again is fig and len(fig.get_axes()) == 1
    with pytest.raises(ValueError, match=r"unknown metrics \['speed'\]; expected some of"):
        plot_component_sweep(sweeps, [["speed"]])
    with pytest.raises(ValueError, match="rectangular grid"):
        plot_component_sweep(sweeps, [["rmse"], ["rmse", "accuracy"]])
    with pytest.raises(ValueError, match="at least one sweep"):
        plot_component_sweep([], [["rmse"]])


def test_format_sweeps_prints_the_numbers(sweeps):
    text = bp.format_sweeps(sweeps)
    lines = text.splitlines()
    assert lines[0].split() == ["mixture", "tasks", "K", "RMSE", "[rad]", "accuracy", "fit",
                                "[ms]", "update", "[us]"]
    assert len(lines) == 2 + 4
    first = lines[2].split()
    assert first[:3] == ["gmm", "3", "1"] and float(first[3]) == round(sweeps[0].rmse[0], 4)


def test_plots_are_written_and_marked_and_rewritten(sweeps, tmp_path):
    out = tmp_path / "figs"
    paths = bp.plot_sweeps(sweeps, out)
    assert [p.name for p in paths] == list(bp.FIGURES.values())
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert bp._png_software(p) == "mixip bench --plots"
    other = out / "notes.txt"
    other.write_text("keep me")
    again = bp.plot_sweeps(sweeps, out)              # our own files are replaced
    assert again == paths and other.read_text() == "keep me"


@pytest.mark.parametrize("name", [*bp.FIGURES.values(), bp.DATA_FILE])
def test_a_foreign_file_of_our_name_is_never_replaced(sweeps, tmp_path, name):
    foreign = tmp_path / name
    foreign.write_bytes(b"\x89PNG\r\n\x1a\n precious" if name.endswith(".png") else b"{}")
    before = foreign.read_bytes()
    with pytest.raises(FileExistsError, match=rf"'{tmp_path / name}' exists and was not "
                                              r"written by mixip bench --plots"):
        bp.plot_sweeps(sweeps, tmp_path)
    assert foreign.read_bytes() == before


def test_plot_dir_errors(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(FileExistsError, match=r"--plots expects a folder, but '.*afile' is a "
                                              r"file"):
        bp.prepare_plot_dir(afile)
    deep = tmp_path / "missing" / "figs"
    with pytest.raises(FileNotFoundError, match=r"cannot be created: its parent '.*missing' "
                                                r"does not exist"):
        bp.prepare_plot_dir(deep)
    assert not (tmp_path / "missing").exists()
    assert bp.prepare_plot_dir(tmp_path / "new") == tmp_path / "new"
    assert (tmp_path / "new").is_dir()


@pytest.mark.parametrize(("changes", "message"), [
    ({"ks": (3, 1)}, r"ks must be strictly increasing, got \(3, 1\)"),
    ({"ks": ()}, r"ks must name at least one number of components"),
    ({"ks": (0, 2)}, r"ks entries must be an integer >= 1, got 0"),
    ({"n_tasks": (3, 5), "train_per_task": 2}, r"ks must not exceed the smallest training "
                                               r"set \(6 demonstrations\), got K = 8"),
    ({"mixtures": ()}, r"mixtures must be a non-empty tuple of registered names"),
    ({"fraction": 0.0}, r"fraction must be in \(0, 1\], got 0.0"),
])
def test_bad_settings(changes, message):
    with pytest.raises(ValueError, match=message):
        bp.SweepSettings(**changes)


def test_unknown_mixture_is_a_clear_error():
    with pytest.raises(mixip.UnknownPluginError, match="gmn"):
        bp.sweep_components(bp.SweepSettings(mixtures=("gmn",), n_tasks=(3,), ks=(1,),
                                             train_per_task=4, test_per_task=1, n_basis=6))


# ----------------------------------------------------------------------------- the CLI
def run(argv, capsys):
    lines = []
    code = main(argv, out=lines.append)
    return code, "\n".join(lines), capsys.readouterr().err


@pytest.fixture()
def tiny_quick(monkeypatch):
    monkeypatch.setattr(bp, "QUICK", TINY)


def test_cli_writes_the_figures_and_the_numbers(tiny_quick, tmp_path, capsys):
    out_dir = tmp_path / "figs"
    code, out, err = run(["bench", "--quick", "--plots", str(out_dir)], capsys)
    assert code == 0, err
    assert "RMSE [rad]" in out and "K sweep: gmm on the 3-task handover" in err
    names = [*bp.FIGURES.values(), bp.DATA_FILE]
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(names)
    for name in names:
        assert f"wrote {out_dir / name}" in out
    data = json.loads((out_dir / bp.DATA_FILE).read_text())
    assert data["written_by"] == "mixip bench --plots"
    assert data["settings"]["ks"] == [1, 3]
    printed = {(line.split()[0], int(line.split()[2])): float(line.split()[3])
               for line in out.splitlines() if line.startswith(("gmm ", "mppca "))}
    for sweep in data["sweeps"]:
        assert len(sweep["rmse"]) == len(sweep["ks"]) == 2
        for k, rmse in zip(sweep["ks"], sweep["rmse"], strict=True):
            assert printed[(sweep["mixture"], k)] == round(rmse, 4)
    # a second run replaces its own files
    code, _, err = run(["bench", "--quick", "--plots", str(out_dir), "--json"], capsys)
    assert code == 0, err


def test_cli_json_with_plots_keeps_stdout_a_list_of_rows(tiny_quick, tmp_path, capsys):
    code, out, _ = run(["bench", "--quick", "--json", "--plots", str(tmp_path)], capsys)
    assert code == 0
    assert json.loads(out) == []                    # no table group asked for
    assert (tmp_path / bp.DATA_FILE).is_file()


def _missing_parent(folder):
    return folder / "missing" / "figs"


def _a_file(folder):
    (folder / "afile").write_text("x")
    return folder / "afile"


def _foreign_figure(folder):
    (folder / "mixip-k-time.png").write_text("mine")
    return folder


@pytest.mark.parametrize(("make", "message"), [
    (_missing_parent, "cannot be created: its parent"),
    (_a_file, "--plots expects a folder, but"),
    (_foreign_figure,
     "mixip-k-time.png' exists and was not written by mixip bench --plots; move it away"),
])
def test_cli_bad_plot_dir_is_one_clear_line(make, message, tmp_path, capsys):
    target = make(tmp_path)
    code, out, err = run(["bench", "--quick", "--only", "core", "--plots", str(target)],
                         capsys)
    assert code == 2 and out == ""                  # nothing ran
    assert err.startswith("mixip bench: error: ") and message in err
    assert "Traceback" not in err


def test_cli_without_matplotlib_fails_before_any_run(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)      # import matplotlib fails
    code, out, err = run(["bench", "--quick", "--only", "core", "--plots", str(tmp_path)],
                         capsys)
    assert code == 2 and out == ""
    assert "mixip bench: error: --plots needs matplotlib: pip install 'mixip[plot]'" in err


# ------------------------------------------------- exact responsibilities in 240 dims
def test_responsibility_case_is_exact_in_240_dimensions():
    case = responsibility_case()
    assert case.model.observed_prior_.means.shape[1] == 240
    np.testing.assert_allclose(case.exact, [0.88, 0.12], atol=1e-9)
    assert case.log10_det < -308                    # a density-space det would be 0.0
    ours = case.model.condition(case.readings, phases=case.phases).responsibilities
    np.testing.assert_allclose(ours, case.exact, atol=1e-9)


def test_responsibility_rows_in_the_mixture_table():
    rows = {r.case.strip(): r for r in _responsibility_rows()}
    err = rows["responsibilities in 240 dims: max |mixip - exact|"]
    assert 0 <= err.value <= 1e-9
    p1 = rows["p(k=1 | readings), mixip (baseline = exact)"]
    assert p1.value == pytest.approx(0.88, abs=1e-9) and p1.ratio == pytest.approx(1.0)
    assert rows["log10 det of the readings' predictive covariance"].value < -308
