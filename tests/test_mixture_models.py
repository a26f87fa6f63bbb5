"""GMM and mixture-of-PPCA weight distributions, choice of K and task recognition."""

import numpy as np
import pytest

import mixip
from mixip.datasets import synthetic_handover
from mixip.plugins.mixture_models import GaussianMixtureWeights, MPPCAWeights


def _train_test(n_tasks, seed=2):
    train = synthetic_handover(45, n_tasks=n_tasks, rng=seed)
    test = synthetic_handover(15, n_tasks=n_tasks, rng=seed + 100)
    demos = train.demonstrations()
    unlabelled = mixip.DemonstrationSet(list(demos), demos.agents)
    return unlabelled, train.labels, test


@pytest.mark.parametrize("mixture", ["gmm", "mppca"])
def test_unsupervised_mixture_recognises_tasks(mixture):
    demos, labels, test = _train_test(3)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=10, mixture=mixture,
                                        mixture_params={"n_components": 3},
                                        random_state=0).fit(demos)
    assert model.mixture_.n_components == 3
    comps = []
    for traj in test.trajectories:
        n = int(0.3 * len(traj))
        comps.append(model.predict(traj[:n, :6], phases=np.linspace(0, 1, len(traj))[:n]).component)
    comps = np.array(comps)
    # each component maps to one task: the partition equals the labels'
    purity = sum(np.bincount(test.labels[comps == c]).max() for c in np.unique(comps))
    assert purity >= 14


def test_gmeans_finds_the_number_of_tasks():
    for seed in range(3):
        demos, _, _ = _train_test(3, seed)
        model = mixip.InteractionPrimitives(observed="leader", n_basis=10, mixture="gmm",
                                            random_state=seed).fit(demos)
        assert model.mixture_.n_components == 3


def test_cv_and_bic_choose_a_sensible_k():
    demos, _, _ = _train_test(3)
    for how in ("cv", "bic"):
        model = mixip.InteractionPrimitives(observed="leader", n_basis=6, mixture="gmm",
                                            mixture_params={"n_components": how,
                                                            "max_components": 4},
                                            random_state=0).fit(demos)
        assert 2 <= model.mixture_.n_components <= 4


def test_soft_prediction_no_worse_than_hard():
    demos, _, test = _train_test(3)
    errs = {}
    for mode in ("soft", "hard"):
        model = mixip.InteractionPrimitives(observed="leader", n_basis=10, mixture="gmm",
                                            mixture_params={"n_components": 3},
                                            prediction=mode, random_state=0).fit(demos)
        e = []
        for traj in test.trajectories:
            ph = np.linspace(0, 1, len(traj))
            n = int(0.3 * len(traj))
            e.append(np.sqrt(np.mean((model.predict(traj[:n, :6], phases=ph[:n], at=ph).mean
                                      - traj[:, 6:]) ** 2)))
        errs[mode] = np.mean(e)
    assert errs["soft"] <= errs["hard"] * 1.001


def test_mppca_components_are_low_rank_plus_isotropic():
    demos, _, _ = _train_test(3)
    est = MPPCAWeights(n_components=3, latent_dim=4)
    fit = mixip.InteractionPrimitives(observed="leader", n_basis=6, mixture=est,
                                      random_state=0).fit(demos)
    w = fit.weights_
    scale = w.std(axis=0)
    for cov in fit.mixture_.covariances:
        std_cov = cov / scale[:, None] / scale[None, :]
        eig = np.sort(np.linalg.eigvalsh(std_cov))[::-1]
        # all but the top L=4 eigenvalues equal sigma^2
        np.testing.assert_allclose(eig[4:], eig[-1], rtol=1e-6)


@pytest.mark.parametrize(("factory", "message"), [
    (lambda: GaussianMixtureWeights(n_components="aic"),
     r"n_components must be an int >= 1 or one of \['gmeans', 'bic', 'cv'\], got 'aic'"),
    (lambda: GaussianMixtureWeights(n_components=0), "n_components must be an integer >= 1"),
    (lambda: GaussianMixtureWeights(significance=2.0), r"significance must be in \(0, 1\)"),
    (lambda: MPPCAWeights(latent_dim=0), "latent_dim must be an integer >= 1"),
])
def test_bad_parameters(factory, message):
    with pytest.raises(ValueError, match=message):
        factory()


def test_k_larger_than_demonstrations_and_latent_too_large():
    weights = np.random.default_rng(0).standard_normal((6, 10))
    with pytest.raises(ValueError, match=r"n_components must be <= the number of "
                                         r"demonstrations \(6\), got 7"):
        GaussianMixtureWeights(n_components=7).fit(weights, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"latent_dim must be < the weight dimension \(10\), "
                                         r"got 10"):
        MPPCAWeights(n_components=1, latent_dim=10).fit(weights, rng=np.random.default_rng(0))


def test_models_with_mixtures_round_trip(tmp_path):
    demos, _, test = _train_test(3)
    model = mixip.InteractionPrimitives(observed="leader", n_basis=6, mixture="mppca",
                                        mixture_params={"n_components": 3, "latent_dim": 3},
                                        random_state=0).fit(demos)
    model.save(tmp_path / "m.npz")
    again = mixip.load_model(tmp_path / "m.npz")
    traj = test.trajectories[0]
    ph = np.linspace(0, 1, len(traj))
    a = model.predict(traj[:30, :6], phases=ph[:30])
    b = again.predict(traj[:30, :6], phases=ph[:30])
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-12)
    np.testing.assert_allclose(a.responsibilities, b.responsibilities, atol=1e-12)
