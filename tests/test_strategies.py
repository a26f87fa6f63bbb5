"""Multi-agent strategies: one-to-all and one-to-one chains (thesis §3.4) against closed forms."""

import numpy as np
import pytest

import mixip
from mixip.chain import compose_links
from mixip.datasets import synthetic_bucket_brigade
from mixip.interfaces import Link, WeightMixture
from mixip.plugins.strategies import OneToOne
from mixip.regularisation import regularised_covariance

N_BASIS = 8
FLOOR = 0.05


@pytest.fixture(scope="module")
def brigade():
    data = synthetic_bucket_brigade(30, n_agents=3, dofs=2, rng=3)
    return data, data.demonstrations(range(25))


@pytest.fixture(scope="module")
def chain(brigade):
    _, train = brigade
    return mixip.InteractionPrimitives("agent0", n_basis=N_BASIS, strategy="one-to-one",
                                       observation_noise=1e-4,
                                       mixture_params={"covariance_floor": FLOOR}).fit(train)


def _span(agent: int, dofs: int = 2) -> slice:
    return slice(agent * dofs * N_BASIS, (agent + 1) * dofs * N_BASIS)


def _regress(mean, cov, inp, out):
    """Exact Gaussian regression of block ``out`` on block ``inp``: (A, S, mu_i, mu_o)."""
    a = cov[out, inp] @ np.linalg.inv(cov[inp, inp])
    return a, cov[out, out] - a @ cov[inp, out], mean[inp], mean[out]


def test_chain_of_two_equals_the_two_agent_model():
    data = synthetic_bucket_brigade(20, n_agents=2, dofs=3, rng=0)
    train = data.demonstrations(range(16))
    kw = dict(n_basis=N_BASIS, observation_noise=1e-4)
    pair = mixip.InteractionPrimitives("agent0", strategy="one-to-all", **kw).fit(train)
    chain = mixip.InteractionPrimitives("agent0", strategy="one-to-one", **kw).fit(train)
    np.testing.assert_array_equal(chain.mixture_.means, pair.mixture_.means)
    np.testing.assert_array_equal(chain.mixture_.covariances, pair.mixture_.covariances)
    rows, ph = data.trajectories[18][:40, :3], np.linspace(0, 0.4, 40)
    a, b = chain.predict(rows, ph), pair.predict(rows, ph)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)


def test_one_to_all_with_two_agents_equals_the_core_model(handover):
    train = handover.subset(range(20))
    default = mixip.InteractionPrimitives("leader", n_basis=N_BASIS).fit(train)
    explicit = mixip.InteractionPrimitives("leader", n_basis=N_BASIS,
                                           strategy="one-to-all").fit(train)
    np.testing.assert_array_equal(default.mixture_.covariances, explicit.mixture_.covariances)
    assert default.links_ == [Link("leader", ("follower",))]


