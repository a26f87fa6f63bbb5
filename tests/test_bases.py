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
