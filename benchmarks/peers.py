"""mixip beside its peers on the same splits, measured interleaved in one process.

For every data set the script fits each library on the same training demonstrations and
streams the same held-out demonstrations through each of them, one demonstration at a time
(every library runs on a demonstration before the next one starts; the order of the
libraries rotates from one demonstration to the next). After 30, 50 and 80 % of the
observed arm's readings it scores the prediction of the controlled arm's *remaining*
trajectory (rows ``n_obs .. end``, predicted at their true phases):

* median RMSE over the held-out demonstrations;
* mean absolute phase error of the last reading (methods that estimate the phase);
* coverage of the 95 % band: the fraction of the true remaining controlled samples inside
  ``mean +/- 1.96 sqrt(var + noise)`` per DOF, where ``var`` is the method's posterior
  variance and ``noise`` the noise variance of readings fitted on the training set: the
  mean squared residual of each library's own basis fit of the observed DOFs, and for
  mixip the noise its own band adds, ``Prediction.observation_noise`` (its basis fit's
  residual of each controlled DOF, scaled where a calibration narrows it);
* median wall time of one per-reading update in microseconds, over every streamed reading;
* the ratios of RMSE and time to mixip with the true phase.

Rows (``--mixip-phase`` chooses mixip's phase estimators):

``mixip known``
    ``InteractionPrimitives(n_basis=15)`` (with ``--calibration cv``,
    ``calibration="cv"``: the band calibrated on the training set, for this and the
    estimator rows); prediction ``model.predict(prefix, phases=truth,
    at=truth)``; time: ``session.step(reading, phase=truth)``.
``mixip <estimator>``
    The same model with ``phase=<estimator>`` (default ``bip`` and ``particle``); readings
    streamed by ``session.step(reading)``, prediction ``session.predict(at=truth)``.
``intprim known`` / ``intprim EKF``
    Bayesian Interaction Primitives (ir-lab intprim, 15 Gaussian bases, extended Kalman
    filter). Phase known: the phase is set to the truth, with zero phase velocity and zero
    phase variance, before each ``localize`` call. EKF: the phase-velocity prior of the
    demonstrations' lengths. The observation noise is ``m`` times the fitted noise, ``m``
    chosen from ``--intprim-noise`` (default 1, 4, 16) by the RMSE on demonstrations held
    out of the *training* set (never the test set), separately for the two rows.
``ProMP known``
    movement_primitives ``ProMP(n_dims=12, n_weights_per_dim=15)`` fitted with ``imitate``
    and conditioned on every observed reading by one ``condition_position`` call per
    reading (the observed DOFs with the fitted noise, the controlled ones with a variance
    of 1e6 and a zero innovation).
``dense known``
    Plain numpy: mixip's (normalised) Gaussian basis, ridge least-squares weights, sample
    covariance plus a ``1e-6`` trace-scaled ridge, one dense Kalman update (``solve``) per
    reading.

Data sets: the members of :func:`mixip.family.benchmark_family` and the recorded sets of
:data:`RECORDED` under ``--data``: the UR5 reach (``ur5-reach``: ``coppelia_ur5_reach``, 150
training demonstrations, rest rows trimmed) and the handwritten strokes
(``handwritten-2d``: ``handwritten_2d``, x observed and y predicted, 80 training). A
recorded set is split once per block of held-out demonstrations (four splits of the 200
reaches, five of the 100 strokes), so that every recording is held out once and the
scores pool all splits (:func:`load_sets`; ``--one-split`` holds out the last block
only). Peers that cannot be imported and data that is absent are skipped with a printed
reason.

Run ``python benchmarks/peers.py --help`` for the options.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.metadata
import inspect
import json
import math
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import mixip
import mixip.family

__all__ = ["FRACTIONS", "BenchSet", "DemoRun", "available_peers", "load_sets", "run",
           "format_report", "main"]

FRACTIONS = (0.3, 0.5, 0.8)
N_BASIS = 15
Z95 = 1.959963984540054
REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data"
DEFAULT_INTPRIM = REPO.parent / "shared" / "peers" / "intprim"
UR5 = "ur5-reach"
UR5_FOLDER = "coppelia_ur5_reach"
#: recorded data sets: name -> (folder under --data, agents (name, DOFs), training
#: demonstrations, rest-trimming tolerance or None, description)
RECORDED: dict[str, tuple[str, tuple[tuple[str, int], ...], int, float | None, str]] = {
    UR5: (UR5_FOLDER, (("UR5l", 6), ("UR5c", 6)), 150, 1e-4,
          "recorded two-UR5 reach, rest trimmed (150 train)"),
    "handwritten-2d": ("handwritten_2d", (("x", 1), ("y", 1)), 80, None,
                       "recorded 2-D handwritten strokes, x observed, y predicted (80 train)"),
}
QUICK_SETS = ("narrow-speed", UR5)
#: variance given to the DOFs a peer must not condition on (intprim's and ProMP's idiom)
UNOBSERVED_VAR_INTPRIM = 1e4
UNOBSERVED_VAR_PROMP = 1e6
#: memory allowed for the dense per-demonstration matrices of ProMP.imitate (bytes)
PROMP_IMITATE_BYTES = 2.0e9
#: reference row of the ratios
REFERENCE = "mixip-known"


# --------------------------------------------------------------------------- data
@dataclass(frozen=True)
class BenchSet:
    """One data set: training demonstrations and held-out trajectories.

    Attributes
    ----------
    name : str
    description : str
    train : mixip.DemonstrationSet
        Observed agent first (``n_observed`` columns), then the controlled agent.
    test : list of ndarray, shape (n_steps, n_dofs)
        Held-out trajectories; the true phase of row ``i`` is ``i / (n_steps - 1)``.
    observed : str
        Name of the observed agent.
    n_observed : int
        Number of observed DOFs (the first columns).
    rotation, n_rotations : int
        Which of the set's splits this is: a recorded set is split ``n_rotations`` times,
        each time holding out another block of its demonstrations (:func:`load_sets`).
    """

    name: str
    description: str
    train: mixip.DemonstrationSet
    test: list[np.ndarray]
    observed: str
    n_observed: int
    rotation: int = 0
    n_rotations: int = 1

    @property
    def n_dofs(self) -> int:
        """All DOFs (observed and controlled)."""
        return int(self.train.n_dofs)

    @property
    def trajectories(self) -> list[np.ndarray]:
        """The training demonstrations as a list of arrays."""
        return [np.asarray(t) for t in self.train]


def all_set_names() -> list[str]:
    """Names of every data set: the benchmark family's members, then the recorded sets.

    Returns
    -------
    list of str
    """
    return [*mixip.family.FAMILY, *RECORDED]


def load_sets(names: Sequence[str], n_test: int, data_dir: Path | None = None,
              say: Callable[[str], None] = print, rotate: bool = True,
              family_seed: int = 0) -> tuple[list[BenchSet], dict[str, str]]:
    """Build the data sets ``names``.

    A recorded set of ``n`` demonstrations with ``n_train`` for training is cut into
    ``n // (n - n_train)`` consecutive blocks of ``n - n_train`` (the UR5 reaches: four of
    50, the strokes: five of 20). With ``rotate`` each block is held out in turn, the
    model trained on the other demonstrations in their recorded order, so that every
    demonstration is held out once: one split's 50 reaches are too few (the median RMSE
    at 80 % observed of one model ranged over 0.013-0.024 from block to block, and which
    library was ahead changed with it). Without ``rotate`` only the last block is held
    out, trained on the first ``n_train``.

    Parameters
    ----------
    names : sequence of str
        Family member names and/or the names of :data:`RECORDED`.
    n_test : int
        Largest number of held-out demonstrations per set, and per split of a recorded set.
    data_dir : Path, optional
        Folder holding the recorded sets' folders (default ``../shared/data`` beside the
        repo).
    say : callable
        Receives the reason of each skipped set.
    rotate : bool
        Split each recorded set once per block (default) or once.
    family_seed : int
        Seed of :func:`mixip.family.benchmark_family`: another seed draws every family
        member's demonstrations anew (the recorded sets are the same under every seed).

    Returns
    -------
    sets : list of BenchSet
        A recorded set's splits follow one another, ``rotation`` 0, 1, ...
    skipped : dict
        Set name -> reason it was left out.
    """
    known = all_set_names()
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown data sets {unknown}; choose from {known}")
    family_names = [n for n in names if n not in RECORDED]
    members = {m.name: m for m in mixip.family.benchmark_family(family_names, n_test=n_test,
                                                                 seed=family_seed)
               } if family_names else {}
    sets, skipped = [], {}
    for name in names:
        if name not in RECORDED:
            m = members[name]
            sets.append(BenchSet(m.name, m.description, m.train, list(m.test)[:n_test],
                                 "leader", 6))
            continue
        sub, agents, n_train, trim, description = RECORDED[name]
        folder = Path(data_dir if data_dir is not None else DEFAULT_DATA) / sub
        if not folder.is_dir():
            skipped[name] = f"folder {folder} not found"
            say(f"skipping data set {name}: {skipped[name]}")
            continue
        demos = mixip.load_demonstrations(folder, [mixip.Agent(a, d) for a, d in agents],
                                          trim_rest=trim)
        if len(demos) <= n_train:
            skipped[name] = (f"{folder} holds {len(demos)} demonstrations, expected more "
                             f"than {n_train}")
            say(f"skipping data set {name}: {skipped[name]}")
            continue
        block = len(demos) - n_train
        n_blocks = len(demos) // block
        starts = [r * block for r in range(n_blocks)] if rotate else [n_train]
        for r, start in enumerate(starts):
            held = range(start, min(start + block, start + n_test))
            train = [i for i in range(len(demos)) if not start <= i < start + block][:n_train]
            sets.append(BenchSet(name, description, demos.subset(train),
                                 [np.asarray(demos[i]) for i in held], agents[0][0],
                                 agents[0][1], r, len(starts)))
    return sets, skipped


# ------------------------------------------------------------------------ peers
def available_peers(intprim_path: Path | None = None) -> tuple[dict[str, Any], dict[str, str]]:
    """Import the peers that are installed.

    Parameters
    ----------
    intprim_path : Path, optional
        Folder holding the ``intprim`` package (default ``../shared/peers/intprim``); it is
        put on ``sys.path``.

    Returns
    -------
    modules : dict
        ``"intprim"`` -> (the intprim module, its ExtendedKalmanFilter class) and
        ``"movement_primitives"`` -> the ProMP class, for the peers that import.
    reasons : dict
        Peer name -> why it is not available.
    """
    modules: dict[str, Any] = {}
    reasons: dict[str, str] = {}
    path = Path(intprim_path if intprim_path is not None else DEFAULT_INTPRIM)
    if path.is_dir() and str(path) not in sys.path:
        sys.path.insert(0, str(path))
    try:
        intprim = importlib.import_module("intprim")
        ekf = importlib.import_module("intprim.filter.spatiotemporal").ExtendedKalmanFilter
        modules["intprim"] = (intprim, ekf)
    except Exception as exc:  # any failure to import leaves the peer out, with its reason
        where = "" if path.is_dir() else f" ({path} not found)"
        reasons["intprim"] = f"cannot import intprim{where}: {type(exc).__name__}: {exc}"
    try:
        modules["movement_primitives"] = importlib.import_module(
            "movement_primitives.promp").ProMP
    except Exception as exc:
        reasons["movement_primitives"] = (f"cannot import movement_primitives.promp: "
                                          f"{type(exc).__name__}: {exc}")
    return modules, reasons


# --------------------------------------------------------------------- methods
@dataclass
class DemoRun:
    """What one method produced on one held-out demonstration.

    Attributes
    ----------
    means, variances : list of ndarray, shape (n_steps - n_obs, n_controlled)
        Predicted mean and posterior variance of the remaining controlled rows, per stop.
    phases : list of float
        Estimated phase of the last observed reading, per stop (``nan``: phase given).
    step_ns : list of int
        Wall time of each per-reading update, in nanoseconds.
    halted : str or None
        Why an online session halted, if it did.
    noises : list of ndarray, shape (n_controlled,)
        The reading noise the method's own band adds, per stop (mixip's
        ``Prediction.observation_noise``, which a calibration may scale); empty: the
        method's fitted ``noise``.
    """

    means: list[np.ndarray] = field(default_factory=list)
    variances: list[np.ndarray] = field(default_factory=list)
    phases: list[float] = field(default_factory=list)
    step_ns: list[int] = field(default_factory=list)
    halted: str | None = None
    noises: list[np.ndarray] = field(default_factory=list)


def _stops(n_steps: int) -> list[int]:
    """Number of observed readings at each fraction of :data:`FRACTIONS`."""
    return [max(1, int(round(f * n_steps))) for f in FRACTIONS]


def _gaussian_basis(phases: np.ndarray, n_basis: int = N_BASIS) -> np.ndarray:
    """The Gaussian basis of mixip, ``(n, N)``, rows divided by their sums.

    Centres linspace(0, 1, N), width (1/(N-1))^2.
    """
    centres = np.linspace(0.0, 1.0, n_basis)
    raw = np.exp(-((phases[:, None] - centres[None, :]) ** 2) / (2.0 / (n_basis - 1) ** 2))
    return raw / raw.sum(axis=1, keepdims=True)


def _block_variances(phi: np.ndarray, cov: np.ndarray, dofs: Sequence[int],
                     n_basis: int) -> np.ndarray:
    """``phi_t^T Sigma_dd phi_t`` for every row of ``phi`` (n, N) and DOF ``d``: (n, len(dofs))."""
    out = np.empty((phi.shape[0], len(dofs)))
    for j, d in enumerate(dofs):
        block = cov[d * n_basis:(d + 1) * n_basis, d * n_basis:(d + 1) * n_basis]
        out[:, j] = np.einsum("tn,nm,tm->t", phi, block, phi)
    return np.clip(out, 0.0, None)


class Method:
    """A row of the table: fit on a set, then stream a held-out demonstration.

    Attributes
    ----------
    key : str
        Short identifier (JSON key).
    label : str
        Row label of the table.
    library : str
    estimates_phase : bool
    noise : float or ndarray of shape (Q,)
        Noise variance of readings used for the coverage band (per controlled DOF for
        mixip).
    notes : dict
        Choices made while fitting (reported in the JSON).
    """

    key = ""
    label = ""
    library = ""
    estimates_phase = False

    def __init__(self) -> None:
        self.noise = float("nan")
        self.notes: dict[str, Any] = {}

    def fit(self, bset: BenchSet) -> None:
        """Fit on the training demonstrations of ``bset``."""
        raise NotImplementedError

    def run(self, traj: np.ndarray, truth: np.ndarray, stops: Sequence[int]) -> DemoRun:
        """Stream ``traj``'s observed readings up to ``stops[-1]``; predict at each stop."""
        raise NotImplementedError


