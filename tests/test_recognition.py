"""Task recognition with few demonstrations per task and many DOFs, against a dense reference.

The reference is plain numpy and independent of mixip's conditioning: per task, the weights
of the observed DOFs by ridge least squares with the model's basis, their mean and full
sample covariance plus a small ridge (1e-6 of the mean variance), the exact prefix
likelihood ``log N(z; H mu, H Sigma H^T + alpha I)`` with the model's ``alpha``, the label
frequencies as prior, and the most probable task.

The hard case (:func:`overlapping_reaches`): two agents of 24 DOFs, 4 tasks whose goal and
via-point regions overlap, 10 demonstrations per task, sensor noise 0.03 rad, 8 of the 24
joints of each agent barely moving but offset by a posture that changes from one
demonstration to the next; 40 held-out demonstrations. Measured (``python
benchmarks/recognition.py --seeds 6 --held-out 60``: 6 bases, training seeds
1-6, 240 held-out demonstrations each, seeds 101-106, accuracy at 30 / 50 / 80 %
observed): the reference 0.73-0.82 / 0.78-0.87 / 0.89-0.94, mixip supervised at least as
good at 17 of the 18 points (seed 3 at 50 %: 0.825 against 0.846), on average 6.5 / 2.8 /
2.4 points better. With 40 held-out demonstrations per seed it was at least as good at 14
of the 18 (one held-out demonstration is 2.5 points). With ``covariance_floor=0`` mixip's
responsibilities are the reference's
(:func:`test_reference_likelihood_is_the_dense_gaussian`): the prefix likelihood is exact,
and the supervised differences come only from the cross-validated floor.
"""

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

import mixip
from mixip.datasets import synthetic_handover
from mixip.plugins.mixture_models import GaussianMixtureWeights

FRACTIONS = (0.3, 0.5, 0.8)
N_BASIS = 6


@pytest.fixture(autouse=True)
def _one_blas_thread():
    # hundreds of small solves: a second BLAS thread only waits on a busy machine
    with threadpool_limits(limits=1, user_api="blas"):
        yield


# ------------------------------------------------------------------------- the data
def overlapping_reaches(n_per_task, *, rng, n_tasks=4, dofs=24, noise=0.03, still=8,
                        posture=0.05, min_length=60, max_length=100):
    """Leader/follower reaches through a task via-point to a task goal; goals overlap.

    Every agent maps a 3-D point ``p`` to joint angles ``r + a * tanh(W p + b)`` (fixed
    random ``r, a, W, b``; amplitudes ``a`` from 0.05 to 1, the last ``still`` joints 0.01).
    Task ``k`` has a goal centre on a ring of radius 0.25 and a via-point; each
    demonstration draws its goal and via-point around them with a standard deviation of
    0.125 per axis (half the ring radius: the tasks overlap), a time warp, a follower delay,
    a start-pose jitter of 0.02, a per-demonstration posture offset of ``posture`` on the
    ``still`` joints, and i.i.d. noise of ``noise`` on every sample.

    Returns
    -------
    list of ndarray, shape (n_steps, 2 * dofs)
    labels : ndarray of int
    agents : list of mixip.Agent
    """
    fixed = np.random.default_rng(7)
    rest = fixed.uniform(-0.5, 0.5, (2, dofs))
    amp = np.exp(fixed.uniform(np.log(0.05), 0.0, (2, dofs)))
    amp[:, dofs - still:] = 0.01
    gain = fixed.normal(0.0, 3.0, (2, dofs, 3))
    bias = fixed.uniform(-1.0, 1.0, (2, dofs))
    sep = 0.25
    theta = 2 * np.pi * np.arange(n_tasks) / n_tasks
    goals = sep * np.stack([np.cos(theta), np.sin(theta), np.zeros(n_tasks)], axis=1)
    vias = sep * fixed.normal(0.0, 1.0, (n_tasks, 3))
    gen = np.random.default_rng(rng)
    labels = gen.permutation(np.repeat(np.arange(n_tasks), n_per_task))

    def pose(a, p):
        return rest[a] + amp[a] * np.tanh(gain[a] @ p + bias[a])

    def min_jerk(u):
        u = np.clip(u, 0.0, 1.0)
        return 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5

    trajectories = []
    for lab in labels:
        goal = goals[lab] + 0.5 * sep * gen.standard_normal(3)
        via = vias[lab] + 0.5 * sep * gen.standard_normal(3)
        t = np.linspace(0.0, 1.0, int(gen.integers(min_length, max_length + 1)))
        c1, c2 = 0.3 * (gen.random(2) - 0.5)
        z = np.clip(t + c1 * np.sin(np.pi * t) / np.pi
                    + c2 * np.sin(2 * np.pi * t) / (2 * np.pi), 0.0, 1.0)
        delay = 0.15 * gen.random()
        columns = []
        for a in range(2):
            start = rest[a] + 0.02 * gen.standard_normal(dofs)
            offset = np.zeros(dofs)
            offset[dofs - still:] = posture * gen.standard_normal(still)
            t0 = 0.0 if a == 0 else delay
            mid = t0 + 0.5 * (1.0 - t0)
            q = (start + np.outer(min_jerk((z - t0) / (mid - t0)), pose(a, via) - start)
                 + np.outer(min_jerk((z - mid) / (1.0 - mid)), pose(a, goal) - pose(a, via)))
            columns.append(q + offset)
        trajectories.append(np.hstack(columns) + noise * gen.standard_normal((t.size, 2 * dofs)))
    agents = [mixip.Agent("leader", dofs), mixip.Agent("follower", dofs)]
    return trajectories, labels, agents


