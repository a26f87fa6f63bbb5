"""Compatibility with the thesis's Python API (chapter 4) over the mixip API.

Code written against the thesis's §4.4 runs unchanged on top of
:class:`~mixip.InteractionPrimitives` and its :class:`~mixip.Session`. Mapping, thesis name
-> mixip:

- ``InteractionPrimitivesFactory.get_instance(dof_agents, environment_type, n_gaussians,
  n_clusters, noise, disable_log, disable_plot, basis_type, method)`` (§4.4.1) ->
  :class:`ThesisInteractionPrimitives` wrapping ``InteractionPrimitives(observed="agent0",
  basis=..., n_basis=n_gaussians, observation_noise=noise, strategy="one-to-all")`` with
  agents ``Agent("agent0", dof_agents[0])`` (observed), ``Agent("agent1", ...)``, ...
  ``basis_type``: ``"Gaussian"`` -> ``"gaussian"``, ``"Von-Mises"`` -> ``"vonmises"``.
  ``environment_type="single"``: two agents; ``"multi"`` with ``method="all"``: one-to-all
  over every agent (eq. 3.51); ``"multi"`` with ``method="oto"`` (or the thesis's other
  spelling ``"ono"``): ``strategy="one-to-one"``, the chain ``agent0 -> agent1 -> ...`` in
  column order, as the thesis requires the files to be laid out. ``disable_log`` and
  ``disable_plot`` are accepted and have no effect (mixip neither logs nor plots here).
  ``n_clusters`` (``-1``: unknown) is kept as ``n_clusters``; the mixture is chosen by
  :meth:`~ThesisInteractionPrimitives.calculate_mixture_parameters`.
- ``ip.fit(data_dir, file_prefix, start_index, num_demo)`` (§4.4.2) ->
  ``mixip.load_demonstrations(data_dir, agents, prefix=file_prefix,
  start_index=start_index, count=num_demo)`` then ``InteractionPrimitives.fit`` with one
  Gaussian (so predictions work at once); ``ip.weights`` -> ``model.weights_``. With
  ``method="oto"``, ``start_index_df``/``end_index_df`` name the columns of one interacting
  pair (``0`` and ``11`` for the first two 6-DOF agents); the span is checked against the
  chain and recorded in ``ip.pairs``; every call fits the whole chain.
- ``ip.calculate_mixture_parameters(k, "gmm" | "ppca")`` (§4.4.3) -> refit with
  ``mixture="gaussian"`` for ``k == 1`` and the registered ``"gmm"`` / ``"mppca"``
  estimator with ``n_components=k`` otherwise.
- ``InteractionPrimitivesClustering(ip.weights.T).learn_k_by_g_means(sig)`` (§4.4.3) ->
  ``mixip.plugins.gmeans.gmeans(weights, significance=1 - sig)`` (``sig`` is a
  confidence level).
- ``ip.assign_cluster(rows, phase)``, ``ip.predict_till_phase(rows, phase, n)``,
  ``ip.predict_at_phase(phase, reading)`` (§4.4.4) -> :meth:`Session.assign_cluster`,
  :meth:`Session.predict_till_phase`, :meth:`Session.predict_at_phase`. ``phase`` is the
  phase of the *last* row; the rows get phases evenly spaced from 0 to it. ``phase=-1``
  estimates the phase, as in the thesis with the particle filter
  (``get_instance(..., phase_estimator=...)`` chooses another registered estimator): those
  calls run on ``ip.estimating_session``, a session of the same fitted model with that
  estimator (:meth:`~mixip.InteractionPrimitives.with_phase`), the others on
  ``ip.session``; each keeps its own stream of readings.
- ``ip.learn_weights_for_tool(dir, prefix, indices, start_index, n)`` and
  ``ip.test_anomaly(position, mu, cov, threshold, phase)`` (§4.4.5) -> the registered
  ``"anomaly"`` safety monitor (:class:`mixip.plugins.safety.AnomalyMonitor`);
  ``threshold`` is its chi-square probability level (e.g. 0.999), not a density.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .agents import Agent
from .errors import NotFittedError
from .loading import load_demonstrations, read_demonstration_file
from .model import InteractionPrimitives
from .registry import default_registries

__all__ = ["InteractionPrimitivesFactory", "ThesisInteractionPrimitives",
           "InteractionPrimitivesClustering"]

_BASES = {"Gaussian": "gaussian", "Von-Mises": "vonmises"}
_MIXTURES = {"gmm": "gmm", "ppca": "mppca"}
_STRATEGIES = {"all": "one-to-all", "oto": "one-to-one", "ono": "one-to-one"}


class InteractionPrimitivesFactory:
    """The thesis's factory (§4.4.1)."""

    @staticmethod
    def get_instance(dof_agents: Sequence[int], environment_type: str, n_gaussians: int,
                     n_clusters: int, noise: float | None, disable_log: bool = False,
                     disable_plot: bool = False, basis_type: str = "Gaussian",
                     method: str | None = None, *,
                     phase_estimator: str = "particle") -> ThesisInteractionPrimitives:
        """Return the interaction-primitives object for a two- or multi-agent setting.

        Parameters
        ----------
        dof_agents : sequence of int, shape (n_agents,)
            DOFs of the observed agent first, then of each controlled agent.
        environment_type : {"single", "multi"}
            Two agents, or more.
        n_gaussians : int
            Number of basis functions per DOF.
        n_clusters : int
            Number of mixture components if known, else ``-1``.
        noise : float or None
            Observation noise variance (eq. 3.22); ``None`` estimates it.
        disable_log, disable_plot : bool
            Accepted for compatibility; no effect.
        basis_type : {"Gaussian", "Von-Mises"}
        method : {"all", "oto", "ono"}, optional
            Multi-agent algorithm, only with ``"multi"``: one-to-all, or one-to-one chains
            (``"ono"`` is the thesis's other spelling of ``"oto"``).
        phase_estimator : str
            Registered phase estimator used when a phase of ``-1`` is given (default
            ``"particle"``, the thesis's).
        """
        if environment_type not in ("single", "multi"):
            raise ValueError(f"environment_type must be 'single' or 'multi', got "
                             f"{environment_type!r}")
        dofs = list(dof_agents)
        if environment_type == "single":
            if method is not None:
                raise ValueError(f"method is only used with environment_type='multi', got "
                                 f"method={method!r}")
            if len(dofs) != 2:
                raise ValueError(f"environment_type='single' needs the DOFs of 2 agents, got "
                                 f"{len(dofs)}: {dofs}")
        else:
            if method not in _STRATEGIES:
                raise ValueError(f"environment_type='multi' needs method='all' or 'oto', "
                                 f"got {method!r}")
            if len(dofs) < 2:
                raise ValueError(f"environment_type='multi' needs the DOFs of at least 2 "
                                 f"agents, got {len(dofs)}: {dofs}")
        if basis_type not in _BASES:
            raise ValueError(f"basis_type must be 'Gaussian' or 'Von-Mises', got "
                             f"{basis_type!r}")
        agents = [Agent(f"agent{i}", d) for i, d in enumerate(dofs)]
        return ThesisInteractionPrimitives(agents, n_gaussians, n_clusters, noise,
                                           _BASES[basis_type], phase_estimator,
                                           disable_log=disable_log, disable_plot=disable_plot,
                                           strategy=_STRATEGIES[method or "all"])


