"""The thesis's chapter-4 API (mixip.compat) on files in its numbered format."""

import numpy as np
import pytest

import mixip
from mixip.compat import InteractionPrimitivesClustering, InteractionPrimitivesFactory
from mixip.datasets import synthetic_handover


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """jointAngles0.txt ... jointAngles29.txt (whitespace separated) + tool columns."""
    folder = tmp_path_factory.mktemp("thesis")
    data = synthetic_handover(30, rng=0)
    rng = np.random.default_rng(1)
    for i, tr in enumerate(data.trajectories):
        np.savetxt(folder / f"jointAngles{i}.txt", tr)
        tool = tr[:, :3] + 0.01 * rng.standard_normal((len(tr), 3))
        np.savetxt(folder / f"tool{i}.txt", np.hstack([tr[:, :2], tool]))
    return folder, data


def test_chapter4_snippets_match_new_api(data_dir):
    folder, data = data_dir
    # §4.4.1
    ip = InteractionPrimitivesFactory.get_instance([6, 6], "single", 8, -1, 1e-4, False, False,
                                                   "Gaussian")
    # §4.4.2
    ip.fit(folder, "jointAngles", 0, 25)
    # §4.4.3
    ip.calculate_mixture_parameters(1, "gmm")
    # the same with the new API
    agents = [mixip.Agent("agent0", 6), mixip.Agent("agent1", 6)]
    demos = mixip.load_demonstrations(folder, agents, prefix="jointAngles", count=25)
    model = mixip.InteractionPrimitives(observed="agent0", n_basis=8,
                                        observation_noise=1e-4).fit(demos)
    np.testing.assert_array_equal(ip.weights, model.weights_)
    # §4.4.4
    test_data = data.trajectories[27][:, :6]
    t, phase = 40, 40 / (len(test_data) - 1)
    assert ip.assign_cluster(test_data[0:t, :], phase) == 0
    traj, ph = ip.predict_till_phase(test_data[0:t, :], phase, 50)
    phases = np.linspace(0, phase, t)
    expected = model.predict(test_data[0:t], phases=phases, at=np.linspace(0, phase, 50))
    np.testing.assert_array_equal(traj, expected.mean)
    assert ph == phase
    cmd = ip.predict_at_phase(phase + 0.01, test_data[t])
    s = model.session()
    s.predict_till_phase(test_data[0:t], phases, 50)
    np.testing.assert_array_equal(cmd, s.predict_at_phase(phase + 0.01, test_data[t]))


def test_von_mises_and_multi_all(data_dir):
    folder, _ = data_dir
    ip = InteractionPrimitivesFactory.get_instance([6, 3, 3], "multi", 6, -1, None,
                                                   basis_type="Von-Mises", method="all")
    ip.fit(folder, "jointAngles", 0, 10)
    assert ip.model.controlled_ == ("agent1", "agent2")
    assert ip.model.basis == "vonmises"


def test_multi_one_to_one_matches_new_api(data_dir):
    folder, data = data_dir
    ip = InteractionPrimitivesFactory.get_instance([6, 3, 3], "multi", 6, -1, 1e-4,
                                                   method="oto")
    # the thesis's per-pair calls: (A1, A2) is columns 0..8, (A2, A3) columns 6..11
    ip.fit(folder, "jointAngles", 0, 20, 0, 8)
    ip.fit(folder, "jointAngles", 0, 20, 6, 11)
    assert ip.pairs == [(0, 8), (6, 11)]
    agents = [mixip.Agent("agent0", 6), mixip.Agent("agent1", 3), mixip.Agent("agent2", 3)]
    demos = mixip.load_demonstrations(folder, agents, prefix="jointAngles", count=20)
    model = mixip.InteractionPrimitives(observed="agent0", n_basis=6, observation_noise=1e-4,
                                        strategy="one-to-one").fit(demos)
    assert [(link.observed, link.controlled) for link in ip.model.links_] == [
        ("agent0", ("agent1",)), ("agent1", ("agent2",))]
    rows = data.trajectories[25][:30, :6]
    traj, _ = ip.predict_till_phase(rows, 0.3, 20)
    expected = model.predict(rows, phases=np.linspace(0, 0.3, 30), at=np.linspace(0, 0.3, 20))
    np.testing.assert_array_equal(traj, expected.mean)
    ono = InteractionPrimitivesFactory.get_instance([6, 3, 3], "multi", 6, -1, 1e-4,
                                                    method="ono")
    assert ono.strategy == "one-to-one"
    with pytest.raises(ValueError, match=r"columns 0\.\.11 are not an interacting pair.*"
                                         r"\[\(0, 8\), \(6, 11\)\]"):
        ip.fit(folder, "jointAngles", 0, 20, 0, 11)
    with pytest.raises(ValueError, match="give both start_index_df and end_index_df"):
        ip.fit(folder, "jointAngles", 0, 20, 0)
    all_ip = InteractionPrimitivesFactory.get_instance([6, 3, 3], "multi", 6, -1, None,
                                                       method="all")
    with pytest.raises(ValueError, match="pair of the one-to-one method.*method='all'"):
        all_ip.fit(folder, "jointAngles", 0, 20, 0, 8)