# -------------------------------------------------------------------- the reference
class DenseReference:
    """Per task: ridge weights, mean, full sample covariance + ridge; exact prefix likelihood.

    Parameters
    ----------
    basis : Basis
        The model's basis (``model.basis_``).
    trajectories : list of ndarray
        Training demonstrations; their first ``n_observed`` columns are used.
    labels : ndarray of int
    n_observed : int
        ``P``.
    alpha : float
        Observation noise variance (the model's ``observation_noise_``).
    ridge : float
        Covariance ridge relative to the mean diagonal (``1e-6``).
    """

    def __init__(self, basis, trajectories, labels, n_observed, alpha, ridge=1e-6):
        self.basis, self.p, self.alpha = basis, n_observed, float(alpha)
        self.n = basis.n_basis
        weights = np.array([self._weights(traj[:, :n_observed]) for traj in trajectories])
        labels = np.asarray(labels)
        self.tasks = np.unique(labels)
        self.means, self.covs, self.log_prior = [], [], []
        for task in self.tasks:
            w = weights[labels == task]
            cov = np.cov(w, rowvar=False)
            cov += ridge * np.mean(np.diag(cov)) * np.eye(cov.shape[0])
            self.means.append(w.mean(axis=0))
            self.covs.append(cov)
            self.log_prior.append(np.log(np.mean(labels == task)))

    def _weights(self, rows):
        """Ridge least squares, ``lambda = 1e-6 trace(Phi^T Phi) / N``, DOF-major."""
        phi = self.basis(np.linspace(0.0, 1.0, rows.shape[0]))
        gram = phi.T @ phi
        gram += 1e-6 * np.trace(gram) / self.n * np.eye(self.n)
        return np.linalg.solve(gram, phi.T @ rows).T.ravel()

    def log_likelihoods(self, rows, phases, dense=False):
        """``log N(z; H mu_k, H Sigma_k H^T + alpha I)`` for every task, shape ``(K,)``.

        ``z`` stacks the ``n`` readings of the ``P`` observed DOFs (DOF-major) and ``H =
        I_P kron Phi``. ``dense=True`` forms the ``n P x n P`` covariance; otherwise the same
        number by the matrix determinant lemma and Woodbury with ``Sigma = C C^T`` and
        ``H^T H = I_P kron Phi^T Phi``: ``log det S = n P log alpha + log det(R^T R) - M log
        alpha`` and ``r^T S^-1 r = (r^T r - v^T v) / alpha`` with ``R^T R = alpha I + C^T H^T
        H C`` and ``v = R^-T C^T H^T r``.
        """
        phi = self.basis(phases)
        z = rows.T.ravel()
        hth = np.kron(np.eye(self.p), phi.T @ phi)
        out = []
        for mean, cov in zip(self.means, self.covs, strict=True):
            resid = rows - phi @ mean.reshape(self.p, self.n).T          # (n, P)
            r = resid.T.ravel()
            if dense:
                h = np.kron(np.eye(self.p), phi)
                s = h @ cov @ h.T + self.alpha * np.eye(z.size)
                sign, logdet = np.linalg.slogdet(s)
                assert sign > 0
                quad = r @ np.linalg.solve(s, r)
            else:
                c = np.linalg.cholesky(cov)
                rt = np.linalg.cholesky(self.alpha * np.eye(c.shape[0]) + c.T @ hth @ c)
                v = np.linalg.solve(rt, c.T @ (phi.T @ resid).T.ravel())
                quad = (r @ r - v @ v) / self.alpha
                logdet = ((z.size - c.shape[0]) * np.log(self.alpha)
                          + 2.0 * np.log(np.diag(rt)).sum())
            out.append(-0.5 * (quad + logdet + z.size * np.log(2 * np.pi)))
        return np.array(out)

    def classify(self, rows, phases):
        return self.tasks[np.argmax(self.log_prior + self.log_likelihoods(rows, phases))]