class MixipKnown(Method):
    """mixip with the true phase of every reading."""

    key, label, library = "mixip-known", "mixip known", "mixip"

    def __init__(self, calibration: str | None = None,
                 params: dict[str, Any] | None = None) -> None:
        super().__init__()
        self.calibration = calibration
        self.params = dict(params or {})

    def fit(self, bset: BenchSet) -> None:
        """Fit ``InteractionPrimitives(n_basis=15, calibration=..., random_state=0)``.

        With :attr:`params` (``--mixip-params``) added to those. The seed only draws the
        calibration's folds.
        """
        self.p = bset.n_observed
        self.model = mixip.InteractionPrimitives(observed=bset.observed, n_basis=N_BASIS,
                                                 calibration=self.calibration,
                                                 random_state=0, **self.params
                                                 ).fit(bset.train)
        self.noise = self.model.reading_noise_

    def run(self, traj: np.ndarray, truth: np.ndarray, stops: Sequence[int]) -> DemoRun:
        """Time ``session.step(reading, phase=truth)``; predict with ``model.predict``."""
        out = DemoRun()
        obs = np.ascontiguousarray(traj[:, :self.p])
        session = self.model.session()
        clock = time.perf_counter_ns
        for i in range(stops[-1]):
            t0 = clock()
            res = session.step(obs[i], phase=truth[i])
            out.step_ns.append(clock() - t0)
            if res.halted and out.halted is None:
                out.halted = f"reading {i}: {res.reason}"
        for n in stops:
            pred = self.model.predict(obs[:n], phases=truth[:n], at=truth)
            out.means.append(pred.mean[n:])
            out.variances.append(np.diagonal(pred.cov, axis1=1, axis2=2)[n:])
            out.noises.append(pred.observation_noise)
            out.phases.append(float("nan"))
        return out


