"""Smoke test of benchmarks/peers.py: a quick run on one small family member."""

import json
import math

import pytest
from conftest import benchmark_script

MIXIP_ROWS = ("mixip-known", "mixip-bip")


@pytest.fixture(scope="module")
def peers():
    with benchmark_script("peers") as module:
        yield module


@pytest.fixture(scope="module")
def result(peers):
    return peers.run(["few"], n_test=2, quick=True, mixip_phase=("bip",),
                     progress=lambda _msg: None)


def _rows(result):
    (one,) = result["sets"]
    return one["rows"]


def _check_row(row):
    assert len(row["rmse_median"]) == 3
    assert all(math.isfinite(v) and v > 0 for v in row["rmse_median"])
    assert all(0.0 <= v <= 1.0 for v in row["coverage"])
    assert math.isfinite(row["us_per_reading"]) and row["us_per_reading"] > 0
    assert all(math.isfinite(v) for v in row["rmse_ratio"])
    assert len(row["per_demo"]) == 2
    if row["estimates_phase"]:
        assert all(v is not None and math.isfinite(v) for v in row["phase_error_mean"])
    else:
        assert all(v is None for v in row["phase_error_mean"])


def test_mixip_rows_are_finite(result):
    rows = _rows(result)
    assert result["sets"][0]["name"] == "few"
    assert result["sets"][0]["n_test"] == 2
    for key in (*MIXIP_ROWS, "dense-known"):
        _check_row(rows[key])
    assert rows["mixip-known"]["rmse_ratio"] == [1.0, 1.0, 1.0]
    assert rows["mixip-known"]["time_ratio"] == 1.0
    assert "few" in result["checks"]


def test_report_and_json(peers, result):
    text = peers.format_report(result)
    assert "== few" in text and "mixip known" in text and "Summary" in text
    json.dumps(peers._jsonable(result), allow_nan=False)


def test_intprim_rows_are_finite(result):
    reason = result["skipped"]["peers"].get("intprim")
    if reason is not None:
        pytest.skip(f"intprim is not available: {reason}")
    rows = _rows(result)
    for key in ("intprim-known", "intprim-ekf"):
        _check_row(rows[key])
        assert rows[key]["notes"]["multiplier"] in (1.0, 4.0, 16.0)


def test_promp_row_is_finite(result):
    pytest.importorskip("movement_primitives.promp",
                        reason="movement_primitives is not installed")
    assert "movement_primitives" not in result["skipped"]["peers"]
    _check_row(_rows(result)["promp-known"])


def test_missing_peer_is_skipped_with_a_reason(peers, tmp_path):
    modules, reasons = peers.available_peers(tmp_path / "no-intprim-here")
    assert "movement_primitives" in modules or "movement_primitives" in reasons
    if "intprim" in reasons:
        assert "cannot import intprim" in reasons["intprim"]


def test_absent_recorded_data_is_skipped(peers, tmp_path):
    sets, skipped = peers.load_sets([peers.UR5], 2, tmp_path, say=lambda _msg: None)
    assert sets == []
    assert "not found" in skipped[peers.UR5]


def _fake_recorded(peers, monkeypatch, tmp_path, n_files=8, n_train=6):
    """A recorded set of ``n_files`` two-arm demonstrations, ``n_train`` for training."""
    import numpy as np

    folder = tmp_path / "reach"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(n_files):
        t = np.linspace(0.0, 1.0, 40 + i)[:, None]
        goal = rng.normal(size=(1, 4))
        rows = np.hstack([t * goal[:, :2], t * t * goal[:, 2:]]) + i * 1e-3
        np.savetxt(folder / f"demo_{i:03d}.csv", rows, delimiter=",")
    spec = ("reach", (("lead", 2), ("follow", 2)), n_train, None, "fake reaches")
    monkeypatch.setitem(peers.RECORDED, peers.UR5, spec)
    return folder