# ------------------------------------------------------------------------ measuring
def _prefix(traj, fraction, p):
    phases = np.linspace(0.0, 1.0, len(traj))
    n = max(1, int(round(fraction * len(traj))))
    return traj[:n, :p], phases[:n]


def recognised(model, traj, fraction, task_of):
    """Task of the most responsible component after ``fraction`` of ``traj`` is observed."""
    rows, phases = _prefix(traj, fraction, model.n_observed_dofs)
    # model.predict(rows, phases=phases).responsibilities, without predicting the trajectory
    return task_of[int(np.argmax(model.condition(rows, phases=phases).responsibilities))]


def model_accuracy(model, trajectories, labels, task_of, fractions=FRACTIONS):
    """Fraction of held-out demonstrations recognised, at each observed fraction."""
    return np.array([np.mean([recognised(model, traj, frac, task_of) == lab
                              for traj, lab in zip(trajectories, labels, strict=True)])
                     for frac in fractions])


def reference_accuracy(ref, trajectories, labels):
    return np.array([np.mean([ref.classify(*_prefix(traj, frac, ref.p)) == lab
                              for traj, lab in zip(trajectories, labels, strict=True)])
                     for frac in FRACTIONS])


def majority_tasks(model, labels):
    """Task of each component: the majority label of the training demonstrations it explains."""
    from mixip.gaussian import component_log_densities

    mix = model.mixture_
    assigned = np.argmax(component_log_densities(model.weights_, mix.means,
                                                 mix.covariances), axis=1)
    return {k: (int(np.bincount(labels[assigned == k]).argmax()) if np.any(assigned == k)
                else -1) for k in range(mix.n_components)}


def _adjusted_rand(a, b):
    """Adjusted Rand index of two labelings (Hubert & Arabie), numpy only."""
    _, ia = np.unique(a, return_inverse=True)
    _, ib = np.unique(b, return_inverse=True)
    table = np.zeros((ia.max() + 1, ib.max() + 1))
    np.add.at(table, (ia, ib), 1)

    def pairs(x):
        return float(np.sum(x * (x - 1) / 2))

    both, rows, cols, total = pairs(table), pairs(table.sum(1)), pairs(table.sum(0)), pairs(
        np.array([len(a)]))
    expected = rows * cols / total
    return (both - expected) / (0.5 * (rows + cols) - expected)


# ---------------------------------------------------------------------------- tests
@pytest.fixture(scope="module")
def hard_case():
    train, labels, agents = overlapping_reaches(10, rng=1)
    test, test_labels, _ = overlapping_reaches(10, rng=101)
    return mixip.DemonstrationSet(train, agents), labels, test, test_labels


