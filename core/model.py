"""``InteractionPrimitives``: the model users fit, condition and run online."""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .agents import Agent, DemonstrationSet
from .calibration import Calibration, check_calibration, cross_validated_calibration
from .chain import check_plan, compose_links, fit_links, is_single_link
from .errors import DataError, NotFittedError
from .fitting import WeightFit, fit_weights
from .gaussian import (
    BlockPosterior,
    Regression,
    component_log_densities,
    mixture_moments,
    trajectory_moments,
)
from .interfaces import FittedModel, Link, WeightMixture
from .noise import (
    CORRELATION_GRID,
    WHITE_FRACTION_GRID,
    WhiteningState,
    check_correlation,
    check_white_fraction,
    whiten_with_state,
)
from .prediction import Prediction
from .registry import default_registries
from .regularisation import (
    FALLBACK_FLOOR,
    FLOOR_GRID,
    NOISE_SCALE_GRID,
    cross_validated_regularisation,
)
from .validation import as_finite_array, as_generator, check_int, check_n_jobs, check_positive_float

if TYPE_CHECKING:
    from .pipeline import Session

__all__ = ["InteractionPrimitives"]

_PREDICTIONS = ("soft", "hard")
_BACKENDS = (("basis", "basis"), ("mixture", "mixture"), ("phase", "phase"),
             ("strategy", "strategy"))