def test_chained_prediction_equals_closed_form(brigade, chain):
    """Condition the pair (A0, A1) densely, then push N(m1, V1) through the pair (A1, A2)."""
    data, train = brigade
    w = chain.weights_
    s0, s1, s2 = _span(0), _span(1), _span(2)
    pair01 = np.hstack([w[:, s0], w[:, s1]])
    pair12 = np.hstack([w[:, s1], w[:, s2]])
    mu01, cov01 = pair01.mean(0), regularised_covariance(pair01, FLOOR)
    mu12, cov12 = pair12.mean(0), regularised_covariance(pair12, FLOOR)
    m = 2 * N_BASIS
    rows, ph = data.trajectories[27][:50, :2], np.linspace(0, 0.5, 50)
    # dense conditioning of link 0 on the stacked readings (eq. 3.17-3.19 in one go)
    phi = chain.basis_(ph)
    h = np.kron(np.eye(2), phi)                       # DOF-major: rows (dof, t)
    z = rows.T.ravel()
    alpha = chain.observation_noise_
    h01 = np.hstack([h, np.zeros((h.shape[0], m))])
    lag = np.abs(np.subtract.outer(np.arange(50), np.arange(50)))
    rho, kappa = chain.noise_correlation_, chain.noise_white_fraction_
    # AR(1) plus white, DOF-major
    noise = alpha * np.kron(np.eye(2), kappa * np.eye(50) + (1.0 - kappa) * rho ** lag)
    gain = cov01 @ h01.T @ np.linalg.inv(h01 @ cov01 @ h01.T + noise)
    post_mu = mu01 + gain @ (z - h01 @ mu01)
    post_cov = cov01 - gain @ h01 @ cov01
    m1, v1 = post_mu[m:], post_cov[m:, m:]
    a, s, mu_i, mu_o = _regress(mu12, cov12, slice(0, m), slice(m, 2 * m))
    m2 = mu_o + a @ (m1 - mu_i)
    v2 = s + a @ v1 @ a.T
    pred = chain.predict(rows, ph)
    np.testing.assert_allclose(pred.weight_means[0][:m], m1, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(pred.weight_means[0][m:], m2, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(pred.weight_covs[0][m:, m:], v2, rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(pred.weight_covs[0][m:, :m], a @ v1, rtol=1e-6, atol=1e-10)


def test_chain_is_markov_the_far_agent_is_independent_given_the_middle(chain):
    cov = chain.mixture_.covariances[0]
    precision = np.linalg.inv(cov)
    far = precision[_span(0), _span(2)]
    assert np.max(np.abs(far)) < 1e-8 * np.max(np.abs(precision))
    near = precision[_span(1), _span(2)]
    assert np.max(np.abs(near)) > 1e-3 * np.max(np.abs(precision))


def test_uncertainty_is_not_counted_twice(chain):
    """With nothing observed the chained prediction of A2 is the pair (A1, A2)'s prior."""
    link = chain.link_mixtures_[1]
    m = 2 * N_BASIS
    pred = chain.predict(np.empty((0, 2)), np.empty(0))
    np.testing.assert_allclose(pred.weight_means[0][m:], link.means[0][m:], rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_allclose(pred.weight_covs[0][m:, m:], link.covariances[0][m:, m:],
                               rtol=1e-6, atol=1e-12)


def test_a_tree_of_pairs(brigade):
    _, train = brigade
    tree = mixip.InteractionPrimitives(
        "agent0", n_basis=N_BASIS, strategy="one-to-one",
        strategy_params={"pairs": [["agent0", "agent2"], ["agent0", "agent1"]]}).fit(train)
    assert tree.links_ == [Link("agent0", ("agent2",)), Link("agent0", ("agent1",))]
    cov = tree.mixture_.covariances[0]
    s0, s1, s2 = _span(0), _span(1), _span(2)
    # both receivers depend on agent0 only: Cov(w1, w2) = A1 Sigma_00 A2^T
    a1 = cov[s1, s0] @ np.linalg.inv(cov[s0, s0])
    a2 = cov[s2, s0] @ np.linalg.inv(cov[s0, s0])
    np.testing.assert_allclose(cov[s1, s2], a1 @ cov[s0, s0] @ a2.T, rtol=1e-6, atol=1e-12)


def test_compose_links_by_hand():
    """Scalar weights: w0 ~ N(0, 1), w1 = 2 w0 + e (var 0.5), w2 = -w1 + e' (var 0.25)."""
    agents = [mixip.Agent("a", 1), mixip.Agent("b", 1), mixip.Agent("c", 1)]
    links = [Link("a", ("b",)), Link("b", ("c",))]
    first = WeightMixture(np.ones(1), np.zeros((1, 2)), np.array([[[1.0, 2.0], [2.0, 4.5]]]))
    var_b = 4.5
    second = WeightMixture(np.ones(1), np.array([[1.0, 3.0]]),
                           np.array([[[var_b, -var_b], [-var_b, var_b + 0.25]]]))
    joint = compose_links([first, second], agents, links, 1)
    # w2 = 3 - (w1 - 1) + e' = 4 - w1 + e'
    np.testing.assert_allclose(joint.means[0], [0.0, 0.0, 4.0])
    np.testing.assert_allclose(joint.covariances[0], [[1.0, 2.0, -2.0],
                                                      [2.0, 4.5, -4.5],
                                                      [-2.0, -4.5, 4.75]])


def test_session_runs_the_chain(brigade, chain):
    data, _ = brigade
    traj = data.trajectories[26]
    ph = np.linspace(0, 1, len(traj))
    session = chain.session()
    for i in range(30):
        out = session.step(traj[i, :2], phase=ph[i])
    assert not out.halted and out.command.shape == (4,)
    expected = chain.predict(traj[:30, :2], ph[:30], at=[ph[29]])
    np.testing.assert_allclose(out.command, expected.mean[0], rtol=1e-9, atol=1e-12)


def test_save_and_load_a_chain(tmp_path, brigade, chain):
    data, _ = brigade
    path = tmp_path / "chain.mixip"
    chain.save(path)
    loaded = mixip.load_model(path)
    assert loaded.links_ == chain.links_
    for a, b in zip(loaded.link_mixtures_, chain.link_mixtures_, strict=True):
        np.testing.assert_array_equal(a.covariances, b.covariances)
    rows, ph = data.trajectories[28][:20, :2], np.linspace(0, 0.2, 20)
    np.testing.assert_array_equal(loaded.predict(rows, ph).mean, chain.predict(rows, ph).mean)


def test_tasks_are_shared_by_all_links(brigade):
    _, train = brigade
    labels = np.arange(len(train)) % 2
    model = mixip.InteractionPrimitives("agent0", n_basis=N_BASIS, strategy="one-to-one"
                                        ).fit(train, labels=labels)
    assert [m.n_components for m in model.link_mixtures_] == [2, 2]
    np.testing.assert_array_equal(model.mixture_.weights, model.link_mixtures_[0].weights)
    w = model.weights_[labels == 1]
    np.testing.assert_allclose(model.link_mixtures_[1].means[1],
                               np.hstack([w[:, _span(1)], w[:, _span(2)]]).mean(0))


class _LopsidedMixture:
    """Two components; the second sits far from every demonstration."""

    def fit(self, weights, *, labels=None, rng=None):
        if labels is not None:
            return mixip.plugins.mixtures.GaussianWeights().fit(weights, labels=labels)
        mean, cov = weights.mean(0), regularised_covariance(weights, FLOOR)
        return WeightMixture(np.array([0.5, 0.5]), np.array([mean, mean + 1e3]),
                             np.array([cov, cov]))

    def params(self):
        return {}


def test_a_component_without_demonstrations_is_a_clear_error(brigade):
    _, train = brigade
    model = mixip.InteractionPrimitives("agent0", n_basis=N_BASIS, strategy="one-to-one",
                                        mixture=_LopsidedMixture())
    with pytest.raises(ValueError, match="component 1 of the first link is the most probable "
                                         "component of only 0 demonstration"):
        model.fit(train)


@pytest.mark.parametrize(("params", "message"), [
    ({"order": ["agent1", "agent0", "agent2"]},
     "order must start at the observed agent 'agent0', got 'agent1'"),
    ({"order": ["agent0", "agent2"]}, "order must name every agent"),
    ({"pairs": [["agent1", "agent2"]]}, r"pairs \[\['agent1', 'agent2'\]\] cannot be reached"),
    ({"pairs": [["agent0", "agent1"], ["agent0", "agent1"], ["agent1", "agent2"]]},
     "link 1 predicts 'agent1', which is already observed or predicted"),
    ({"pairs": [["agent0", "agent1"]]}, r"never predicts the agents \['agent2'\]"),
    ({"pairs": [["agent0", "agent1"], ["agent1", "robot"]]},
     "link 1 names agent 'robot', which is not one of"),
])
def test_bad_plans_are_named(brigade, params, message):
    _, train = brigade
    model = mixip.InteractionPrimitives("agent0", n_basis=N_BASIS, strategy="one-to-one",
                                        strategy_params=params)
    with pytest.raises(ValueError, match=message):
        model.fit(train)


def test_bad_strategy_parameters():
    with pytest.raises(ValueError, match="either order .* or pairs .*, not both"):
        OneToOne(order=["a", "b"], pairs=[["a", "b"]])
    with pytest.raises(ValueError, match="order must be a sequence of agent names, got 'ab'"):
        OneToOne(order="ab")
    with pytest.raises(ValueError, match=r"pairs must be a sequence of \(giver, receiver\)"):
        OneToOne(pairs=[["a", "b", "c"]])


class _GroupThenChain:
    """A plugin-style plan: one link to two agents at once, then a pair from the second."""

    def plan(self, agent_names, observed):
        a, b, c, d = agent_names
        return [Link(a, (b, c)), Link(c, (d,))]

    def params(self):
        return {}


def test_a_link_may_control_several_agents():
    data = synthetic_bucket_brigade(30, n_agents=4, dofs=1, rng=5)
    train = data.demonstrations(range(25))
    model = mixip.InteractionPrimitives("agent0", n_basis=N_BASIS,
                                        strategy=_GroupThenChain()).fit(train)
    first = model.link_mixtures_[0]
    span = slice(0, 3 * N_BASIS)
    np.testing.assert_array_equal(model.mixture_.means[0][span], first.means[0])
    np.testing.assert_array_equal(model.mixture_.covariances[0][span, span],
                                  first.covariances[0])
    precision = np.linalg.inv(model.mixture_.covariances[0])
    far = precision[:2 * N_BASIS, 3 * N_BASIS:]           # agents 0, 1 vs agent 3
    assert np.max(np.abs(far)) < 1e-8 * np.max(np.abs(precision))


def test_the_observed_agent_may_sit_in_the_middle(brigade):
    data, train = brigade
    model = mixip.InteractionPrimitives("agent1", n_basis=N_BASIS,
                                        strategy="one-to-one").fit(train)
    assert model.links_ == [Link("agent1", ("agent0",)), Link("agent0", ("agent2",))]
    assert model.controlled_ == ("agent0", "agent2")
    traj = data.trajectories[26]
    ph = np.linspace(0, 1, len(traj))
    pred = model.predict(traj[:40, 2:4], ph[:40], at=ph)
    assert pred.dof_names == ("agent0[0]", "agent0[1]", "agent2[0]", "agent2[1]")
    assert np.all(np.isfinite(pred.mean))