def test_reference_likelihood_is_the_dense_gaussian():
    train, labels, agents = overlapping_reaches(3, rng=5, n_tasks=2, dofs=4, still=1)
    model = mixip.InteractionPrimitives("leader", n_basis=N_BASIS, observation_noise=1e-3,
                                        mixture_params={"covariance_floor": 0.0}).fit(
        mixip.DemonstrationSet(train, agents), labels=labels)
    ref = DenseReference(model.basis_, train, labels, 4, model.observation_noise_)
    rows, phases = _prefix(train[0], 0.4, 4)
    np.testing.assert_allclose(ref.log_likelihoods(rows, phases),
                               ref.log_likelihoods(rows, phases, dense=True), rtol=1e-9)
    # the reference's weights are mixip's (same basis, same relative ridge)
    np.testing.assert_allclose(ref.means[0], model.mixture_.means[0, :4 * N_BASIS],
                               rtol=1e-9, atol=1e-12)
    # with no floor and the reference's ridge at mixip's 1e-10, mixip's log posterior of
    # the components (log prior + log marginal likelihood of the prefix) is the reference's
    exact = DenseReference(model.basis_, train, labels, 4, model.observation_noise_,
                           ridge=1e-10)
    held_out = overlapping_reaches(3, rng=6, n_tasks=2, dofs=4, still=1)[0][0]
    for fraction in (0.1, 0.4):
        rows, phases = _prefix(held_out, fraction, 4)
        want = exact.log_prior + exact.log_likelihoods(rows, phases)
        posterior = model.condition(rows, phases=phases)
        np.testing.assert_allclose(posterior.log_weights, want, rtol=1e-7, atol=1e-4)
        np.testing.assert_allclose(model.predict(rows, phases=phases).responsibilities,
                                   posterior.responsibilities, atol=1e-15)
    with pytest.raises(ValueError, match="clustering must be one of"):
        GaussianMixtureWeights(clustering="whitened")


def test_supervised_recognition_at_least_the_dense_reference(hard_case):
    demos, labels, test, test_labels = hard_case
    model = mixip.InteractionPrimitives("leader", n_basis=N_BASIS).fit(demos, labels=labels)
    ref = DenseReference(model.basis_, list(demos), labels, 24, model.observation_noise_)
    ours = model_accuracy(model, test, test_labels, dict(enumerate(np.unique(labels))))
    theirs = reference_accuracy(ref, test, test_labels)
    assert np.all(ours >= theirs), (ours, theirs)
    assert theirs[-1] > 0.6                      # a case where recognition is possible ...
    assert theirs[0] < 0.95                      # ... and not trivial


def test_gmm_clusters_the_tasks_on_principal_scores():
    """Standardising every weight lets noise and the still joints' postures decide.

    The GMM's partition of the training demonstrations (adjusted Rand index against the
    tasks, two EM seeds on each of three training sets) on the weights' leading principal
    scores (the default) and on the standardised weights.
    """
    from mixip.fitting import fit_weights
    from mixip.gaussian import component_log_densities

    basis = mixip.InteractionPrimitives(n_basis=N_BASIS)._resolve()["basis"][1]
    scores = {"pca": [], "standardised": []}
    for seed in (1, 2, 3):
        train, labels, agents = overlapping_reaches(10, rng=seed)
        weights = fit_weights(mixip.DemonstrationSet(train, agents), basis).weights
        for clustering, out in scores.items():
            est = GaussianMixtureWeights(n_components=4, covariance_floor=1e-3, n_init=1,
                                         clustering=clustering)
            for start in range(2):
                mix = est.fit(weights, rng=np.random.default_rng(start))
                assigned = np.argmax(component_log_densities(weights, mix.means,
                                                             mix.covariances), axis=1)
                out.append(_adjusted_rand(labels, assigned))
    pca, standardised = np.mean(scores["pca"]), np.mean(scores["standardised"])
    assert pca > 0.75, scores
    assert pca > standardised + 0.15, scores


@pytest.mark.parametrize("supervised", [True, False])
def test_three_task_handover_recognised_at_30_percent(supervised):
    train = synthetic_handover(30, n_tasks=3, rng=2)
    test = synthetic_handover(30, n_tasks=3, rng=102)
    demos = train.demonstrations()
    if supervised:
        model = mixip.InteractionPrimitives("leader", n_basis=10).fit(demos)
        task_of = dict(enumerate(np.unique(train.labels)))
    else:
        model = mixip.InteractionPrimitives(
            "leader", n_basis=10, mixture="gmm", mixture_params={"n_components": 3},
            random_state=0).fit(mixip.DemonstrationSet(list(demos), demos.agents))
        task_of = majority_tasks(model, train.labels)
    accuracy = model_accuracy(model, test.trajectories, test.labels, task_of, (0.3,))
    assert accuracy[0] >= 0.99


def test_recognition_benchmark_prints_both_accuracies(capsys):
    from conftest import benchmark_script

    with benchmark_script("recognition") as module:
        assert module.main(["--seeds", "1", "--held-out", "2"]) == 0
    out = capsys.readouterr().out
    assert "training seed 1: mixip [" in out and "reference [" in out
    assert "of 3 points; mean difference at 30 / 50 / 80 %" in out
