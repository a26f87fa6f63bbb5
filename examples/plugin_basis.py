"""A plugin: a basis of your own, registered by name like mixip's own.

In a package, the hook below lives in a module named by an entry point of the ``mixip``
group (see docs/plugins.md). Here it is registered in-process, for trying it out.

    python examples/plugin_basis.py
"""

from __future__ import annotations

from math import comb

import numpy as np

import mixip
from mixip.datasets import synthetic_handover
from mixip.testing import check_basis

try:
    from _common import options, save_figure
except ImportError:
    from examples._common import options, save_figure


class BernsteinBasis:
    """Bernstein polynomials of degree ``n_basis - 1``: a partition of unity on [0, 1]."""

    def __init__(self, n_basis: int = 10) -> None:
        self.n_basis = n_basis
        self._c = np.array([comb(n_basis - 1, i) for i in range(n_basis)], dtype=float)
        self._i = np.arange(n_basis)

    def __call__(self, phases):
        """Design matrix ``(n, n_basis)``."""
        t = np.atleast_1d(np.asarray(phases, dtype=float))[:, None]
        k = self.n_basis - 1
        return self._c * t ** self._i * (1.0 - t) ** (k - self._i)

    def derivative(self, phases):
        """Its derivative in the phase, ``(n, n_basis)``."""
        t = np.atleast_1d(np.asarray(phases, dtype=float))
        k = self.n_basis - 1
        lower = np.zeros((t.size, self.n_basis))
        if k > 0:
            inner = BernsteinBasis(k)(t)                     # degree k - 1
            lower[:, 1:] += k * inner
            lower[:, :-1] -= k * inner
        return lower

    def params(self):
        """Keyword arguments that rebuild it."""
        return {"n_basis": self.n_basis}


@mixip.hookimpl
def mixip_register_bases(registry) -> None:
    """Register the basis under the name ``bernstein``."""
    registry.add("bernstein", BernsteinBasis, description="Bernstein polynomials")


def main(argv: list[str] | None = None) -> dict:
    """Run the example (``argv``: the command-line options); return its figures."""
    args = options(__doc__.splitlines()[0], argv)
    check_basis(BernsteinBasis(8))                            # the conformance checks
    import sys

    registries = mixip.registry.build_registries(
        mixip.get_plugin_manager(plugins=[sys.modules[__name__]]))
    print("bases:", registries.basis.names())
    n = 20 if args.small else 50
    data = synthetic_handover(n, rng=6).demonstrations()
    basis = registries.basis.create("bernstein", n_basis=8)
    model = mixip.InteractionPrimitives(observed="leader", basis=basis).fit(data)
    print(f"fitted with {type(model.basis_).__name__}: residual "
          f"{float(np.mean(model.residual_var_)):.2e}")

    def draw():
        import matplotlib.pyplot as plt

        z = np.linspace(0.0, 1.0, 200)
        fig, ax = plt.subplots(figsize=(6.4, 3.2))
        ax.plot(z, basis(z), lw=1.2)
        ax.set_xlabel("phase")
        ax.set_ylabel("basis function")
        ax.set_title(f"the 'bernstein' plugin basis, {basis.n_basis} functions")
        fig.tight_layout()
        return fig

    figure = save_figure(draw, args.out / "plugin_basis.png")
    return {"names": registries.basis.names(), "figure": figure}


if __name__ == "__main__":
    main()
