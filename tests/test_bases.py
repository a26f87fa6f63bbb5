"""The built-in bases: one row at a time equals the design matrix, bit for bit."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mixip.plugins.bases import GaussianBasis, VonMisesBasis

BASES = [GaussianBasis(15), GaussianBasis(7, normalize=False), GaussianBasis(20, width=0.01),
         VonMisesBasis(12), VonMisesBasis(9, normalize=True)]


@settings(max_examples=60, deadline=None)
@given(phase=st.floats(0.0, 1.0), index=st.integers(0, len(BASES) - 1))
def test_row_is_the_design_matrix_row_exactly(phase, index):
    basis = BASES[index]
    np.testing.assert_array_equal(basis.row(phase), basis(np.array([phase]))[0])
    np.testing.assert_array_equal(basis.row(np.float64(phase)), basis([phase])[0])


def test_design_matrix_and_derivative_keep_their_shapes():
    phases = np.linspace(0.0, 1.0, 5)
    for basis in BASES:
        assert basis(phases).shape == (5, basis.n_basis)
        assert basis.derivative(phases).shape == (5, basis.n_basis)
        assert basis.row(0.5).shape == (basis.n_basis,)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_row_rejects_a_phase_that_is_not_finite(bad):
    with pytest.raises(ValueError, match="phase must be a finite number, got"):
        GaussianBasis(5).row(bad)


@settings(max_examples=40, deadline=None)
@given(phases=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=6),
       index=st.integers(0, len(BASES) - 1))
def test_values_and_derivative_are_the_design_matrix_and_its_derivative(phases, index):
    basis = BASES[index]
    phi, dphi = basis.values_and_derivative(np.array(phases))
    np.testing.assert_array_equal(phi, basis(np.array(phases)))
    np.testing.assert_array_equal(dphi, basis.derivative(np.array(phases)))
    eps = 1e-6
    inner = np.clip(np.array(phases), eps, 1.0 - eps)
    numeric = (basis(inner + eps) - basis(inner - eps)) / (2 * eps)
    scale = max(1.0, float(np.abs(numeric).max()))
    np.testing.assert_allclose(basis.derivative(inner), numeric, rtol=0, atol=1e-5 * scale)