class ThesisInteractionPrimitives:
    """The thesis's ``InteractionPrimitives`` / ``InteractionPrimitivesMulti`` object.

    Build it with :meth:`InteractionPrimitivesFactory.get_instance`.

    Attributes
    ----------
    agents : list of Agent
        ``agent0`` (observed), ``agent1``, ...
    model : InteractionPrimitives
        The underlying model (after :meth:`fit`).
    session : Session
        The online session used by the prediction methods when the phase is given.
    estimating_session : Session
        The session used when ``phase=-1`` (the phase estimator's), started at the first
        such call.
    weights : ndarray, shape (n_demos, n_weights)
        Weights of the demonstrations (after :meth:`fit`).
    pairs : list of (int, int)
        The interacting pairs named through ``start_index_df``/``end_index_df`` (one-to-one).
    """

    def __init__(self, agents: list[Agent], n_gaussians: int, n_clusters: int,
                 noise: float | None, basis: str, phase_estimator: str, *,
                 disable_log: bool, disable_plot: bool, strategy: str = "one-to-all") -> None:
        self.agents = agents
        self.strategy = strategy
        self.pairs: list[tuple[int, int]] = []
        self.n_gaussians = n_gaussians
        self.n_clusters = n_clusters
        self.noise = noise
        self.basis = basis
        self.phase_estimator = phase_estimator
        self.disable_log = disable_log
        self.disable_plot = disable_plot
        self._tool_monitor: Any = None

    # ------------------------------------------------------------------ fitting
    def _model(self, mixture: str, mixture_params: dict | None) -> InteractionPrimitives:
        return InteractionPrimitives(observed="agent0", basis=self.basis,
                                     n_basis=self.n_gaussians, mixture=mixture,
                                     mixture_params=mixture_params, phase="known",
                                     observation_noise=self.noise, strategy=self.strategy,
                                     random_state=0)

    def fit(self, data_dir: str | Path, file_prefix: str, start_index: int, num_demo: int,
            start_index_df: int | None = None,
            end_index_df: int | None = None) -> ThesisInteractionPrimitives:
        """Learn the weights of ``{file_prefix}{i}.txt`` in ``data_dir`` (§4.4.2).

        ``start_index_df`` / ``end_index_df`` (both or neither, inclusive column indices)
        name an interacting pair of the one-to-one chain; see the module docstring.
        """
        if (start_index_df is None) != (end_index_df is None):
            raise ValueError("give both start_index_df and end_index_df (the first and last "
                             "column of an interacting pair), or neither")
        if start_index_df is not None:
            self._record_pair(int(start_index_df), int(end_index_df))
        self.demos = load_demonstrations(data_dir, self.agents, prefix=file_prefix,
                                         start_index=start_index, count=num_demo)
        self._refit(self._model("gaussian", None))
        return self

    def _record_pair(self, start: int, end: int) -> None:
        """Check that columns ``start..end`` are two consecutive agents of the chain."""
        if self.strategy != "one-to-one":
            raise ValueError("start_index_df/end_index_df name an interacting pair of the "
                             "one-to-one method; this object uses method='all'")
        edges = np.concatenate([[0], np.cumsum([a.dofs for a in self.agents])])
        spans = [(int(edges[i]), int(edges[i + 2]) - 1) for i in range(len(self.agents) - 1)]
        if (start, end) not in spans:
            raise ValueError(f"columns {start}..{end} are not an interacting pair of "
                             f"consecutive agents; the pairs' spans are {spans}")
        if (start, end) not in self.pairs:
            self.pairs.append((start, end))

    def _refit(self, model: InteractionPrimitives) -> None:
        self.model = model.fit(self.demos)
        self.weights = self.model.weights_
        self.session = self.model.session()
        self._estimating: Any = None

    @property
    def estimating_session(self) -> Any:
        """The session of the model with :attr:`phase_estimator`, for ``phase=-1``."""
        self._check_fitted("estimating_session")
        if self._estimating is None:
            self._estimating = self.model.with_phase(self.phase_estimator).session()
        return self._estimating

    def _session(self, phase: float) -> Any:
        return self.estimating_session if phase == -1 else self.session

    def _check_fitted(self, what: str) -> None:
        if not hasattr(self, "model"):
            raise NotFittedError(f"call fit(data_dir, file_prefix, start_index, num_demo) "
                                 f"before {what}")

    def calculate_mixture_parameters(self, number_of_clusters: int,
                                     method: str = "gmm") -> ThesisInteractionPrimitives:
        """Fit a mixture of ``number_of_clusters`` components over the weights (§4.4.3).

        Raises
        ------
        ValueError
            When ``method`` is not ``"gmm"``/``"ppca"`` or its estimator is not installed.
        """
        self._check_fitted("calculate_mixture_parameters")
        if method not in _MIXTURES:
            raise ValueError(f"method must be 'gmm' or 'ppca', got {method!r}")
        k = int(number_of_clusters)
        if k < 1:
            raise ValueError(f"number_of_clusters must be >= 1, got {number_of_clusters!r}")
        if k == 1:
            self._refit(self._model("gaussian", None))
        else:
            name = _MIXTURES[method]
            if name not in default_registries().mixture:
                raise ValueError(f"the mixture estimator {name!r} (thesis method {method!r}) "
                                 f"is not installed; installed: "
                                 f"{default_registries().mixture.names()}")
            self._refit(self._model(name, {"n_components": k}))
        self.n_clusters = k
        return self

    # --------------------------------------------------------------- prediction
    def _phases(self, test_data: Any, phase: float) -> np.ndarray | None:
        """Phases of the rows: evenly spaced from 0 to ``phase`` (the last row's)."""
        if phase == -1:
            if self.phase_estimator == "known":
                raise ValueError(
                    "phase=-1 asks the phase estimator for the phase, but this object was "
                    "built with phase_estimator='known'; pass the phase of the last row, or "
                    "get_instance(..., phase_estimator='particle') (the default)")
            return None
        n = np.shape(test_data)[0]
        return np.full(1, float(phase)) if n == 1 else np.linspace(0.0, float(phase), n)

    def assign_cluster(self, test_data: Any, phase: float) -> int:
        """Condition on the rows ``(t, P)`` and return the most probable component."""
        self._check_fitted("assign_cluster")
        return self._session(phase).assign_cluster(test_data, self._phases(test_data, phase))

    def predict_till_phase(self, test_data: Any, phase: float,
                           number_of_samples: int) -> tuple[np.ndarray, float]:
        """Controlled trajectory ``(number_of_samples, Q)`` up to the current phase."""
        self._check_fitted("predict_till_phase")
        return self._session(phase).predict_till_phase(
            test_data, self._phases(test_data, phase), number_of_samples)

    def predict_at_phase(self, phase: float, reading: Any) -> np.ndarray:
        """One online step on ``reading`` ``(P,)``; the command ``(Q,)`` at ``phase``."""
        self._check_fitted("predict_at_phase")
        if phase == -1 and self.phase_estimator == "known":
            self._phases(np.zeros((1, 1)), phase)  # raises the message above
        return self._session(phase).predict_at_phase(None if phase == -1 else phase, reading)

    # --------------------------------------------------------- anomaly (§4.4.5)
    def learn_weights_for_tool(self, directory_prefix: str | Path, file_name_prefix: str,
                               indices: Sequence[int], start_index: int,
                               total_demonstrations: int) -> tuple[np.ndarray, np.ndarray]:
        """Learn the tool's weight distribution from columns ``indices`` of the files.

        Reads ``{file_name_prefix}{i}.txt`` for ``i`` in ``start_index ..
        start_index + total_demonstrations - 1`` and fits the ``"anomaly"`` monitor with
        this object's basis and ``noise``.

        Returns
        -------
        mu : ndarray, shape (len(indices) * n_gaussians,)
        cov : ndarray, shape (len(indices) * n_gaussians, len(indices) * n_gaussians)
        """
        folder = Path(directory_prefix)
        cols = list(indices)
        trajs = [read_demonstration_file(folder / f"{file_name_prefix}{i}.txt")[:, cols]
                 for i in range(start_index, start_index + total_demonstrations)]
        basis = default_registries().basis.create(self.basis, n_basis=self.n_gaussians)
        self._tool_monitor = default_registries().safety.create(
            "anomaly", tool_trajectories=trajs, basis=basis, noise=self.noise)
        return self._tool_monitor.mean, self._tool_monitor.cov

    def test_anomaly(self, current_position: Any, mu: np.ndarray, cov: np.ndarray,
                     threshold: float, phase: float) -> bool:
        """Whether ``current_position`` ``(d,)`` is anomalous at ``phase``.

        ``threshold`` is a probability (chi-square level, e.g. 0.999); see
        :class:`mixip.plugins.safety.AnomalyMonitor` for its relation to a density.
        """
        if self._tool_monitor is None:
            raise ValueError("call learn_weights_for_tool(...) before test_anomaly")
        monitor = type(self._tool_monitor)(mu, cov, self._tool_monitor.basis,
                                           self._tool_monitor.noise, threshold)
        return monitor.is_anomaly(current_position, phase)


class InteractionPrimitivesClustering:
    """The thesis's G-means helper (§4.4.3).

    Parameters
    ----------
    weights_t : ndarray, shape (n_weights, n_demos)
        The transposed weights, as in ``InteractionPrimitivesClustering(ip.weights.T)``.
    """

    def __init__(self, weights_t: Any) -> None:
        self.weights_t = np.asarray(weights_t, dtype=np.float64)

    def learn_k_by_g_means(self, sig_level: float, *, rng: int = 0) -> int:
        """Number of clusters by G-means at confidence ``sig_level`` (significance 1 - it).

        Raises
        ------
        ImportError
            When the G-means plugin ``mixip.plugins.gmeans`` is not installed.
        """
        try:
            module = importlib.import_module("mixip.plugins.gmeans")
        except ImportError as exc:
            raise ImportError("learn_k_by_g_means needs the G-means plugin "
                              "(mixip.plugins.gmeans), which is not installed") from exc
        return module.gmeans(self.weights_t.T, significance=1.0 - float(sig_level),
                             rng=rng).n_components
