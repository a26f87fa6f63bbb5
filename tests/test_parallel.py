"""The sweeps give the same numbers serially, on joblib workers and on a Dask cluster."""

import numpy as np
import pytest

import mixip
import mixip.calibration
from mixip.datasets import synthetic_handover

joblib = pytest.importorskip("joblib")


@pytest.fixture(scope="module")
def demos():
    return synthetic_handover(30, rng=5).demonstrations()


@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip(
        "distributed", reason="distributed is not installed (pip install distributed)")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


def _calibrated(demos, **kwargs):
    model = mixip.InteractionPrimitives(observed="leader", n_basis=8, calibration="cv",
                                        random_state=3, **kwargs)
    return model.fit(demos).calibration_.scales


def test_calibration_folds_are_the_same_serially_and_on_two_processes(demos):
    serial = _calibrated(demos)
    assert serial.shape == (len(mixip.calibration.ANCHORS), 6) and np.all(serial > 0)
    np.testing.assert_array_equal(_calibrated(demos, n_jobs=2), serial)
    with joblib.parallel_config(n_jobs=2):              # n_jobs=None defers to the config
        np.testing.assert_array_equal(_calibrated(demos), serial)


def _components(data, selector, **params):
    model = mixip.InteractionPrimitives(
        observed="leader", n_basis=6, mixture="gmm", random_state=0,
        mixture_params={"n_components": selector, **params})
    return model.fit(data).mixture_.n_components


def test_the_sweeps_run_on_a_dask_cluster_with_identical_results(demos, dask_client):
    import distributed

    labelled = synthetic_handover(60, n_tasks=3, rng=1).demonstrations()
    data = mixip.DemonstrationSet(list(labelled), labelled.agents)  # the tasks to be found
    serial_scales = _calibrated(demos)
    serial = {sel: _components(data, sel) for sel in ("bic", "cv", "gmeans")}
    ran = {}
    with joblib.parallel_config(backend="dask"):
        with distributed.get_task_stream(dask_client) as stream:
            scales = _calibrated(demos, n_jobs=-1)
        ran["calibration"] = len(stream.data)
        on_dask = {}
        for sel in serial:
            with distributed.get_task_stream(dask_client) as stream:
                on_dask[sel] = _components(data, sel, n_jobs=-1)
            ran[sel] = len(stream.data)
    np.testing.assert_array_equal(scales, serial_scales)
    assert on_dask == serial
    assert serial["bic"] == serial["gmeans"] == 3      # the three tasks found
    # the folds, fits and cluster tests ran on the cluster's workers
    assert ran["calibration"] >= 5 and ran["bic"] >= 5 and ran["cv"] >= 5
    assert ran["gmeans"] >= 2               # a round tests more than one cluster


def test_gmeans_is_the_same_on_two_processes():
    from mixip.plugins.gmeans import gmeans

    rng = np.random.default_rng(4)
    X = np.vstack([rng.normal(c, 1.0, size=(40, 6)) for c in (-6.0, 0.0, 6.0, 12.0)])
    serial = gmeans(X, rng=2)
    parallel = gmeans(X, rng=2, n_jobs=2)
    assert serial.n_components == parallel.n_components == 4
    np.testing.assert_array_equal(serial.labels, parallel.labels)
    np.testing.assert_array_equal(serial.centers, parallel.centers)


@pytest.fixture(scope="module")
def handover_model():
    pytest.importorskip("pybullet", reason="the scenes need pybullet (pip install 'mixip[sim]')")
    import mixip.simulators as sim

    demos = sim.record("handover", n=6, seed=2)
    return demos, mixip.InteractionPrimitives(observed="giver", n_basis=10).fit(demos)


def _comparable(rows):
    """Episode rows without their wall-clock time, NaN as None (NaN != NaN)."""
    return [{k: (None if isinstance(v, float) and np.isnan(v) else v)
             for k, v in row.items() if k != "wall_s"} for row in rows]


def test_recording_and_evaluation_are_the_same_on_a_dask_cluster(handover_model, dask_client):
    import distributed

    import mixip.simulators as sim

    demos, model = handover_model
    serial = sim.evaluate("handover", model, episodes=4, seed=1, known_phase=True)
    with joblib.parallel_config(backend="dask"):
        with distributed.get_task_stream(dask_client) as stream:
            recorded = sim.record("handover", n=6, seed=2, n_jobs=-1)
            evaluated = sim.evaluate("handover", model, episodes=4, seed=1, known_phase=True,
                                     n_jobs=-1)
    assert len(stream.data) >= 4            # chunks of episodes ran on the workers
    assert recorded.seeds == demos.seeds and recorded.tasks == demos.tasks
    for a, b in zip(recorded, demos, strict=True):
        np.testing.assert_array_equal(a, b)
    assert _comparable(evaluated["episodes"]) == _comparable(serial["episodes"])
    assert evaluated["success_rate"] == serial["success_rate"]


def test_evaluation_on_two_processes_reports_progress_per_chunk(handover_model):
    import mixip.simulators as sim

    _, model = handover_model
    calls = []
    result = sim.evaluate("handover", model, episodes=3, seed=1, known_phase=True, n_jobs=2,
                          progress=lambda done, n: calls.append((done, n)))
    assert calls[-1] == (3, 3) and [d for d, _ in calls] == sorted(d for d, _ in calls)
    assert len(result["episodes"]) == 3 and result["elapsed_s"] > 0


def test_a_built_scene_cannot_be_evaluated_in_parallel(handover_model):
    import mixip.simulators as sim

    _, model = handover_model
    scene = sim.make("handover")
    try:
        with pytest.raises(ValueError, match="n_jobs=2 needs the scene's name"):
            sim.evaluate(scene, model, episodes=1, known_phase=True, n_jobs=2)
    finally:
        scene.close()


def test_n_jobs_is_checked(demos):
    with pytest.raises(ValueError, match=r"n_jobs must be None or a non-zero integer "
                                         r"\(-1: every core\), got 0"):
        mixip.InteractionPrimitives(observed="leader", n_jobs=0).fit(demos)
    with pytest.raises(ValueError, match="n_jobs must be None or a non-zero integer"):
        mixip.InteractionPrimitives(observed="leader", mixture="gmm",
                                    mixture_params={"n_jobs": 1.5}).fit(demos)
