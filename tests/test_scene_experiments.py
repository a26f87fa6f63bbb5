"""The reference's figures 6.1-6.8 from a scene: ``mixip bench --plots DIR --scene NAME``."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="pybullet is not installed (pip install 'mixip[sim]')")
pytest.importorskip("matplotlib", reason="matplotlib is not installed (pip install 'mixip[plot]')")

from mixip.bench.plots import _png_software  # noqa: E402
from mixip.cli import main  # noqa: E402
from mixip.simulators.experiments import (  # noqa: E402
    DATA_FILE,
    FILES,
    PARAMETERS,
    SceneSweepSettings,
    write_scene_plots,
)

TINY = SceneSweepSettings(scene="handover", phase="known", n_components=(1, 2), n_basis=(10,),
                          n_demos=(6, 8), default_components=1, default_basis=10,
                          default_demos=8, episodes=1)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    folder = tmp_path_factory.mktemp("figures")
    sweeps, paths = write_scene_plots(folder, "handover", settings=TINY, repeats=1)
    return folder, sweeps, paths


def test_every_figure_and_the_numbers_are_written_and_marked(written):
    folder, sweeps, paths = written
    assert sorted(p.name for p in paths) == sorted(FILES)
    for path in paths[:-1]:
        assert _png_software(path) == "mixip bench --plots"
    data = json.loads((folder / DATA_FILE).read_text(encoding="utf-8"))
    assert data["written_by"] == "mixip bench --plots"
    assert data["settings"]["episodes"] == 1
    assert [s["parameter"] for s in data["sweeps"]] == list(PARAMETERS)
    assert data["sweeps"][0]["success"] == sweeps[0].success.tolist()


def test_each_sweep_varies_one_setting_and_shares_the_default_point(written):
    _, sweeps, _ = written
    by = {s.parameter: s for s in sweeps}
    assert by["n_components"].values.tolist() == [1, 2]
    assert by["n_demos"].fixed == {"n_components": 1, "n_basis": 10, "phase": "known",
                                   "episodes": 1}
    # (K=1, N=10, 8 demos) is in all three sweeps: measured once, the same numbers
    default = [(s.success[i], s.distance[i], s.step_time[i]) for s, i in
               ((by["n_components"], 0), (by["n_basis"], 0), (by["n_demos"], 1))]
    assert default[0] == default[1] == default[2]
    for s in sweeps:
        assert np.all((0 <= s.success) & (s.success <= 1))
        assert np.all(s.step_time > 0)


def test_a_file_it_did_not_write_is_never_replaced(tmp_path):
    (tmp_path / "mixip-fig6.5.png").write_bytes(b"my own figure")
    with pytest.raises(FileExistsError, match="mixip-fig6.5.png' exists and was not written"):
        write_scene_plots(tmp_path, "handover", settings=TINY)
    assert (tmp_path / "mixip-fig6.5.png").read_bytes() == b"my own figure"


@pytest.mark.parametrize(("change", "message"), [
    ({"n_basis": ()}, r"n_basis must name at least one value, got \(\)"),
    ({"n_components": (3, 2)}, r"n_components must be strictly increasing, got \(3, 2\)"),
    ({"n_demos": (1, 5)}, r"n_demos entries must be >= 2 \(a fit needs two\), got \(1, 5\)"),
    ({"episodes": 0}, "episodes must be an integer >= 1, got 0"),
])
def test_bad_settings_are_named(change, message):
    with pytest.raises(ValueError, match=message):
        SceneSweepSettings(**change)


def test_the_cli_needs_a_folder_for_the_scene_figures(capsys):
    assert main(["bench", "--scene", "handover"]) != 0
    assert "--scene needs --plots DIR" in capsys.readouterr().err