class InteractionPrimitives:
    """A (mixture of) interaction ProMP(s) over several agents (thesis §3.1-3.4).

    Parameters follow scikit-learn conventions: ``__init__`` stores them, :meth:`fit`
    validates them and returns ``self``; learned attributes end in ``_``.

    Parameters
    ----------
    observed : str
        Name of the observed agent; every other agent is controlled.
    basis : str or Basis
        Registered basis name (``"gaussian"``, ``"vonmises"``, or a plugin's), or an object.
    n_basis : int
        Number of basis functions ``N`` per DOF.
    mixture : str or MixtureEstimator
        Weight-distribution estimator (``"gaussian"``: one Gaussian, one per task label).
    phase : str or PhaseEstimator
        Phase estimator used online and by :meth:`predict` with ``phases=None``.
    strategy : str or Strategy
        Multi-agent strategy: ``"one-to-all"`` (one interaction primitive over all agents,
        eq. 3.51) or ``"one-to-one"`` (pairwise primitives chained along the agents,
        Algorithm 4; see :mod:`mixip.chain`).
    observation_noise : float, optional
        Variance ``alpha`` of the observation noise (eq. 3.22). ``None``: the mean squared
        residual of the weight fit over the observed agent's DOFs times a scale chosen by
        cross-validated prediction error (``noise_scale_``); the value in use is
        ``observation_noise_``.
    noise_correlation : float, optional
        Correlation ``rho`` in ``[0, 1)`` of consecutive readings' observation noise (a
        first-order autoregression per DOF, :mod:`mixip.noise`); 0 is the thesis's white
        noise. ``None``: chosen with the noise scale by cross-validated prediction error;
        the value in use is ``noise_correlation_``. Readings given to :meth:`condition`,
        :meth:`predict` and a session are taken to be consecutive.
    noise_white_fraction : float, optional
        The share ``kappa`` in ``[0, 1]`` of the noise variance that is white, the rest
        being the autoregression of ``noise_correlation`` (:mod:`mixip.noise`); 0 is a
        plain autoregression. ``None``: chosen with the correlation and the noise scale by
        cross-validated prediction error; the value in use is ``noise_white_fraction_``.
    ridge : float
        Relative ridge of the weight fit (:func:`mixip.fitting.fit_weights`).
    prediction : {"soft", "hard"}
        With several components: predict with the mixture of the conditioned components
        (moment matched) or with the most probable one (thesis Algorithm 2).
    basis_params, mixture_params, phase_params, strategy_params : dict, optional
        Keyword parameters of the backends (when given by name).
    calibration : {None, "cv"}
        ``"cv"``: widen the predicted band by variance scales measured by cross-validation
        on the training demonstrations (:mod:`mixip.calibration`); fitting then costs
        about six fits. ``None``: the exact Gaussian posterior of the fitted model.
    random_state : int, Generator or None
        Seed of the estimators that draw random numbers.
    n_jobs : int or None
        Parallel jobs of the fits ``calibration="cv"`` makes (joblib): ``None`` defers to
        ``joblib.parallel_config`` (serial by default), ``-1`` uses every core. Under
        ``with joblib.parallel_config(backend="dask"):`` the fits run on a Dask cluster.
        The result does not depend on it: each fold is seeded from ``random_state``
        before any runs. Not saved with the model.

    Attributes
    ----------
    agents_ : tuple of Agent
    controlled_ : tuple of str
        The controlled agents, in column order.
    basis_ : Basis
    weights_ : ndarray, shape (n_demos, n_dofs * N)
        Weights of the training demonstrations (eq. 3.4).
    links_ : list of Link
        The strategy's plan, in prediction order.
    link_mixtures_ : list of WeightMixture
        The distribution learned for each link, over its agents' weights.
    mixture_ : WeightMixture
        The distribution over all agents' weights: the single link's, or the links
        composed into one joint (:func:`mixip.chain.compose_links`).
    observation_noise_ : float
        The ``alpha`` in use.
    noise_correlation_ : float
        The ``rho`` in use.
    noise_white_fraction_ : float
        The ``kappa`` in use.
    residual_var_ : ndarray, shape (n_dofs,)
        Mean squared residual of the weight fit per DOF.
    reading_noise_ : ndarray, shape (Q,)
        The noise variance of a controlled DOF's readings about its trajectory, which the
        band of readings adds to the posterior variance (:meth:`Prediction.band`): the
        weight fit's residual of each controlled DOF, or ``observation_noise`` where it
        is given. Not ``observation_noise_``, which the cross-validation may scale for
        conditioning.
    lengths_ : ndarray of int, shape (n_demos,)
        Number of readings of each training demonstration (phase velocity ``1 /
        (length - 1)``); ``None`` for a model loaded from a file that did not store them.
    supervised_ : bool or None
        Whether :meth:`fit` used task labels (``None``: loaded from a file that does not
        say).
    rest_tolerance_ : float or None
        The training demonstrations' :meth:`~mixip.DemonstrationSet.trim_rest` tolerance
        (``None``: untrimmed); :meth:`prepare` applies it to new recordings.
    fitted_ : FittedModel
        What the plugins read of the learned state (:class:`mixip.interfaces.FittedModel`).
    calibration_ : Calibration or None
        The variance scales of ``calibration="cv"``.
    covariance_floor_ : float or None
        The relative covariance floor in use (chosen by cross-validation when the mixture
        estimator's ``covariance_floor`` is ``"cv"``, the default); ``None`` for an
        estimator without one.
    noise_scale_ : float
        ``observation_noise_`` over the weight fit's mean squared residual of the observed
        DOFs: chosen by cross-validation when ``observation_noise=None``, else 1.
    regularisation_ : RegularisationChoice or None
        Every candidate floor, noise scale and correlation with its cross-validated
        prediction error at 30 / 50 / 80 % observed
        (:func:`mixip.regularisation.cross_validated_regularisation`); ``None`` for a
        loaded model.
    """

    def __init__(self, observed: str | None = None, *, basis: Any = "gaussian",
                 n_basis: int = 15, mixture: Any = "gaussian", phase: Any = "known",
                 strategy: Any = "one-to-all", observation_noise: float | None = None,
                 noise_correlation: float | None = None,
                 noise_white_fraction: float | None = None, ridge: float = 1e-6,
                 prediction: str = "soft",
                 basis_params: dict | None = None, mixture_params: dict | None = None,
                 phase_params: dict | None = None, strategy_params: dict | None = None,
                 calibration: str | None = None, random_state: Any = None,
                 n_jobs: int | None = None) -> None:
        self.observed = observed
        self.basis = basis
        self.n_basis = n_basis
        self.mixture = mixture
        self.phase = phase
        self.strategy = strategy
        self.observation_noise = observation_noise
        self.noise_correlation = noise_correlation
        self.noise_white_fraction = noise_white_fraction
        self.ridge = ridge
        self.prediction = prediction
        self.basis_params = basis_params
        self.mixture_params = mixture_params
        self.phase_params = phase_params
        self.strategy_params = strategy_params
        self.calibration = calibration
        self.random_state = random_state
        self.n_jobs = n_jobs

    def __repr__(self) -> str:
        fitted = "fitted" if self.is_fitted else "not fitted"
        return (f"InteractionPrimitives(observed={self.observed!r}, basis={self.basis!r}, "
                f"n_basis={self.n_basis}, mixture={self.mixture!r}, phase={self.phase!r}; "
                f"{fitted})")

    # ------------------------------------------------------------------ configuration
    def get_params(self) -> dict[str, Any]:
        """The constructor parameters (scikit-learn convention)."""
        return {name: getattr(self, name) for name in (
            "observed", "basis", "n_basis", "mixture", "phase", "strategy",
            "observation_noise", "noise_correlation", "noise_white_fraction", "ridge",
            "prediction", "basis_params", "mixture_params", "phase_params", "strategy_params",
            "calibration", "random_state", "n_jobs")}

    def _resolve(self) -> dict[str, Any]:
        """Validate the parameters and build the backends (``{kind: (name, object)}``)."""
        check_int(self.n_basis, "n_basis", minimum=2)
        check_positive_float(self.ridge, "ridge", allow_zero=True)
        if self.observation_noise is not None:
            check_positive_float(self.observation_noise, "observation_noise")
        if self.noise_correlation is not None:
            check_correlation(self.noise_correlation)
        if self.noise_white_fraction is not None:
            check_white_fraction(self.noise_white_fraction)
        if self.prediction not in _PREDICTIONS:
            raise ValueError(f"prediction must be 'soft' or 'hard', got {self.prediction!r}")
        check_calibration(self.calibration)
        check_n_jobs(self.n_jobs)
        regs = default_registries()
        built = {}
        for attr, kind in _BACKENDS:
            spec = getattr(self, attr)
            params = dict(getattr(self, f"{attr}_params") or {})
            if kind == "basis":
                params.setdefault("n_basis", self.n_basis)
            if isinstance(spec, str):
                built[kind] = (spec, getattr(regs, kind).create(spec, **params))
            else:
                built[kind] = (_registered_name(getattr(regs, kind), spec), spec)
        return built

    # ---------------------------------------------------------------------- fitting
    def fit(self, demos: DemonstrationSet, labels: Sequence[int] | None = None, *,
            progress: Callable[[str], None] | None = None) -> InteractionPrimitives:
        """Learn the interaction primitive(s) from demonstrations.

        Parameters
        ----------
        demos : DemonstrationSet
            From :func:`mixip.load_demonstrations`.
        labels : sequence of int, optional
            Task label of each demonstration (defaults to ``demos.labels``); when given,
            each task gets its own mixture component (supervised).
        progress : callable, optional
            Called with a line of text, with the seconds so far, as each stage starts
            (the weights, the cross-validated regularisation, the weight distribution,
            the calibration); ``mixip fit`` prints them.

        Returns
        -------
        InteractionPrimitives
            ``self``, fitted.
        """
        if not isinstance(demos, DemonstrationSet):
            raise ValueError(f"fit expects a DemonstrationSet (see mixip.load_demonstrations), "
                             f"got {type(demos).__name__}")
        if len(demos) < 2:
            raise DataError(f"fit needs at least 2 demonstrations, got {len(demos)}")
        built = self._resolve()
        shortest = int(np.argmin(demos.lengths))
        n_b = built["basis"][1].n_basis
        if n_b > demos.lengths[shortest]:
            raise DataError(f"n_basis={n_b} gives more weights per DOF than the "
                            f"{demos.lengths[shortest]} rows of the shortest demonstration "
                            f"({demos.sources[shortest]}): its weights would be fitted to "
                            f"nothing; use n_basis <= {demos.lengths[shortest]} (10-30 is "
                            f"typical)")
        names = tuple(a.name for a in demos.agents)
        if self.observed not in names:
            raise ValueError(f"observed must name one of the agents {list(names)}, "
                             f"got {self.observed!r}")
        links = check_plan(built["strategy"][1].plan(names, self.observed), names,
                           self.observed, f"strategy {built['strategy'][0] or 'object'!r}")
        if labels is None:
            labels = demos.labels
        elif len(labels) != len(demos):
            raise ValueError(f"expected {len(demos)} labels (one per demonstration), "
                             f"got {len(labels)}")
        labels_arr = None if labels is None else np.asarray(labels)
        basis = built["basis"][1]
        start = time.perf_counter()

        def stage(text: str) -> None:
            if progress is not None:
                progress(f"[{time.perf_counter() - start:6.1f} s] {text}")

        stage(f"basis weights of {len(demos)} demonstrations ({sum(demos.lengths)} rows)")
        wfit = fit_weights(demos, basis, ridge=self.ridge)
        rng = as_generator(self.random_state)
        stage("the covariance floor and the observation noise (cross-validated)")
        built["mixture"], alpha, (rho, white) = self._regularise(
            built["mixture"], basis, wfit, demos, labels_arr, rng)
        stage(f"the weight distribution ({built['mixture'][0] or 'custom'})")
        if is_single_link(links):
            link_mixtures = [built["mixture"][1].fit(wfit.weights, labels=labels_arr, rng=rng)]
        else:
            link_mixtures = fit_links(built["mixture"][1], wfit.weights, demos.agents, links,
                                      basis.n_basis, labels_arr, rng)
        self._set_fitted(demos.agents, built, links, wfit.weights, wfit.residual_var,
                         link_mixtures, demos.lengths)
        self.rest_tolerance_ = demos.rest_tolerance
        self.supervised_ = labels_arr is not None
        if alpha is not None:
            self.observation_noise_ = alpha
        self.noise_correlation_, self.noise_white_fraction_ = rho, white
        self._build_fitted()
        if self.calibration == "cv":
            stage("the band's calibration (5 folds)")
            self.calibration_ = cross_validated_calibration(
                self, demos, labels_arr, rng=as_generator(self.random_state))
        return self

    def partial_fit(self, demos: DemonstrationSet) -> InteractionPrimitives:
        """Learn from more demonstrations without starting over.

        The new demonstrations' weights (eq. 3.3) join the stored ones and the weight
        distribution is estimated again from all of them (for one Gaussian the mean and
        covariance of eq. 3.8-3.10; a mixture is fitted again with the model's
        ``random_state``). The regularisation chosen at :meth:`fit` is kept: the covariance
        floor, the noise scale (so ``alpha`` follows the pooled fit residual), the noise
        correlation and white fraction; fit again to choose them anew. The result equals
        :meth:`fit` on all the demonstrations with those given (``covariance_floor``,
        ``observation_noise``, ``noise_correlation``, ``noise_white_fraction``).

        Parameters
        ----------
        demos : DemonstrationSet
            Demonstrations with the model's agents; trimmed as the training set was
            (:meth:`prepare`).

        Returns
        -------
        InteractionPrimitives
            ``self``, updated.

        Raises
        ------
        ValueError
            For a calibrated model (its band would need calibrating again: fit), a model
            fitted with task labels (they are not stored), a model loaded from a file
            without the demonstrations' lengths, or demonstrations of other agents.
        """
        self._check_fitted("partial_fit")
        if not isinstance(demos, DemonstrationSet):
            raise ValueError(f"partial_fit expects a DemonstrationSet, got "
                             f"{type(demos).__name__}")
        if tuple(demos.agents) != tuple(self.agents_):
            raise ValueError(f"partial_fit needs demonstrations of the model's agents "
                             f"{[(a.name, a.dofs) for a in self.agents_]}, got "
                             f"{[(a.name, a.dofs) for a in demos.agents]}")
        if self.calibration_ is not None:
            raise ValueError("partial_fit: this model's band is calibrated "
                             "(calibration='cv'); fit it again on all the demonstrations")
        if self.supervised_ is not False:
            raise ValueError("partial_fit: this model was fitted with task labels, which it "
                             "does not keep (or comes from a file that does not say); fit "
                             "it again on all the demonstrations")
        if self.lengths_ is None:
            raise ValueError("partial_fit: this model was loaded from a file without the "
                             "demonstrations' lengths; fit it again")
        demos = self.prepare(demos)
        if demos.labels is not None:
            raise ValueError("partial_fit: the new demonstrations carry task labels; "
                             "supervised models are fitted with fit()")
        wfit = fit_weights(demos, self.basis_, ridge=self.ridge)
        weights = np.vstack([self.weights_, wfit.weights])
        old_rows, new_rows = float(self.lengths_.sum()), float(demos.lengths.sum())
        residual = ((self.residual_var_ * old_rows + wfit.residual_var * new_rows)
                    / (old_rows + new_rows))
        lengths = np.concatenate([self.lengths_, demos.lengths])
        estimator = self.backends_["mixture"][1]          # holds the chosen floor
        rng = as_generator(self.random_state)
        if is_single_link(self.links_):
            mixtures = [estimator.fit(weights, labels=None, rng=rng)]
        else:
            mixtures = fit_links(estimator, weights, self.agents_, self.links_,
                                 self.basis_.n_basis, None, rng)
        rho, white = self.noise_correlation_, self.noise_white_fraction_
        scale, tolerance = self.noise_scale_, self.rest_tolerance_
        self._set_fitted(self.agents_, self.backends_, self.links_, weights, residual,
                         mixtures, lengths)
        if self.observation_noise is None:
            self.observation_noise_ = scale * float(np.mean(residual[self.observed_dofs_]))
        self.noise_correlation_, self.noise_white_fraction_ = rho, white
        self.rest_tolerance_ = tolerance
        self.supervised_ = False
        self._build_fitted()
        return self

    def _regularise(self, mixture: tuple[str, Any], basis: Any, wfit: WeightFit,
                    demos: DemonstrationSet, labels: np.ndarray | None,
                    rng: np.random.Generator
                    ) -> tuple[tuple[str, Any], float | None, tuple[float, float]]:
        """Choose the covariance floor and the observation noise from the data.

        The estimator's ``covariance_floor="cv"`` (the default) and the model's
        ``observation_noise=None``, ``noise_correlation=None`` and
        ``noise_white_fraction=None`` are chosen together by
        :func:`mixip.regularisation.cross_validated_regularisation`, for the observed agent
        against all controlled agents, within each task label or, for an unsupervised
        mixture, within the components of a provisional fit with
        :data:`~mixip.regularisation.FALLBACK_FLOOR`. Sets ``covariance_floor_``,
        ``noise_scale_`` and ``regularisation_``.

        Returns
        -------
        mixture : (str, MixtureEstimator)
            The estimator, rebuilt with the chosen floor when it was ``"cv"``.
        alpha : float or None
            The chosen observation noise variance; ``None`` when it was given.
        (rho, kappa) : (float, float)
            The noise correlation and white fraction, chosen or given.
        """
        name, estimator = mixture
        params_of = getattr(estimator, "params", None)
        floor = params_of().get("covariance_floor") if callable(params_of) else None
        if floor is None and getattr(estimator, "covariance_floor", None) == "cv":
            raise ValueError(f"mixture estimator {type(estimator).__name__}: "
                             f"covariance_floor='cv' needs a params() method returning its "
                             f"constructor keywords (see mixip.interfaces.MixtureEstimator)")
        obs_dofs, ctl_dofs, _, _ = _dof_indices(demos.agents, self.observed, basis.n_basis)
        weight_var = float(np.mean(np.var(wfit.weights, axis=0)))
        residual = self._noise(wfit.residual_var, obs_dofs, weight_var)
        fixed_floor = FALLBACK_FLOOR if floor in (None, "cv") else floor
        params = params_of() if floor == "cv" else {}
        groups = labels
        if groups is None and floor == "cv" and name != "gaussian":
            provisional = type(estimator)(**{**params, "covariance_floor": FALLBACK_FLOOR})
            fitted = provisional.fit(wfit.weights, labels=None,
                                     rng=np.random.default_rng(rng.integers(2**63)))
            groups = np.argmax(component_log_densities(
                wfit.weights, fitted.means, fitted.covariances), axis=1)
            if isinstance(params.get("n_components"), str):
                # the number of components does not depend on the floor: keep the one the
                # provisional fit chose instead of choosing it again
                params = {**params, "n_components": fitted.n_components}
        choice = cross_validated_regularisation(
            list(demos), wfit.weights, basis, obs_dofs, ctl_dofs, residual,
            floors=FLOOR_GRID if floor == "cv" else (fixed_floor,),
            noise_scales=NOISE_SCALE_GRID if self.observation_noise is None else (1.0,),
            correlations=(CORRELATION_GRID if self.noise_correlation is None
                          else (float(self.noise_correlation),)),
            white_fractions=(WHITE_FRACTION_GRID if self.noise_white_fraction is None
                             else (float(self.noise_white_fraction),)),
            groups=groups)
        self.regularisation_ = choice
        self.noise_scale_ = choice.noise_scale
        self.covariance_floor_ = None if floor is None else choice.floor
        if floor == "cv":
            mixture = (name, type(estimator)(**{**params, "covariance_floor": choice.floor}))
        alpha = None if self.observation_noise is not None else residual * choice.noise_scale
        return mixture, alpha, (choice.correlation, choice.white_fraction)

    def _set_fitted(self, agents: tuple[Agent, ...], built: dict[str, Any], links: list[Link],
                    weights: np.ndarray, residual_var: np.ndarray,
                    link_mixtures: list[WeightMixture],
                    lengths: np.ndarray | None = None) -> None:
        """Set the learned state and everything derived from it (also used by loading)."""
        self.agents_ = tuple(agents)
        self.backends_ = built
        self.basis_ = built["basis"][1]
        n_b = self.basis_.n_basis
        self.links_ = links
        self.link_mixtures_ = list(link_mixtures)
        self.controlled_ = tuple(a.name for a in agents if a.name != self.observed)
        self.weights_ = weights
        self.residual_var_ = residual_var
        self.noise_correlation_ = (0.0 if self.noise_correlation is None
                                   else float(self.noise_correlation))
        self.noise_white_fraction_ = (0.0 if self.noise_white_fraction is None
                                      else float(self.noise_white_fraction))
        self.lengths_ = None if lengths is None else np.asarray(lengths, dtype=np.int64)
        self.rest_tolerance_: float | None = None
        self.supervised_: bool | None = None
        self.calibration_: Calibration | None = None
        mixture = (link_mixtures[0] if is_single_link(links)
                   else compose_links(link_mixtures, agents, links, n_b))
        self.mixture_ = mixture
        self.dof_names_ = [f"{a.name}[{i}]" for a in agents for i in range(a.dofs)]
        (self.observed_dofs_, self.controlled_dofs_, self._obs_idx,
         self._ctl_idx) = _dof_indices(agents, self.observed, n_b)
        scale = float(np.mean(np.diagonal(mixture.covariances, axis1=1, axis2=2)))
        self.observation_noise_ = self._noise(residual_var, self.observed_dofs_, scale)
        self.reading_noise_ = (np.full(self.controlled_dofs_.size, float(self.observation_noise))
                               if self.observation_noise is not None
                               else np.asarray(residual_var, dtype=float)[self.controlled_dofs_])
        low_rank = mixture.low_rank
        self._regression = Regression.from_joint(mixture.means, mixture.covariances,
                                                 self._obs_idx, self._ctl_idx, low_rank)
        o = np.ix_(self._obs_idx, self._obs_idx)
        self.observed_prior_ = BlockPosterior(
            mixture.means[:, self._obs_idx].copy(),
            np.array([c[o] for c in mixture.covariances]),
            np.log(mixture.weights), self.observed_dofs_.size,
            low_rank=None if low_rank is None else low_rank.take(self._obs_idx))

    def _build_fitted(self) -> None:
        """Set :attr:`fitted_`, the plugins' view of the learned state (after fit or load)."""
        self.fitted_ = FittedModel(
            basis=self.basis_, observed_prior=self.observed_prior_,
            observation_noise=float(self.observation_noise_),
            noise_scale=float(getattr(self, "noise_scale_", 1.0)),
            noise_correlation=float(self.noise_correlation_),
            noise_white_fraction=float(self.noise_white_fraction_), lengths=self.lengths_,
            observed_weights=self.weights_[:, self._obs_idx], regression=self._regression,
            observed_dofs=self.observed_dofs_, controlled_dofs=self.controlled_dofs_,
            dof_names=tuple(self.dof_names_), random_state=self.random_state,
            ridge=float(self.ridge))

    def _restore_regularisation(self) -> None:
        """Set ``covariance_floor_`` and ``noise_scale_`` of a loaded model from its state.

        The floor is the estimator's saved one; the scale is ``observation_noise_`` over the
        fit residual; ``regularisation_`` (the candidates' errors) is not saved: ``None``.
        """
        self._check_fitted("restoring its regularisation")
        estimator = self.backends_["mixture"][1]
        params_of = getattr(estimator, "params", None)
        self.covariance_floor_ = (params_of().get("covariance_floor")
                                  if callable(params_of) else None)
        residual = float(np.mean(self.residual_var_[self.observed_dofs_]))
        self.noise_scale_ = self.observation_noise_ / residual if residual > 0 else 1.0
        self.regularisation_ = None

    def _noise(self, residual_var: np.ndarray, obs_dofs: np.ndarray, scale: float) -> float:
        """The ``alpha`` of eq. 3.22: given, or the observed DOFs' mean fit residual."""
        if self.observation_noise is not None:
            return float(self.observation_noise)
        alpha = float(np.mean(residual_var[obs_dofs]))
        return max(alpha, 1e-12 * max(scale, 1e-300), 1e-300)

    @property
    def is_fitted(self) -> bool:
        """Whether :meth:`fit` (or loading) has set the learned state."""
        return hasattr(self, "mixture_")

    def _check_fitted(self, what: str) -> None:
        if not self.is_fitted:
            raise NotFittedError(f"this InteractionPrimitives is not fitted yet; call "
                                 f"fit(demos) before {what}")

    @property
    def n_observed_dofs(self) -> int:
        """``P``: DOFs of the observed agent."""
        self._check_fitted("n_observed_dofs")
        return int(self.observed_dofs_.size)

    @property
    def n_controlled_dofs(self) -> int:
        """``Q``: DOFs of all controlled agents."""
        self._check_fitted("n_controlled_dofs")
        return int(self.controlled_dofs_.size)

    # -------------------------------------------------------------------- inference
    def _phases(self, phases: Any, name: str = "phases") -> np.ndarray:
        arr = as_finite_array(phases if np.ndim(phases) else [phases], name, ndim=1)
        if np.any(arr < 0) or np.any(arr > 1):
            raise ValueError(f"{name} must lie in [0, 1], got values in "
                             f"[{arr.min():.4g}, {arr.max():.4g}]")
        return arr

    def trajectory_distribution(self, phases: Any, *, joint: bool = False
                                ) -> tuple[np.ndarray, np.ndarray]:
        """Prior distribution of the noise-free trajectory of all DOFs (eq. 3.15).

        Parameters
        ----------
        phases : array_like, shape (n,)
            Phases in [0, 1].
        joint : bool
            Return the covariance over all phases and DOFs, phase-major.

        Returns
        -------
        mean : ndarray, shape (n, D)
        cov : ndarray, shape (n, D, D), or (n * D, n * D) with ``joint=True``

        Notes
        -----
        With several components the moments of the mixture are returned.
        """
        self._check_fitted("trajectory_distribution")
        at = self._phases(phases)
        phis = self.basis_(at)
        n_dofs = len(self.dof_names_)
        mix = self.mixture_
        means, covs = trajectory_moments(phis, mix.means, mix.covariances, n_dofs, joint=joint)
        if joint:
            means = means.reshape(means.shape[0], -1)
        return _reshape_mixture(mix.weights, means, covs, at.size, n_dofs, joint)

    def _observed(self, observed_rows: Any) -> np.ndarray:
        rows = as_finite_array(observed_rows, "observed_rows", ndim=2,
                               columns=self.n_observed_dofs,
                               what=f" (agent {self.observed!r})")
        return rows

    def condition(self, observed_rows: Any, phases: Any = None) -> BlockPosterior:
        """Posterior over the observed agent's weights after a batch of readings.

        Parameters
        ----------
        observed_rows : array_like, shape (n_steps, P)
            Readings of the observed agent.
        phases : array_like, shape (n_steps,), optional
            Their phases; ``None`` asks the phase estimator.

        Returns
        -------
        BlockPosterior
            With the components' exact log marginal likelihoods in ``log_weights``.
        """
        return self._condition(observed_rows, phases)[0]

    def _condition(self, observed_rows: Any, phases: Any
                   ) -> tuple[BlockPosterior, np.ndarray, WhiteningState | None]:
        """:meth:`condition`, the readings' phases and the noise filter after them."""
        self._check_fitted("condition")
        rows = self._observed(observed_rows)
        tracker = self.backends_["phase"][1].start(self.fitted_)
        ph = tracker.batch(rows, None if phases is None else self._phases(phases))
        if ph.shape != (rows.shape[0],):
            raise ValueError(f"expected {rows.shape[0]} phases (one per observed row), "
                             f"got {ph.shape[0]}")
        phis, white, log_jacobian, state = whiten_with_state(
            self.basis_(ph), rows, self.noise_correlation_, self.noise_white_fraction_)
        posterior = self.observed_prior_.condition_batch(phis, white, self.observation_noise_)
        return posterior.shifted(log_jacobian), ph, state

    def predict(self, observed_rows: Any, phases: Any = None, at: Any = None) -> Prediction:
        """Predict the controlled agents from a partial observation of the observed agent.

        Parameters
        ----------
        observed_rows : array_like, shape (n_steps, P)
            Readings of the observed agent (a prefix of its movement; may be empty).
        phases : array_like, shape (n_steps,), optional
            Phases of the readings; ``None`` asks the phase estimator.
        at : array_like, shape (n_at,), optional
            Phases to predict at; default 100 evenly spaced phases in [0, 1].

        Returns
        -------
        Prediction
        """
        self._check_fitted("predict")
        posterior, ph, _ = self._condition(observed_rows, phases)
        last = float(ph[-1]) if ph.size else float("nan")
        return self.predict_from(posterior, at, phase=last)

    def predict_from(self, posterior: BlockPosterior, at: Any = None, *,
                     phase: float = float("nan")) -> Prediction:
        """Prediction of the controlled agents from a posterior over the observed weights.

        ``phase`` is the phase of the last reading the posterior saw (``nan``: none); it is
        reported in the prediction and selects the scale of ``calibration="cv"``.
        """
        self._check_fitted("predict_from")
        at_arr = np.linspace(0.0, 1.0, 100) if at is None else self._phases(at, "at")
        phis = self.basis_(at_arr)
        w_means, w_covs = self._regression.predict(posterior)
        w_covs = self._calibrated(w_covs, phase, repeat=self.basis_.n_basis)
        q = self.n_controlled_dofs
        comp_means, comp_covs = trajectory_moments(phis, w_means, w_covs, q)
        resp = posterior.responsibilities
        mean, cov = self._combined(resp, comp_means, comp_covs)
        names = tuple(self.dof_names_[d] for d in self.controlled_dofs_)
        noise = self.reading_noise_.copy()
        if self.calibration_ is not None:
            noise *= self.calibration_.noise_at(phase)
        return Prediction(at_arr, mean, cov, phase, resp, comp_means, comp_covs, w_means,
                          w_covs, phis, noise, self.prediction, names)

    def _calibrated(self, covs: np.ndarray, phase: float, *, repeat: int = 1) -> np.ndarray:
        """``covs`` (``(..., Q r, Q r)``) scaled by ``calibration="cv"`` at ``phase``.

        Each controlled DOF's rows and columns (``repeat`` of them: 1 for trajectories,
        ``N`` for weights) are scaled by the square root of its calibrated variance
        scale; without a calibration ``covs`` is returned as it is.
        """
        if self.calibration_ is None:
            return covs
        return self.calibration_.scaled(covs, phase, repeat=repeat)

    def _combined(self, responsibilities: np.ndarray, means: np.ndarray, covs: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """The prediction from the components' moments (``(K, ...)``).

        The most probable component for ``prediction="hard"`` (or a single component),
        else the moment-matched mixture (:func:`mixip.gaussian.mixture_moments`).
        """
        if responsibilities.shape[0] == 1:
            return means[0], covs[0]
        if self.prediction == "hard":
            best = int(responsibilities.argmax())
            return means[best], covs[best]
        return mixture_moments(responsibilities, means, covs)

    def _combined_mean(self, responsibilities: np.ndarray, means: np.ndarray) -> np.ndarray:
        """The mean of :meth:`_combined` alone (the same component, or the mixture's mean)."""
        if responsibilities.shape[0] == 1:
            return means[0]
        if self.prediction == "hard":
            return means[int(responsibilities.argmax())]
        return responsibilities @ means

    def with_phase(self, phase: Any, phase_params: dict | None = None
                   ) -> InteractionPrimitives:
        """The fitted model with another phase estimator, without refitting.

        The learned state (weights, distribution, regularisation, noise) is shared with
        this model, not copied; only the phase estimator differs. Estimators read the model
        when a session starts, so both models can run sessions side by side.

        Parameters
        ----------
        phase : str or PhaseEstimator
            As the constructor's ``phase``.
        phase_params : dict, optional
            Its keyword parameters (when given by name).

        Returns
        -------
        InteractionPrimitives

        Raises
        ------
        ValueError
            If the model is calibrated (``calibration="cv"`` measured its band with its own
            phase estimator: refit instead).
        """
        self._check_fitted("with_phase")
        if self.calibration_ is not None:
            raise ValueError("with_phase: this model's band was calibrated with its own phase "
                             "estimator; fit a new model with phase=... instead")
        other = copy.copy(self)
        other.phase, other.phase_params = phase, phase_params
        regs = default_registries()
        if isinstance(phase, str):
            backend = (phase, regs.phase.create(phase, **dict(phase_params or {})))
        else:
            backend = (_registered_name(regs.phase, phase), phase)
        other.backends_ = {**self.backends_, "phase": backend}
        return other

    def prepare(self, demos: DemonstrationSet) -> DemonstrationSet:
        """New recordings preprocessed as the training demonstrations were.

        Trims rest rows with :attr:`rest_tolerance_` when the model's demonstrations were
        trimmed and ``demos`` are not.

        Parameters
        ----------
        demos : DemonstrationSet

        Returns
        -------
        DemonstrationSet

        Raises
        ------
        ValueError
            When ``demos`` were trimmed with another tolerance than the training set (or
            trimmed while it was not): the phases would not mean the same thing.
        """
        self._check_fitted("prepare")
        if not isinstance(demos, DemonstrationSet):
            raise ValueError(f"prepare expects a DemonstrationSet, got {type(demos).__name__}")
        mine, theirs = self.rest_tolerance_, demos.rest_tolerance
        if theirs == mine:
            return demos
        if theirs is None:
            return demos.trim_rest(mine)
        trained = "untrimmed" if mine is None else f"trimmed with trim_rest={mine:g}"
        raise ValueError(f"these demonstrations were trimmed with trim_rest={theirs:g} but "
                         f"the model's were {trained}; load them untrimmed and let "
                         f"model.prepare trim them")

    def observed_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Smallest and largest value of each observed DOF over the fitted demonstrations.

        Evaluated on the demonstrations' fitted trajectories ``Phi W_n`` at 201 evenly
        spaced phases (so a loaded model has it too).

        Returns
        -------
        low, high : ndarray, shape (P,)
        """
        self._check_fitted("observed_range")
        phi = self.basis_(np.linspace(0.0, 1.0, 201))                  # (T, N)
        n_b = self.basis_.n_basis
        w = self.weights_[:, self._obs_idx].reshape(len(self.weights_), -1, n_b)
        traj = np.einsum("tn,kdn->ktd", phi, w)                         # (K, T, P)
        return traj.min(axis=(0, 1)), traj.max(axis=(0, 1))

    def session(self, **options: Any) -> Session:
        """Start an online session (a :class:`~mixip.pipeline.Pipeline` of handlers).

        Keyword options are passed to :class:`~mixip.pipeline.Session`.
        """
        self._check_fitted("session")
        from .pipeline import Session

        return Session(self, **options)

    # ----------------------------------------------------------------- persistence
    def save(self, path: Any, *, overwrite: bool = False) -> None:
        """Save the fitted model to ``path`` (npz arrays + JSON metadata, no pickle).

        See :func:`mixip.persistence.save_model`.
        """
        from .persistence import save_model

        save_model(self, path, overwrite=overwrite)


def _dof_indices(agents: Sequence[Agent], observed: str | None, n_basis: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Observed and controlled DOFs, and their weight indices (DOF-major, eq. 3.4)."""
    obs_dofs, ctl_dofs, start = [], [], 0
    for agent in agents:
        (obs_dofs if agent.name == observed else ctl_dofs).extend(
            range(start, start + agent.dofs))
        start += agent.dofs
    obs, ctl = np.array(obs_dofs, dtype=int), np.array(ctl_dofs, dtype=int)
    return (obs, ctl, (obs[:, None] * n_basis + np.arange(n_basis)).ravel(),
            (ctl[:, None] * n_basis + np.arange(n_basis)).ravel())


def _reshape_mixture(weights: np.ndarray, means: np.ndarray, covs: np.ndarray, n_at: int,
                     n_dofs: int, joint: bool) -> tuple[np.ndarray, np.ndarray]:
    mean, cov = mixture_moments(weights, means, covs)
    if joint:
        return mean.reshape(n_at, n_dofs), cov
    return mean, cov


def _registered_name(registry, obj: Any) -> str:
    """Name under which ``obj``'s class is registered, or ``""`` (an ad-hoc object)."""
    for entry in registry.entries():
        if isinstance(entry.factory, type) and type(obj) is entry.factory:
            return entry.name
    return ""
