"""Cross-validated calibration of the predicted band (``calibration="cv"``).

The Gaussian posterior is exact for the model, but the model is learned from a few dozen
demonstrations: with fewer demonstrations than weights the regression of the controlled
weights on the observed ones fits the training set better than it predicts a new one, and
the band comes out too narrow, more so as more is observed. Calibration measures that on
the training demonstrations themselves and rescales the band to match.

For ``folds`` splits of the training demonstrations, a copy of the model (same settings,
no calibration) is fitted on the other folds, and up to ``max_held_out`` held-out
demonstrations are predicted after observing the fractions ``ANCHORS`` of the observed
agent's movement, with the model's own phase estimator (the true phases when it is
``"known"``; an estimated phase streams the readings through a session, so the scales are
those of the session's predictions), and scored on the readings still to come. For each
anchor ``a`` and controlled DOF ``d``, the scale ``s[a, d] >= 0.1`` is the smallest factor of the
posterior variance ``v`` for which the 95 % band of readings, ``mean -/+ 1.96 sqrt(s v +
r_d)`` (:meth:`~mixip.Prediction.band`, ``r_d`` the DOF's reading noise
``reading_noise_``, the weight fit's residual), holds 95 % of the held-out truth (found by
bisection: the coverage grows with ``s``). The reading noise is the fit's residual, not the
``alpha`` the cross-validation may scale up for conditioning: with the scaled ``alpha``
(up to 32 times the residual) the noise alone could hold more than 98 % of the truth, and
no scale of ``v`` could narrow the band. Where even ``s = 0.1`` holds more than 95 % (the
residual, e.g. of a basis that cannot follow every stroke, is wider than the errors of
the prediction), a factor ``u[a, d]`` in ``[0.1, 1]`` of the reading noise is found the
same way, and the prediction's ``observation_noise`` is scaled by it. Online, the scales
at the last observed phase are interpolated linearly between anchors, and the controlled
weights' covariance is scaled per DOF, ``S -> D S D`` with ``D = diag(sqrt(s_d))`` over
each DOF's ``N`` weights: the mean is unchanged, and samples, bands and commands widen (or
narrow) together. A scale
below one narrows a band that the held-out truth shows to be too wide (the covariance
regularisation chosen for the mean can leave the posterior conservative).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .agents import DemonstrationSet
    from .model import InteractionPrimitives

__all__ = ["Calibration", "ANCHORS", "CALIBRATIONS", "check_calibration",
           "cross_validated_calibration"]

ANCHORS = (0.0, 0.1, 0.3, 0.5, 0.8, 1.0)
CALIBRATIONS = (None, "cv")
_Z95 = 1.959963984540054
#: Narrowing is bounded at a tenth of the posterior variance: a band is never reduced to
#: the observation noise alone by a few dozen held-out demonstrations.
_LOG2_MIN_SCALE = float(np.log2(0.1))


@dataclass(frozen=True)
class Calibration:
    """Variance scales of the controlled DOFs as a function of the observed phase.

    Attributes
    ----------
    phases : ndarray, shape (A,)
        Increasing anchor phases in [0, 1].
    scales : ndarray, shape (A, Q)
        Variance factor (> 0) of each controlled DOF's posterior at each anchor.
    noise_scales : ndarray, shape (A, Q), optional
        Factor (> 0) of each controlled DOF's reading noise at each anchor: below one only
        where the posterior's factor is at its bound and the band still holds more than
        95 % (``None``: all ones, a calibration saved before these existed).
    """

    phases: np.ndarray
    scales: np.ndarray
    noise_scales: np.ndarray | None = None

    def __post_init__(self) -> None:
        a = np.shape(self.phases)
        if len(a) != 1 or np.ndim(self.scales) != 2 or np.shape(self.scales)[0] != a[0]:
            raise ValueError(f"calibration phases {np.shape(self.phases)} and scales "
                             f"{np.shape(self.scales)} do not match; expected (A,) and (A, Q)")
        if np.any(np.diff(self.phases) <= 0) or not np.all(self.scales > 0.0):
            raise ValueError("calibration phases must increase and scales must be > 0")
        if self.noise_scales is not None and (
                np.shape(self.noise_scales) != np.shape(self.scales)
                or not np.all(self.noise_scales > 0.0)):
            raise ValueError(f"calibration noise scales of shape "
                             f"{np.shape(self.noise_scales)}; expected positive factors of "
                             f"the scales' shape {np.shape(self.scales)}")

    def _interpolated(self, table: np.ndarray, phase: float) -> np.ndarray:
        if not np.isfinite(phase):
            return table[0].copy()
        t = min(max(phase, self.phases[0]), self.phases[-1])
        i = min(int(np.searchsorted(self.phases, t, side="right")) - 1, len(self.phases) - 2)
        w = (t - self.phases[i]) / (self.phases[i + 1] - self.phases[i])
        return (1.0 - w) * table[i] + w * table[i + 1]

    def at(self, phase: float) -> np.ndarray:
        """Variance scales ``(Q,)`` after observing up to ``phase`` (``nan``: nothing seen).

        Linear between the two anchors around ``phase``, constant beyond the first and last.
        """
        return self._interpolated(self.scales, phase)

    def scaled(self, covs: np.ndarray, phase: float, *, repeat: int = 1) -> np.ndarray:
        """``covs`` ``(..., Q r, Q r)`` with each DOF's ``repeat`` rows and columns scaled.

        By the square root of the DOF's variance scale :meth:`at` ``phase``: ``D S D`` with
        ``D = diag(sqrt(s_d))``, each ``s_d`` repeated ``repeat`` times (1 for trajectories,
        ``N`` for weights).
        """
        root = np.repeat(np.sqrt(self.at(phase)), repeat)
        return covs * root[:, None] * root[None, :]

    def noise_at(self, phase: float) -> np.ndarray:
        """Reading-noise factors ``(Q,)`` after observing up to ``phase``, as :meth:`at`."""
        if self.noise_scales is None:
            return np.ones(self.scales.shape[1])
        return self._interpolated(self.noise_scales, phase)


def check_calibration(value: object) -> str | None:
    """Return ``value`` if it names a calibration (``None`` or ``"cv"``), else raise."""
    if value not in CALIBRATIONS:
        raise ValueError(f"calibration must be None or 'cv', got {value!r}")
    return value


def cross_validated_calibration(model: InteractionPrimitives, demos: DemonstrationSet,
                                labels: np.ndarray | None, *, folds: int = 5,
                                max_held_out: int = 40,
                                rng: np.random.Generator) -> Calibration:
    """Scales of the module docstring, measured by ``folds``-fold cross-validation.

    Parameters
    ----------
    model : InteractionPrimitives
        The model being fitted (its parameters are copied; it is not modified).
    demos : DemonstrationSet
        Its training demonstrations.
    labels : ndarray of int, shape (n_demos,), optional
        Task labels passed to each fold's fit.
    folds : int
        Number of folds (at most the number of demonstrations).
    max_held_out : int
        Held-out demonstrations predicted in all (spread over the folds).
    rng : numpy.random.Generator
        Draws the folds.

    Returns
    -------
    Calibration
    """
    n = len(demos)
    if n < 3:
        raise ValueError(f"calibration='cv' needs at least 3 demonstrations (each fold is "
                         f"fitted without some of them), got {n}")
    folds = min(folds, n)
    order = rng.permutation(n)
    fold_of = np.empty(n, dtype=int)
    fold_of[order] = np.arange(n) % folds
    per_fold = max(1, max_held_out // folds)
    # the folds use the model's own (resolved) estimator and noise, so the floor and noise
    # chosen by cross-validation are the ones calibrated, not each fold's own choice
    params = {**model.get_params(), "calibration": None, "n_jobs": None,
              "mixture": model.backends_["mixture"][1], "mixture_params": None,
              "observation_noise": model.observation_noise_,
              "noise_correlation": model.noise_correlation_,
              "noise_white_fraction": model.noise_white_fraction_}
    # every fold's seed is drawn before any fold runs: the result is the same whatever
    # runs the folds (serially, on joblib workers or on a Dask cluster) and in any order
    seeds = np.random.SeedSequence(int(rng.integers(2**63))).spawn(folds)
    jobs = []
    for f in range(folds):
        train = np.flatnonzero(fold_of != f)
        held = order[fold_of[order] == f][:per_fold]
        fold_params = {**params, "random_state": int(seeds[f].generate_state(1)[0])}
        jobs.append((f, fold_params, train, held))
    from joblib import Parallel, delayed

    results = Parallel(n_jobs=model.n_jobs)(
        delayed(_fold)(f, folds, p, demos, labels, train, held)
        for f, p, train, held in jobs)
    errors: list[list[np.ndarray]] = [[] for _ in ANCHORS]
    variances: list[list[np.ndarray]] = [[] for _ in ANCHORS]
    for fold_errors, fold_variances in results:
        for a in range(len(ANCHORS)):
            errors[a] += fold_errors[a]
            variances[a] += fold_variances[a]
    # the noise of the band being calibrated: the model's own reading noise (the folds are
    # given the model's alpha, so their reading_noise_ would be that alpha)
    alpha = model.reading_noise_                                           # (Q,)
    q = model.n_controlled_dofs
    scales = np.ones((len(ANCHORS), q))
    noise_scales = np.ones((len(ANCHORS), q))
    for a in range(len(ANCHORS)):
        err = np.concatenate(errors[a], axis=0)
        var = np.concatenate(variances[a], axis=0)
        for d in range(q):
            scales[a, d], noise_scales[a, d] = _coverage_scale(err[:, d], var[:, d],
                                                               float(alpha[d]))
    return Calibration(np.array(ANCHORS), scales, noise_scales)


def _fold(f: int, folds: int, params: dict, demos: DemonstrationSet,
          labels: np.ndarray | None, train: np.ndarray, held: np.ndarray
          ) -> tuple[list[list[np.ndarray]], list[list[np.ndarray]]]:
    """Fit without fold ``f``; its held-out errors and posterior variances per anchor."""
    from .model import InteractionPrimitives

    try:
        sub = InteractionPrimitives(**params).fit(
            demos.subset(train), labels=None if labels is None else labels[train])
    except ValueError as exc:
        raise ValueError(f"calibration='cv': the model could not be fitted without "
                         f"fold {f + 1} of {folds} ({len(train)} demonstrations left): "
                         f"{exc}") from exc
    errors: list[list[np.ndarray]] = [[] for _ in ANCHORS]
    variances: list[list[np.ndarray]] = [[] for _ in ANCHORS]
    for index in held:
        _held_out_errors(sub, demos[int(index)], demos.phases(int(index)), errors, variances)
    return errors, variances


def _coverage_scale(err: np.ndarray, var: np.ndarray, alpha: float,
                    level: float = 0.95) -> tuple[float, float]:
    """Factors ``(s, u)`` of the posterior variance and the reading noise for a 95 % band.

    ``s`` is the smallest in ``[0.1, 2^60]`` with ``mean(|err| <= 1.96 sqrt(s v + a)) >=
    level`` (bisection on ``log2 s``: the coverage grows with ``s``), and ``u = 1``. When
    even ``s = 0.1`` holds more than ``level`` (the reading noise ``a`` alone is wider than
    the held-out errors), ``s = 0.1`` and ``u`` is the smallest in ``[0.1, 1]`` with
    ``mean(|err| <= 1.96 sqrt(0.1 v + u a)) >= level``.
    """
    def covered(s: float, u: float = 1.0) -> float:
        return float(np.mean(err ** 2 <= _Z95 ** 2 * (s * var + u * alpha)))

    def smallest(cover: Callable[[float], float], low: float, high: float) -> float:
        for _ in range(40):                     # log2 of the factor: cover(2^high) >= level
            mid = 0.5 * (low + high)
            low, high = (low, mid) if cover(2.0 ** mid) >= level else (mid, high)
        return float(2.0 ** high)

    s_min = 2.0 ** _LOG2_MIN_SCALE
    if covered(s_min) >= level:
        if alpha <= 0.0 or covered(s_min, s_min) >= level:
            return float(s_min), float(s_min) if alpha > 0.0 else 1.0
        return float(s_min), smallest(lambda u: covered(s_min, u), _LOG2_MIN_SCALE, 0.0)
    low, high = _LOG2_MIN_SCALE, 0.0                      # log2 of the scale
    while covered(2.0 ** high) < level and high < 60:
        low, high = high, high + 4.0
    return smallest(covered, low, high), 1.0


def _held_out_errors(model: InteractionPrimitives, traj: np.ndarray, phases: np.ndarray,
                     errors: list[list[np.ndarray]],
                     variances: list[list[np.ndarray]]) -> None:
    """Append the errors and posterior variances of one held-out demonstration."""
    obs, ctl = model.observed_dofs_, model.controlled_dofs_
    known = model.backends_["phase"][0] == "known"
    # an estimated phase is streamed through a session, as online: a joint filter's own
    # posterior (bip's) is what the session predicts from, not conditioning at its phases
    session = None if known else model.session()
    streamed = 0
    for a, fraction in enumerate(ANCHORS):
        n_obs = min(int(round(fraction * len(traj))), len(traj) - 1)
        # score what is still to come: the readings after the last observed one
        ahead = np.arange(n_obs, len(traj))
        ahead = ahead[::max(1, ahead.size // 50)]
        if session is None:
            pred = model.predict(traj[:n_obs, obs], phases=phases[:n_obs], at=phases[ahead])
        else:
            for row in traj[streamed:n_obs, obs]:
                session.step(row)
            streamed = max(streamed, n_obs)
            pred = session.predict(at=phases[ahead])
        errors[a].append(traj[ahead][:, ctl] - pred.mean)
        variances[a].append(pred.std(include_noise=False) ** 2)