def test_recorded_sets_hold_out_every_block_once(peers, monkeypatch, tmp_path):
    _fake_recorded(peers, monkeypatch, tmp_path)
    sets, skipped = peers.load_sets([peers.UR5], 100, tmp_path, say=lambda _msg: None)
    assert skipped == {}
    assert [(b.rotation, b.n_rotations) for b in sets] == [(0, 4), (1, 4), (2, 4), (3, 4)]
    held = [len(t) for b in sets for t in b.test]
    assert sorted(held) == [40 + i for i in range(8)]         # each recording once
    for b in sets:
        train = {len(t) for t in b.trajectories}
        assert len(b.train) == 6 and not train & {len(t) for t in b.test}
    (one,) = peers.load_sets([peers.UR5], 100, tmp_path, say=lambda _msg: None,
                             rotate=False)[0]
    assert [len(t) for t in one.test] == [46, 47] and len(one.train) == 6


def test_the_scores_of_all_splits_are_pooled(peers, monkeypatch, tmp_path):
    _fake_recorded(peers, monkeypatch, tmp_path)
    sets, _ = peers.load_sets([peers.UR5], 1, tmp_path, say=lambda _msg: None)
    result = peers._run_set(sets, [peers.MixipKnown()], lambda _msg: None)
    assert result["n_splits"] == 4 and result["n_test"] == 4
    assert result["test_lengths"] == [40, 42, 44, 46]
    row = result["rows"]["mixip-known"]
    assert len(row["per_demo"]) == 4 and len(row["noise"]) == 4
    assert "4 splits of 6 training, 4 held-out in all" in peers.format_report(
        {"skipped": {"peers": {}, "sets": {}}, "sets": [result], "checks": {},
         "settings": {"mixip_phase": []}, "elapsed_s": 0.0})


def test_family_seed_draws_other_demonstrations(peers):
    import numpy as np

    (zero,), _ = peers.load_sets(["few"], 2, say=lambda _msg: None)
    (again,), _ = peers.load_sets(["few"], 2, say=lambda _msg: None, family_seed=0)
    (one,), _ = peers.load_sets(["few"], 2, say=lambda _msg: None, family_seed=1)
    assert all(np.array_equal(a, b) for a, b in zip(zero.test, again.test, strict=True))
    assert not any(a.shape == b.shape and np.allclose(a, b)
                   for a, b in zip(zero.test, one.test, strict=True))
    assert len(one.train) == len(zero.train) and len(one.test) == 2


def test_mixip_params_reach_every_mixip_row(peers):
    (bset,), _ = peers.load_sets(["few"], 1, say=lambda _msg: None)
    methods = peers._build_methods({}, ["bip"], (1.0,), True,
                                   mixip_params={"noise_correlation": 0.0,
                                                 "observation_noise": 1e-3})
    mixip_rows = [m for m in methods if m.library == "mixip"]
    assert [m.key for m in mixip_rows] == ["mixip-known", "mixip-bip"]
    for method in mixip_rows:
        method.fit(bset)
        assert method.model.noise_correlation_ == 0.0
        assert method.model.observation_noise_ == 1e-3


@pytest.mark.parametrize("text, message", [
    ("[1, 2]", "a JSON object of parameters is expected"),
    ("{mixture: gmm}", "not JSON"),
    ('{"mixtur": "gmm"}', "['mixtur'] are not InteractionPrimitives parameters"),
    ('{"n_basis": 20}', "['n_basis'] are set by the rows themselves"),
])
def test_mixip_params_must_be_a_json_object(peers, capsys, text, message):
    with pytest.raises(SystemExit):
        peers.main(["--mixip-params", text])
    assert message in capsys.readouterr().err


def test_run_refuses_parameters_the_rows_set(peers):
    with pytest.raises(ValueError, match=r"\['phase'\] are set by the rows themselves"):
        peers.run(["few"], quick=True, mixip_params={"phase": "bip"},
                  progress=lambda _msg: None)