class MixipEstimated(Method):
    """mixip with one of its phase estimators (``phase=<name>``)."""

    library = "mixip"
    estimates_phase = True

    def __init__(self, estimator: str, calibration: str | None = None,
                 params: dict[str, Any] | None = None) -> None:
        super().__init__()
        self.estimator = estimator
        self.calibration = calibration
        self.params = dict(params or {})
        self.key = f"mixip-{estimator}"
        self.label = f"mixip {estimator}"

    def fit(self, bset: BenchSet) -> None:
        """Fit the model with ``phase=<estimator>`` (``random_state=0``, ``calibration``)."""
        self.p = bset.n_observed
        self.model = mixip.InteractionPrimitives(observed=bset.observed, n_basis=N_BASIS,
                                                 phase=self.estimator,
                                                 calibration=self.calibration,
                                                 random_state=0, **self.params
                                                 ).fit(bset.train)
        self.noise = self.model.reading_noise_

    def run(self, traj: np.ndarray, truth: np.ndarray, stops: Sequence[int]) -> DemoRun:
        """Time ``session.step(reading)``; predict with ``session.predict(at=truth)``."""
        out = DemoRun()
        obs = np.ascontiguousarray(traj[:, :self.p])
        session = self.model.session()
        clock = time.perf_counter_ns
        res = None
        for i in range(stops[-1]):
            t0 = clock()
            res = session.step(obs[i])
            out.step_ns.append(clock() - t0)
            if res.halted and out.halted is None:
                out.halted = f"reading {i}: {res.reason}"
            if i + 1 in stops:
                pred = session.predict(at=truth)
                out.means.append(pred.mean[i + 1:])
                out.variances.append(np.diagonal(pred.cov, axis1=1, axis2=2)[i + 1:])
                out.noises.append(pred.observation_noise)
                out.phases.append(float(res.phase))
        return out


@dataclass
class _BipFit:
    """intprim's trained model: basis, BIP, weight prior, fitted noise, velocity prior."""

    basis: Any
    bip: Any
    mean: np.ndarray
    cov: np.ndarray
    noise: float
    velocities: np.ndarray


