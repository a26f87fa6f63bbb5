r"""The span of a weight prior that readings can move: filters in the demonstrations' subspace.

With fewer demonstrations than weights (the usual case: 60 demonstrations of 120-180
observed weights in the simulated scenes), a component's sample covariance has rank ``n -
1``, and at covariance floor 0 the model's prior is ``Sigma_k = X X^T + eps I``
(:func:`~mixip.regularisation.covariance_factor`, ``eps = 1e-10`` of the mean variance).
Its eigen-directions outside the demonstrations' span hold a prior variance of ``eps``, far
below the readings' noise, so no reading moves them measurably, and a filter over all ``M``
weights spends most of its work (``O(M^2)`` per reading) on them.

A :class:`WeightSubspace` writes the weights of component ``k`` as

``w = mu_k + U_k z + e``,  ``z = U_k^T (w - mu_k)``,

with ``U_k`` (``M x r``, orthonormal columns) the eigenvectors of the ``r`` largest
eigenvalues of ``Sigma_k``, ``r`` the most eigenvalues ``lambda`` any component has above
``tolerance * alpha / max_tau |phi(tau)|^2`` (``alpha`` the filter's observation noise
variance), and ``e`` the rest, kept at its prior
``R_k = Sigma_k - U_k U_k^T Sigma_k U_k U_k^T`` (the left-out eigenvalues' part). A filter then
runs over ``[z, 1]`` (``r + 1`` states instead of ``M``; the constant, of variance 0,
makes the weights a linear function of the state). Each entry of a reading's innovation covariance
``J Sigma J^T + alpha I`` receives from ``e`` the term ``phi^T R_k,dd' phi``, at most
``lambda_max(R_k) |phi|^2 <= tolerance * alpha`` in magnitude before any reading and less
after (a posterior variance only shrinks), so leaving ``e`` out of the filter changes every
innovation covariance, gain and likelihood by a relative ``tolerance`` at most; the default
``1e-6`` is far below any measurable difference (the scenes' priors at floor 0 drop
directions at ``1e-9 alpha`` and below). The filters' initial means are projected too:
exactly when they lie in ``mu_k + span(U_k)``, as the demonstrations' deviations and the
velocity's covariances with them do at floor 0; a part outside the kept directions, of
size at most ``sqrt(lambda)`` per unit of a correlated quantity, is dropped. The
posterior over the weights is mapped back exactly: ``mu_k + U_k z_bar`` and ``U_k Sigma_z
U_k^T + R_k``.

A covariance floor above 0 adds a full-rank diagonal; its eigenvalues are not negligible
and :meth:`WeightSubspace.of` returns ``None`` (the filter stays over every weight) unless
at least half of the directions can be left out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from mixip.gaussian import BlockPosterior, CoordinatePosterior

__all__ = ["WeightSubspace", "component_ranges"]

#: Phases at which the largest squared norm of a basis row is taken.
_PHASES = np.linspace(0.0, 1.0, 1001)


@dataclass(frozen=True, eq=False)          # arrays: equal only to itself, hashable
class WeightSubspace:
    """The directions of each component's weight prior that a filter updates.

    Attributes
    ----------
    offsets : ndarray, shape (K, M)
        ``mu_k``, the origin of each component's coordinates.
    bases : ndarray, shape (K, M, r)
        ``U_k``, orthonormal columns: the eigenvectors of the ``r`` largest eigenvalues
        (the same ``r`` for every component: the most any has above the threshold).
    rest : ndarray, shape (K, M, M)
        ``R_k``, the prior covariance of the directions left out (positive semi-definite
        to rounding).
    n_dofs : int
        ``P``; the weights are DOF-major, ``M = P N``.
    """

    offsets: np.ndarray
    bases: np.ndarray
    rest: np.ndarray
    n_dofs: int

    @classmethod
    def of(cls, prior: BlockPosterior, alpha: float, basis: Any, tolerance: float, *,
           row_gain: float = 1.0) -> WeightSubspace | None:
        """The subspace of ``prior`` for a filter with observation noise variance ``alpha``.

        Parameters
        ----------
        prior : BlockPosterior
            Means ``(K, M)``, covariances ``(K, M, M)``.
        alpha : float
            The filter's observation noise variance (> 0).
        basis : Basis
            ``basis(phases)``, shape ``(n, N)``: the largest ``|phi(tau)|^2`` over 1001
            phases scales the threshold.
        tolerance : float
            Eigen-directions with ``lambda max |phi|^2 row_gain <= tolerance alpha`` are
            left out.
        row_gain : float
            The largest squared norm of a reading's row relative to a basis row's (>= 1):
            a whitened row of AR(1) noise (:mod:`mixip.noise`) reaches ``(1 + rho) / (1 -
            rho)`` times it, one with a white share ``kappa`` ``(1 + rho)^2 / (1 - rho^2
            (1 - kappa))``.

        Returns
        -------
        WeightSubspace or None
            ``None`` when more than half of the ``M`` directions must be kept: the
            filter's work would not fall by a factor of four.
        """
        rows = np.asarray(basis(_PHASES), dtype=float)
        reach = float(np.max(np.einsum("tn,tn->t", rows, rows)))
        threshold = tolerance * alpha / max(reach * row_gain, 1e-300)
        values, vectors = np.linalg.eigh(prior.covs)             # ascending, (K, M), (K, M, M)
        m = values.shape[1]
        r = int(np.max(np.sum(values > threshold, axis=1)))
        if r > m // 2:
            return None
        r = max(r, 1)
        kept, left = vectors[:, :, m - r:], vectors[:, :, :m - r]
        rest = (left * values[:, None, :m - r]) @ left.transpose(0, 2, 1)
        rest = 0.5 * (rest + rest.transpose(0, 2, 1))
        return cls(np.array(prior.means, dtype=float), np.ascontiguousarray(kept), rest,
                   prior.n_dofs)

    @property
    def rank(self) -> int:
        """``r``, the number of coordinates per component."""
        return self.bases.shape[2]

    def project(self, means: np.ndarray, covs: np.ndarray, component: np.ndarray,
                cross: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Gaussians over the weights of rows ``component`` in the coordinates ``[z, 1]``.

        The constant last coordinate (variance 0) makes the weights linear in them:
        ``w = [U_k, mu_k] [z, 1]`` (:attr:`affine`).

        Parameters
        ----------
        means : ndarray, shape (H, M)
        covs : ndarray, shape (H, M, M)
        component : ndarray of int, shape (H,)
            The component of each row (whose ``mu_k``, ``U_k`` apply).
        cross : ndarray, shape (H, M), optional
            Covariances of a scalar (the velocity) with the weights.

        Returns
        -------
        means : ndarray, shape (H, r + 1)
            ``[U_k^T (m - mu_k), 1]``.
        covs : ndarray, shape (H, r + 1, r + 1)
            ``U_k^T S U_k``, bordered by zeros.
        cross : ndarray, shape (H, r + 1) or None
            ``[U_k^T c, 0]``.
        """
        h, r = means.shape[0], self.rank
        u = self.bases[component]                                      # (H, M, r)
        ut = u.transpose(0, 2, 1)
        z = np.ones((h, r + 1))
        z[:, :r] = (ut @ (means - self.offsets[component])[:, :, None])[..., 0]
        s = np.zeros((h, r + 1, r + 1))
        inner = ut @ covs @ u
        s[:, :r, :r] = 0.5 * (inner + inner.transpose(0, 2, 1))
        c = None
        if cross is not None:
            c = np.zeros((h, r + 1))
            c[:, :r] = (ut @ cross[:, :, None])[..., 0]
        return z, s, c

    @cached_property
    def affine(self) -> np.ndarray:
        """``[U_k, mu_k]``, shape ``(K, M, r + 1)``: the weights of the coordinates ``[z, 1]``."""
        return np.concatenate([self.bases, self.offsets[:, :, None]], axis=2)

    @cached_property
    def _row_factors(self) -> np.ndarray:
        """``A_k`` as ``(K, N, P (r + 1))``: basis rows times it give ``(I_P kron phi^T) A_k``."""
        k, m, r1 = self.affine.shape
        n = m // self.n_dofs
        return np.ascontiguousarray(self.affine.reshape(k, self.n_dofs, n, r1)
                                    .transpose(0, 2, 1, 3).reshape(k, n, self.n_dofs * r1))

    def reading_rows(self, phi: np.ndarray, ranges: list[tuple[int, int, int]]) -> np.ndarray:
        """The rows ``(I_P kron phi_h^T) A_k`` of readings in the coordinates ``[z, 1]``.

        Parameters
        ----------
        phi : ndarray, shape (..., H, N)
            Basis rows (or their derivatives, or whitened rows) of ``H`` hypotheses.
        ranges : list of (int, int, int)
            ``(k, first, end)``: hypotheses ``first .. end - 1`` are of component ``k``
            (:func:`component_ranges`).

        Returns
        -------
        ndarray, shape (..., H, P, r + 1)
        """
        n = phi.shape[-1]
        shape = (*phi.shape[:-1], self.n_dofs, self.rank + 1)
        # each product as one 2-D one: a stacked matmul would round differently
        if len(ranges) == 1:                                # one task's rows (the usual)
            return (phi.reshape(-1, n) @ self._row_factors[ranges[0][0]]).reshape(shape)
        out = np.empty(shape)
        for k, a, b in ranges:
            part = phi[..., a:b, :]
            out[..., a:b, :, :] = (part.reshape(-1, n) @ self._row_factors[k]).reshape(
                *part.shape[:-1], *shape[-2:])
        return out

    def weights(self, posterior: BlockPosterior) -> BlockPosterior:
        """The posterior over the weights of one over ``[z, 1]`` (one row per component).

        Means ``mu_k + U_k z_k``; covariances ``U_k Sigma_z U_k^T + R_k``, formed when first
        read; the coordinates ``[z_k, 1]`` and ``[U_k, mu_k]`` go with it (a
        :class:`~mixip.gaussian.CoordinatePosterior`).
        """
        r = self.rank
        means = (self.affine @ posterior.means[:, :, None])[..., 0]

        def covs() -> np.ndarray:
            u = self.bases
            full = u @ posterior.covs[:, :r, :r] @ u.transpose(0, 2, 1) + self.rest
            return 0.5 * (full + full.transpose(0, 2, 1))

        return CoordinatePosterior(means, covs, posterior.log_weights, self.n_dofs,
                                   coordinates=posterior.means, affine=self.affine)


def component_ranges(component: np.ndarray, n_components: int) -> list[tuple[int, int, int]]:
    """``(k, first, end)`` of each component with hypotheses in ``component`` (non-decreasing)."""
    bounds = np.searchsorted(component, np.arange(n_components + 1))
    return [(k, int(bounds[k]), int(bounds[k + 1])) for k in range(n_components)
            if bounds[k] < bounds[k + 1]]