def test_documented_errors(data_dir):
    folder, _ = data_dir
    with pytest.raises(ValueError, match="needs method='all' or 'oto', got 'chain'"):
        InteractionPrimitivesFactory.get_instance([6, 3, 3], "multi", 6, -1, None,
                                                  method="chain")
    with pytest.raises(ValueError, match="basis_type must be 'Gaussian' or 'Von-Mises'"):
        InteractionPrimitivesFactory.get_instance([6, 6], "single", 6, -1, None,
                                                  basis_type="rbf")
    ip = InteractionPrimitivesFactory.get_instance([6, 6], "single", 6, -1, None)
    with pytest.raises(mixip.NotFittedError, match="call fit"):
        ip.assign_cluster(np.zeros((3, 6)), 0.1)
    ip.fit(folder, "jointAngles", 0, 10)
    known = InteractionPrimitivesFactory.get_instance([6, 6], "single", 6, -1, None,
                                                      phase_estimator="known")
    known.fit(folder, "jointAngles", 0, 10)
    with pytest.raises(ValueError, match="phase=-1 asks the phase estimator.*'known'"):
        known.assign_cluster(np.zeros((3, 6)), -1)
    with pytest.raises(ValueError, match="phase=-1 asks the phase estimator.*'known'"):
        known.predict_at_phase(-1, np.zeros(6))
    if "gmm" not in mixip.default_registries().mixture:
        with pytest.raises(ValueError, match="the mixture estimator 'gmm' .* is not installed"):
            ip.calculate_mixture_parameters(2, "gmm")
    with pytest.raises(ValueError, match="call learn_weights_for_tool"):
        ip.test_anomaly(np.zeros(3), np.zeros(18), np.eye(18), 0.999, 0.5)


def test_phase_minus_one_estimates_the_phase_with_the_particle_filter(data_dir):
    """The thesis's ``phase=-1`` runs as written: the particle filter estimates the phase."""
    folder, data = data_dir
    ip = InteractionPrimitivesFactory.get_instance([6, 6], "single", 8, -1, None)
    ip.fit(folder, "jointAngles", 0, 20)
    assert ip.model.phase == "known" and ip.phase_estimator == "particle"
    reference = ip.model.with_phase("particle").session()
    demo = np.loadtxt(folder / "jointAngles25.txt")
    for row in demo[: len(demo) // 2, :6]:
        command = ip.predict_at_phase(-1, row)
        np.testing.assert_array_equal(command, reference.step(row).command)
    assert np.all(np.isfinite(command))
    assert ip.estimating_session.last_estimate.phase == reference.last_estimate.phase
    assert abs(reference.last_estimate.phase - 0.5) < 0.25
    assert ip.session.last_estimate.phase != ip.session.last_estimate.phase   # untouched (nan)
    traj, phase = ip.predict_till_phase(demo[:40, :6], -1, 10)
    assert traj.shape == (10, 6) and 0.0 < phase <= 1.0
    assert ip.assign_cluster(demo[:40, :6], -1) == 0


def test_tool_anomaly(data_dir):
    folder, data = data_dir
    ip = InteractionPrimitivesFactory.get_instance([6, 6], "single", 8, -1, None)
    ip.fit(folder, "jointAngles", 0, 20)
    mu, cov = ip.learn_weights_for_tool(folder, "tool", [2, 3, 4], 0, 25)
    assert mu.shape == (24,) and cov.shape == (24, 24)
    tool = np.loadtxt(folder / "tool27.txt")[:, 2:]
    phase = 50 / (len(tool) - 1)
    assert not ip.test_anomaly(tool[50], mu, cov, 0.999, phase)
    assert ip.test_anomaly(tool[50] + 1.0, mu, cov, 0.999, phase)


def test_g_means(data_dir):
    folder, _ = data_dir
    pytest.importorskip("sklearn")
    ip = InteractionPrimitivesFactory.get_instance([6, 6], "single", 5, -1, None)
    ip.fit(folder, "jointAngles", 0, 30)
    k = InteractionPrimitivesClustering(ip.weights[:, :5].T).learn_k_by_g_means(0.9999)
    assert isinstance(k, int) and k >= 1