class IntprimMethod(Method):
    """intprim Bayesian Interaction Primitives with its extended Kalman filter.

    Parameters
    ----------
    modules : tuple
        ``(intprim, ExtendedKalmanFilter)`` from :func:`available_peers`.
    known : bool
        Hold the phase at the truth (else estimate it with the EKF).
    multipliers : sequence of float
        Candidate multipliers of the fitted observation noise.
    n_validation : int
        Training demonstrations held out to choose the multiplier.
    """

    library = "intprim"

    def __init__(self, modules: tuple[Any, Any], known: bool,
                 multipliers: Sequence[float] = (1.0, 4.0, 16.0), n_validation: int = 5
                 ) -> None:
        super().__init__()
        self.intprim, self.ekf_class = modules
        self.known = known
        self.estimates_phase = not known
        self.key = "intprim-known" if known else "intprim-ekf"
        self.label = "intprim known" if known else "intprim EKF"
        self.multipliers = tuple(float(m) for m in multipliers)
        self.n_validation = n_validation

    def _fit_bip(self, trajectories: Sequence[np.ndarray], p: int) -> _BipFit:
        ip = self.intprim
        n_dofs = trajectories[0].shape[1]
        names = np.array([f"dof{i}" for i in range(n_dofs)])
        # The EKF needs the MixtureModel wrapper (a bare GaussianModel raises IndexError).
        basis = ip.basis.MixtureModel([ip.basis.GaussianModel(
            N_BASIS, (1.0 / (N_BASIS - 1)) ** 2, names)])
        bip = ip.BayesianInteractionPrimitive(basis)
        for demo in trajectories:
            bip.add_demonstration(np.ascontiguousarray(demo.T))
        mean, cov = bip.get_basis_weight_parameters()
        sq, count = 0.0, 0
        for demo in trajectories:
            approx = bip.get_approximate_trajectory(np.ascontiguousarray(demo.T),
                                                    num_samples=len(demo))
            resid = demo[:, :p].T - approx[:p]
            sq += float(np.sum(resid * resid))
            count += resid.size
        lengths = np.array([len(d) for d in trajectories], dtype=float)
        return _BipFit(basis, bip, mean, cov, sq / count, 1.0 / (lengths - 1.0))

    def fit(self, bset: BenchSet) -> None:
        """Fit the BIP; choose the noise multiplier on held-out *training* demonstrations."""
        self.p, self.q = bset.n_observed, bset.n_dofs - bset.n_observed
        trajs = bset.trajectories
        n_val = min(self.n_validation, len(trajs) // 4)
        scores: dict[float, float] = {}
        if len(self.multipliers) > 1 and n_val >= 2:
            self.state = self._fit_bip(trajs[:-n_val], self.p)
            for mult in self.multipliers:
                self.multiplier = mult
                rmses = []
                for traj in trajs[-n_val:]:
                    truth = np.linspace(0.0, 1.0, len(traj))
                    stops = _stops(len(traj))
                    res = self.run(traj, truth, stops)
                    rmses += [float(np.sqrt(np.mean((m - traj[n:, self.p:]) ** 2)))
                              for m, n in zip(res.means, stops, strict=True)]
                scores[mult] = float(np.mean(rmses))
            best = min(scores, key=scores.__getitem__)
        else:
            best = self.multipliers[-1] if len(self.multipliers) == 1 else 16.0
        self.multiplier = best
        self.state = self._fit_bip(trajs, self.p)
        self.noise = self.state.noise
        self.notes = {"noise": self.state.noise, "multiplier": best,
                      "validation_rmse": {str(k): v for k, v in scores.items()},
                      "n_validation": n_val if scores else 0}

    def run(self, traj: np.ndarray, truth: np.ndarray, stops: Sequence[int]) -> DemoRun:
        """One ``localize`` call per reading; predict from the state's weight mean / cov."""
        st = self.state
        p, n_dofs = self.p, traj.shape[1]
        if self.known:
            ekf = self.ekf_class(st.basis, [0.0, 0.0], [0.0, 0.0], 0.0, st.mean, st.cov)
        else:
            vel = st.velocities
            ekf = self.ekf_class(st.basis, [0.0, float(vel.mean())], [1e-4, float(vel.var())],
                                 1e-8, st.mean, st.cov)
        noise = np.diag([st.noise * self.multiplier] * p
                        + [UNOBSERVED_VAR_INTPRIM] * (n_dofs - p))
        active = np.arange(p)
        reading = np.zeros((1, n_dofs))
        out = DemoRun()
        clock = time.perf_counter_ns
        known = self.known
        for i in range(stops[-1]):
            t0 = clock()
            reading[0, :p] = traj[i, :p]
            if known:
                ekf.state_mean[0] = truth[i]
                ekf.state_mean[1] = 0.0
            ekf.localize(reading, noise, active)
            out.step_ns.append(clock() - t0)
            if i + 1 in stops:
                at = truth[i + 1:]
                size = ekf.system_size
                weights = ekf.state_mean[size:]
                mean = st.bip.basis_inverse_transform(at, weights).T[:, p:]
                phi = st.basis.basis_models[0].get_basis_functions(at).T       # (n, N)
                var = _block_variances(phi, ekf.state_cov[size:, size:],
                                       range(p, n_dofs), N_BASIS)
                out.means.append(mean)
                out.variances.append(var)
                out.phases.append(float("nan") if known else float(ekf.state_mean[0]))
        return out


def _promp_rows(lengths: Sequence[int], n_dims: int, budget: float) -> int | None:
    """Largest rows per demonstration for ``imitate`` within ``budget`` bytes (None: all).

    ``ProMP.imitate`` keeps one dense ``(n_dims n_steps)^2`` matrix per demonstration.
    """
    def need(cap: float) -> float:
        return float(sum(min(n, cap) ** 2 for n in lengths)) * n_dims**2 * 8.0

    if need(max(lengths)) <= budget:
        return None
    lo, hi = 2, max(lengths)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if need(mid) <= budget else (lo, mid - 1)
    return lo


class PrompKnown(Method):
    """movement_primitives ProMP, phase known, one ``condition_position`` per reading.

    Parameters
    ----------
    promp_class : type
        ``movement_primitives.promp.ProMP``.
    memory : float
        Bytes allowed for ``imitate``'s dense matrices; longer sets are thinned to evenly
        spaced rows (with their true phases) for the fit.
    """

    key, label, library = "promp-known", "ProMP known", "movement_primitives"

    def __init__(self, promp_class: type, memory: float = PROMP_IMITATE_BYTES) -> None:
        super().__init__()
        self.promp_class = promp_class
        self.memory = memory

    def fit(self, bset: BenchSet) -> None:
        """``imitate`` on the training demonstrations (time normalised to [0, 1])."""
        self.p, self.d = bset.n_observed, bset.n_dofs
        trajs = bset.trajectories
        cap = _promp_rows([len(t) for t in trajs], self.d, self.memory)
        ts, ys = [], []
        for traj in trajs:
            n = len(traj)
            rows = (np.arange(n) if cap is None or n <= cap
                    else np.unique(np.round(np.linspace(0, n - 1, cap)).astype(int)))
            ts.append(rows / (n - 1.0))        # fresh arrays: imitate normalises them in place
            ys.append(np.ascontiguousarray(traj[rows]))
        promp = self.promp_class(n_dims=self.d, n_weights_per_dim=N_BASIS)
        promp.imitate(ts, ys)
        self.promp = promp
        # Observation noise: mean squared residual of ProMP's own basis fit, observed DOFs.
        sq, count = 0.0, 0
        for traj in trajs:
            t = np.linspace(0.0, 1.0, len(traj))
            w = promp.weights(t.copy(), traj)
            resid = traj[:, :self.p] - promp.trajectory_from_weights(t.copy(), w)[:, :self.p]
            sq += float(np.sum(resid * resid))
            count += resid.size
        self.noise = sq / count
        self.notes = {"noise": self.noise, "imitate_rows": cap,
                      "imitate_noise_variance": float(getattr(promp, "variance", math.nan))}

    def run(self, traj: np.ndarray, truth: np.ndarray, stops: Sequence[int]) -> DemoRun:
        """Condition reading by reading; predict from the controlled DOFs' marginal ProMP."""
        p, d, nb = self.p, self.d, N_BASIS
        cov_y = np.diag([self.noise] * p + [UNOBSERVED_VAR_PROMP] * (d - p))
        current = self.promp
        y = np.empty(d)
        out = DemoRun()
        clock = time.perf_counter_ns
        for i in range(stops[-1]):
            t0 = clock()
            # zero innovation on the controlled DOFs: their predicted mean at this phase
            psi = current._rbfs_1d_point(truth[i])
            y[:p] = traj[i, :p]
            y[p:] = current.weight_mean.reshape(d, nb)[p:] @ psi
            current = current.condition_position(y, cov_y, t=truth[i])
            out.step_ns.append(clock() - t0)
            if i + 1 in stops:
                marginal = self.promp_class(n_dims=d - p, n_weights_per_dim=nb)
                marginal.from_weight_distribution(current.weight_mean[p * nb:],
                                                  current.weight_cov[p * nb:, p * nb:])
                at = truth[i + 1:]     # ends at 1, so its in-place normalisation is a no-op
                out.means.append(marginal.mean_trajectory(at.copy()))
                out.variances.append(marginal.var_trajectory(at.copy()))
                out.phases.append(float("nan"))
        return out


class DenseKnown(Method):
    """Plain numpy: ridge weights, sample covariance, one dense Kalman update per reading."""

    key, label, library = "dense-known", "dense known", "numpy"

    def fit(self, bset: BenchSet) -> None:
        """Ridge least squares per demonstration; sample covariance + trace-scaled ridge."""
        self.p, self.d = bset.n_observed, bset.n_dofs
        nb = N_BASIS
        weights, sq, count = [], 0.0, 0
        for traj in bset.trajectories:
            phi = _gaussian_basis(np.linspace(0.0, 1.0, len(traj)))
            gram = phi.T @ phi
            gram += 1e-6 * np.trace(gram) / nb * np.eye(nb)
            w = np.linalg.solve(gram, phi.T @ traj)                    # (N, D)
            resid = traj[:, :self.p] - phi @ w[:, :self.p]
            sq += float(np.sum(resid * resid))
            count += resid.size
            weights.append(w.T.ravel())                                # DOF-major
        w_all = np.array(weights)
        self.mean = w_all.mean(axis=0)
        cov = np.cov(w_all, rowvar=False)
        self.cov = cov + 1e-6 * np.trace(cov) / cov.shape[0] * np.eye(cov.shape[0])
        self.noise = sq / count
        rows = np.repeat(np.arange(self.p), nb)
        self._h_index = (rows, np.arange(self.p * nb))

    def run(self, traj: np.ndarray, truth: np.ndarray, stops: Sequence[int]) -> DemoRun:
        """``K = Sigma H^T (H Sigma H^T + alpha I)^-1`` by ``solve``, one reading at a time."""
        p, d, nb = self.p, self.d, N_BASIS
        mu, cov = self.mean.copy(), self.cov.copy()
        h = np.zeros((p, d * nb))
        noise_eye = self.noise * np.eye(p)
        centres = np.linspace(0.0, 1.0, nb)
        width2 = 2.0 / (nb - 1) ** 2
        out = DemoRun()
        clock = time.perf_counter_ns
        for i in range(stops[-1]):
            t0 = clock()
            phi = np.exp(-((truth[i] - centres) ** 2) / width2)
            phi /= phi.sum()                                           # as in fit
            h[self._h_index] = np.tile(phi, p)
            hs = h @ cov                                               # (P, M)
            gain = np.linalg.solve(hs @ h.T + noise_eye, hs).T         # (M, P)
            mu += gain @ (traj[i, :p] - h @ mu)
            cov -= gain @ hs
            out.step_ns.append(clock() - t0)
            if i + 1 in stops:
                phi_at = _gaussian_basis(truth[i + 1:])
                out.means.append(phi_at @ mu.reshape(d, nb)[p:].T)
                out.variances.append(_block_variances(phi_at, cov, range(p, d), nb))
                out.phases.append(float("nan"))
        return out


# ------------------------------------------------------------------------ scoring
def _score(traj: np.ndarray, stops: Sequence[int], res: DemoRun, noise: float | np.ndarray, p: int,
           truth: np.ndarray) -> dict[str, list[float]]:
    """RMSE, coverage and phase error of one demonstration at each stop."""
    rmse, cover, phase_err = [], [], []
    for k, n in enumerate(stops):
        target = traj[n:, p:]
        err = res.means[k] - target
        rmse.append(float(np.sqrt(np.mean(err * err))))
        band_noise = res.noises[k] if res.noises else noise
        sd = np.sqrt(np.clip(res.variances[k], 0.0, None) + band_noise)
        cover.append(float(np.mean(np.abs(err) <= Z95 * sd)))
        phase_err.append(abs(res.phases[k] - truth[n - 1]))
    return {"rmse": rmse, "coverage": cover, "phase_error": phase_err}


def _summarise(per_demo: list[dict[str, list[float]]], step_ns: list[int],
               halted: list[str]) -> dict[str, Any]:
    """Aggregate one method's per-demonstration scores."""
    rmse = np.array([d["rmse"] for d in per_demo])
    cover = np.array([d["coverage"] for d in per_demo])
    perr = np.array([d["phase_error"] for d in per_demo])
    return {
        "rmse_median": [float(v) for v in np.median(rmse, axis=0)],
        "rmse_mean": [float(v) for v in rmse.mean(axis=0)],
        "phase_error_mean": [float(v) if np.isfinite(v) else None
                             for v in perr.mean(axis=0)],
        "coverage": [float(v) for v in cover.mean(axis=0)],
        "us_per_reading": float(np.median(step_ns)) / 1e3,
        "n_readings": len(step_ns),
        "per_demo": per_demo,
        "halted": halted,
    }


# ---------------------------------------------------------------------------- run
#: ``InteractionPrimitives`` parameters the mixip rows set themselves
ROW_PARAMS = ("observed", "n_basis", "phase", "calibration", "random_state")


def check_mixip_params(params: dict[str, Any] | None) -> dict[str, Any]:
    """``params`` as a dict of ``InteractionPrimitives`` parameters the rows leave free.

    Raises
    ------
    ValueError
        Naming a parameter ``InteractionPrimitives`` does not take, or one of
        :data:`ROW_PARAMS` (the script's own options set those).
    """
    params = dict(params or {})
    known = set(inspect.signature(mixip.InteractionPrimitives).parameters)
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f"mixip parameters {unknown} are not InteractionPrimitives "
                         f"parameters; choose from {sorted(known - set(ROW_PARAMS))}")
    fixed = sorted(set(params) & set(ROW_PARAMS))
    if fixed:
        raise ValueError(f"mixip parameters {fixed} are set by the rows themselves "
                         f"(--mixip-phase, --calibration; n_basis is {N_BASIS})")
    return params


def _build_methods(modules: dict[str, Any], mixip_phase: Sequence[str],
                   intprim_noise: Sequence[float], quick: bool,
                   calibration: str | None = None,
                   mixip_params: dict[str, Any] | None = None) -> list[Method]:
    methods: list[Method] = [MixipKnown(calibration, mixip_params)]
    methods += [MixipEstimated(name, calibration, mixip_params) for name in mixip_phase]
    if "intprim" in modules:
        n_val = 2 if quick else 5
        methods.append(IntprimMethod(modules["intprim"], True, intprim_noise, n_val))
        methods.append(IntprimMethod(modules["intprim"], False, intprim_noise, n_val))
    if "movement_primitives" in modules:
        methods.append(PrompKnown(modules["movement_primitives"]))
    methods.append(DenseKnown())
    return methods


def _run_set(splits: Sequence[BenchSet], methods: list[Method], say: Callable[[str], None]
             ) -> dict[str, Any]:
    """Fit every method on each split of one set and stream its held-out demonstrations.

    Each split's held-out demonstrations are streamed interleaved (the order of the
    methods rotates from one demonstration to the next); the scores of all splits are
    pooled, so a set split ``n`` times reports each method over every held-out
    demonstration of every split.
    """
    fit_s: dict[str, list[float]] = {m.key: [] for m in methods}
    scores: dict[str, list[dict[str, list[float]]]] = {m.key: [] for m in methods}
    steps: dict[str, list[int]] = {m.key: [] for m in methods}
    halted: dict[str, list[str]] = {m.key: [] for m in methods}
    noises: dict[str, list[Any]] = {m.key: [] for m in methods}
    notes: dict[str, list[dict[str, Any]]] = {m.key: [] for m in methods}
    first = splits[0]
    tag = first.name
    n_done = 0
    for bset in splits:
        if bset.n_rotations > 1:
            tag = f"{bset.name} split {bset.rotation + 1}/{bset.n_rotations}"
        for method in methods:
            t0 = time.perf_counter()
            method.fit(bset)
            fit_s[method.key].append(time.perf_counter() - t0)
            noises[method.key].append(np.asarray(method.noise).tolist())
            notes[method.key].append(dict(method.notes))
            say(f"[{tag}] fitted {method.label} in {fit_s[method.key][-1]:.2f} s")
        t_set = time.perf_counter()
        for j, traj in enumerate(bset.test):
            truth = np.linspace(0.0, 1.0, len(traj))
            stops = _stops(len(traj))
            shift = (n_done + j) % len(methods)
            for method in methods[shift:] + methods[:shift]:   # rotate the order per demo
                res = method.run(traj, truth, stops)
                scores[method.key].append(_score(traj, stops, res, method.noise,
                                                 bset.n_observed, truth))
                steps[method.key] += res.step_ns
                if res.halted:
                    where = (f"split {bset.rotation + 1} demo {j}" if bset.n_rotations > 1
                             else f"demo {j}")
                    halted[method.key].append(f"{where}: {res.halted}")
                    say(f"[{tag}] {method.label} halted on demo {j}: {res.halted}")
            say(f"[{tag}] demo {j + 1}/{len(bset.test)} ({len(traj)} rows) done, "
                f"{time.perf_counter() - t_set:.1f} s")
        n_done += len(bset.test)
    rows = {}
    one = len(splits) == 1
    for m in methods:
        rows[m.key] = {"label": m.label, "library": m.library,
                       "estimates_phase": m.estimates_phase,
                       "fit_s": float(np.mean(fit_s[m.key])),
                       "noise": noises[m.key][0] if one else noises[m.key],
                       "notes": notes[m.key][0] if one else notes[m.key],
                       **_summarise(scores[m.key], steps[m.key], halted[m.key])}
    ref = rows[REFERENCE]
    for row in rows.values():
        row["rmse_ratio"] = [a / b for a, b in zip(row["rmse_median"], ref["rmse_median"],
                                                   strict=True)]
        row["time_ratio"] = row["us_per_reading"] / ref["us_per_reading"]
    return {"name": first.name, "description": first.description,
            "n_train": len(first.train), "n_test": sum(len(b.test) for b in splits),
            "n_splits": len(splits),
            "test_lengths": [len(t) for b in splits for t in b.test], "rows": rows}


def _checks(result: dict[str, Any], mixip_phase: Sequence[str]) -> dict[str, Any]:
    """The summary's yes/no questions for one set."""
    rows = result["rows"]
    known = rows[REFERENCE]["rmse_median"]
    peers = [rows[k]["rmse_median"] for k in ("intprim-known", "promp-known") if k in rows]
    out: dict[str, Any] = {
        "known_le_peers": ([bool(known[i] <= min(p[i] for p in peers)) for i in range(3)]
                           if peers else None),
        "estimated": {}}
    ekf = rows.get("intprim-ekf", {}).get("rmse_median")
    for name in mixip_phase:
        est = rows[f"mixip-{name}"]["rmse_median"]
        out["estimated"][name] = {
            "le_1.15_known": [bool(est[i] <= 1.15 * known[i]) for i in (1, 2)],
            "le_intprim_ekf": None if ekf is None else [bool(est[i] <= ekf[i]) for i in (1, 2)],
        }
    return out


def run(sets: Sequence[str] | None = None, n_test: int = 20, quick: bool = False, *,
        data_dir: Path | str | None = None, mixip_phase: Sequence[str] = ("bip", "particle"),
        intprim_noise: Sequence[float] = (1.0, 4.0, 16.0),
        intprim_path: Path | str | None = None, blas_threads: int | None = 1,
        calibration: str | None = None, rotate: bool = True, family_seed: int = 0,
        mixip_params: dict[str, Any] | None = None,
        progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the benchmark and return every number.

    Parameters
    ----------
    sets : sequence of str, optional
        Data sets (default: every family member and ``ur5-reach``; with ``quick`` the
        first two of ``sets``, or ``narrow-speed`` and ``ur5-reach``).
    n_test : int
        Largest number of held-out demonstrations per set (3 with ``quick``).
    quick : bool
        Smoke run: 3 held-out demonstrations, 2 sets, 2 validation demonstrations for
        intprim's noise choice.
    data_dir : Path or str, optional
        Folder holding the recorded sets' folders.
    mixip_phase : sequence of str
        mixip phase estimators to run (registered names).
    intprim_noise : sequence of float
        Candidate multipliers of intprim's fitted observation noise.
    intprim_path : Path or str, optional
        Folder holding the ``intprim`` package.
    blas_threads : int or None
        BLAS threads for the whole run (``None``: leave alone). One thread suits the small
        products of a per-reading update, on every library alike.
    calibration : {None, "cv"}
        The mixip rows' ``calibration`` (their band; the mean is the same).
    rotate : bool
        Hold out every block of a recorded set in turn (:func:`load_sets`; default), or
        only its last block. ``quick`` holds out one block.
    family_seed : int
        Seed of the family's generator (:func:`load_sets`; default 0). mixip's defaults
        were measured on seed 0; other seeds draw data they were not measured on.
    mixip_params : dict, optional
        Further keyword parameters of every mixip row's ``InteractionPrimitives`` (e.g.
        ``{"mixture": "gmm", "mixture_params": {"n_components": 2}}``), to measure a
        setting against the defaults and the peers in the same run; checked by
        :func:`check_mixip_params` (``ValueError``) before anything runs.
    progress : callable, optional
        Receives progress lines (default: stderr).

    Returns
    -------
    dict
        ``sets`` (per set: ``rows`` keyed by method, each with ``rmse_median``,
        ``phase_error_mean``, ``coverage`` per fraction, ``us_per_reading``,
        ``rmse_ratio``, ``time_ratio``, per-demonstration scores), ``checks`` per set,
        ``skipped`` peers and sets with their reasons, ``settings`` and ``elapsed_s``.
    """
    say = progress or (lambda msg: print(msg, file=sys.stderr, flush=True))
    t_start = time.perf_counter()
    mixip_params = check_mixip_params(mixip_params)
    if quick:
        n_test = min(n_test, 3)
        sets = list(sets)[:2] if sets is not None else list(QUICK_SETS)
    names = list(sets) if sets is not None else all_set_names()
    modules, peer_reasons = available_peers(None if intprim_path is None
                                            else Path(intprim_path))
    for peer, reason in peer_reasons.items():
        say(f"skipping peer {peer}: {reason}")
    limiter: Any = contextlib.nullcontext()
    if blas_threads is not None:
        from threadpoolctl import threadpool_limits

        limiter = threadpool_limits(limits=blas_threads)
    results, checks = [], {}
    with limiter:
        bsets, set_reasons = load_sets(names, n_test, None if data_dir is None
                                       else Path(data_dir), say, rotate=rotate and not quick,
                                       family_seed=family_seed)
        grouped: dict[str, list[BenchSet]] = {}
        for bset in bsets:
            grouped.setdefault(bset.name, []).append(bset)
        for name, splits in grouped.items():
            methods = _build_methods(modules, mixip_phase, intprim_noise, quick, calibration,
                                     mixip_params)
            say(f"[{name}] {len(splits)} split(s) of {len(splits[0].train)} training, "
                f"{sum(len(b.test) for b in splits)} held-out in all, "
                f"methods: {', '.join(m.label for m in methods)}")
            result = _run_set(splits, methods, say)
            results.append(result)
            checks[name] = _checks(result, mixip_phase)
    versions = {"python": platform.python_version(), "numpy": np.__version__,
                "mixip": getattr(mixip, "__version__", "?")}
    with contextlib.suppress(Exception):
        versions["movement_primitives"] = importlib.metadata.version("movement_primitives")
    return {"fractions": list(FRACTIONS), "sets": results, "checks": checks,
            "skipped": {"peers": peer_reasons, "sets": set_reasons},
            "settings": {"n_test": n_test, "quick": quick, "mixip_phase": list(mixip_phase),
                         "intprim_noise": list(intprim_noise), "blas_threads": blas_threads,
                         "calibration": calibration, "rotate": rotate and not quick,
                         "family_seed": family_seed, "mixip_params": mixip_params,
                         "n_basis": N_BASIS, "machine": platform.machine(),
                         "versions": versions},
            "elapsed_s": time.perf_counter() - t_start}


# ------------------------------------------------------------------------- report
def _fmt(value: float | None, spec: str, width: int) -> str:
    if value is None or not np.isfinite(value):
        return f"{'-':>{width}}"
    return f"{value:{width}{spec}}"


def _yes(flags: Sequence[bool] | None) -> str:
    return "n/a" if flags is None else "/".join("yes" if f else "no" for f in flags)


def _split_notes(row: dict[str, Any]) -> list[dict[str, Any]]:
    """A row's notes per split (one dict for a set split once, a list otherwise)."""
    return row["notes"] if isinstance(row["notes"], list) else [row["notes"]]


def format_report(result: dict[str, Any]) -> str:
    """The tables and the summary as text.

    Parameters
    ----------
    result : dict
        The output of :func:`run`.

    Returns
    -------
    str
    """
    lines = []
    for peer, reason in result["skipped"]["peers"].items():
        lines.append(f"skipped peer {peer}: {reason}")
    for name, reason in result["skipped"]["sets"].items():
        lines.append(f"skipped data set {name}: {reason}")
    head = (f"{'method':<16} {'RMSE 30%':>8} {'50%':>7} {'80%':>7} | {'|dphase| 30':>11} "
            f"{'50':>5} {'80':>5} | {'cover 30':>8} {'50':>5} {'80':>5} | {'us/read':>8} | "
            f"{'RMSE/mixip 30':>13} {'50':>5} {'80':>5} | {'time/mixip':>10}")
    for res in result["sets"]:
        splits = res.get("n_splits", 1)
        split_text = f"{splits} splits of " if splits > 1 else ""
        lines += ["", f"== {res['name']}: {res['description']} ({split_text}"
                      f"{res['n_train']} training, {res['n_test']} held-out in all, lengths "
                      f"{min(res['test_lengths'])}-{max(res['test_lengths'])})", head,
                  "-" * len(head)]
        for row in res["rows"].values():
            r, pe, cv, rr = (row["rmse_median"], row["phase_error_mean"], row["coverage"],
                             row["rmse_ratio"])
            lines.append(
                f"{row['label']:<16} {_fmt(r[0], '.4f', 8)} {_fmt(r[1], '.4f', 7)} "
                f"{_fmt(r[2], '.4f', 7)} | {_fmt(pe[0], '.3f', 11)} {_fmt(pe[1], '.3f', 5)} "
                f"{_fmt(pe[2], '.3f', 5)} | {_fmt(100 * cv[0], '.0f', 7)}% "
                f"{_fmt(100 * cv[1], '.0f', 4)}% {_fmt(100 * cv[2], '.0f', 4)}% | "
                f"{_fmt(row['us_per_reading'], '.0f', 8)} | {_fmt(rr[0], '.2f', 13)} "
                f"{_fmt(rr[1], '.2f', 5)} {_fmt(rr[2], '.2f', 5)} | "
                f"{_fmt(row['time_ratio'], '.2f', 10)}")
            if row["halted"]:
                lines.append(f"{'':<16} halted on {len(row['halted'])} demo(s): "
                             f"{row['halted'][0]}")
        notes = ["{}: noise x{}".format(row["label"], "/".join(
                     f"{n['multiplier']:g}" for n in _split_notes(row)))
                 for row in res["rows"].values() if "multiplier" in _split_notes(row)[0]]
        promp = res["rows"].get("promp-known")
        if promp is not None:
            rows_used = max((n.get("imitate_rows") for n in _split_notes(promp)),
                            key=lambda v: -1 if v is None else v)
            notes.append("ProMP imitate on " + ("all rows" if rows_used is None
                                                 else f"<= {rows_used} rows per demo"))
        if notes:
            lines.append("  (" + "; ".join(notes) + ")")
    lines += ["", "Summary (median RMSE of the remaining controlled trajectory)",
              "  A: mixip known <= min(intprim known, ProMP known) at 30/50/80 %",
              "  B: mixip <estimator> <= 1.15 x mixip known at 50/80 %",
              "  C: mixip <estimator> <= intprim EKF at 50/80 %"]
    estimators = result["settings"]["mixip_phase"]
    head = f"  {'set':<16} {'A':<12}" + "".join(
        f" {'B ' + e:<14} {'C ' + e:<14}" for e in estimators)
    lines += [head, "  " + "-" * (len(head) - 2)]
    for name, chk in result["checks"].items():
        line = f"  {name:<16} {_yes(chk['known_le_peers']):<12}"
        for e in estimators:
            est = chk["estimated"][e]
            line += f" {_yes(est['le_1.15_known']):<14} {_yes(est['le_intprim_ekf']):<14}"
        lines.append(line)
    lines.append(f"\nelapsed {result['elapsed_s']:.0f} s")
    return "\n".join(lines)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _json_object(text: str) -> dict[str, Any]:
    """``--mixip-params``: a JSON object of parameters :func:`check_mixip_params` admits."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not JSON ({exc.msg}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"a JSON object of parameters is expected, got "
                                         f"{text!r}")
    try:
        return check_mixip_params(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA,
                        help="folder holding "
                        f"{', '.join(r[0] for r in RECORDED.values())} "
                        f"(default: {DEFAULT_DATA})")
    parser.add_argument("--sets", default=None,
                        help=f"comma list of data sets (default: all: {','.join(all_set_names())})")
    parser.add_argument("--n-test", type=int, default=20,
                        help="largest number of held-out demonstrations per set (default 20)")
    parser.add_argument("--quick", action="store_true",
                        help="3 held-out demonstrations and only 2 sets")
    parser.add_argument("--mixip-phase", default="bip,particle",
                        help="comma list of mixip phase estimators (default bip,particle)")
    parser.add_argument("--intprim-noise", default="1,4,16",
                        help="multipliers of intprim's fitted noise, chosen on held-out "
                             "training demonstrations (default 1,4,16)")
    parser.add_argument("--intprim-path", type=Path, default=DEFAULT_INTPRIM,
                        help=f"folder holding the intprim package (default {DEFAULT_INTPRIM})")
    parser.add_argument("--blas-threads", type=int, default=1,
                        help="BLAS threads during the run (0: leave alone; default 1)")
    parser.add_argument("--calibration", choices=("none", "cv"), default="none",
                        help="calibration of the mixip rows' band (default none)")
    parser.add_argument("--one-split", action="store_true",
                        help="recorded sets: hold out only their last block of demonstrations "
                             "(default: every block in turn)")
    parser.add_argument("--family-seed", type=int, default=0,
                        help="seed of the benchmark family's generator (default 0, the "
                             "seed mixip's defaults were measured on)")
    parser.add_argument("--mixip-params", type=_json_object, default=None,
                        help="JSON object of further InteractionPrimitives parameters for "
                             "every mixip row, e.g. '{\"mixture\": \"gmm\"}'")
    parser.add_argument("--json", type=Path, default=None, help="write every number here")
    args = parser.parse_args(argv)

    def split(text: str | None) -> list[str] | None:
        return None if text is None else [s.strip() for s in text.split(",") if s.strip()]

    result = run(split(args.sets), args.n_test, args.quick, data_dir=args.data,
                 mixip_phase=split(args.mixip_phase) or [],
                 intprim_noise=[float(v) for v in split(args.intprim_noise) or ["16"]],
                 intprim_path=args.intprim_path,
                 blas_threads=args.blas_threads if args.blas_threads > 0 else None,
                 calibration=None if args.calibration == "none" else args.calibration,
                 rotate=not args.one_split, family_seed=args.family_seed,
                 mixip_params=args.mixip_params)
    print(format_report(result))
    if args.json is not None:
        args.json.write_text(json.dumps(_jsonable(result), indent=1))
        print(f"numbers written to {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
