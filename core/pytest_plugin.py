"""A pytest plugin for testing pipelines and plugins over every installed backend.

Installed with mixip (entry point ``pytest11``), so it is active in any pytest run where
mixip is installed. It gives:

- the marker ``mixip_backends``: a test that takes the ``backends`` argument runs once per
  combination of the installed backends of the named kinds (third-party ones included),
  with readable ids such as ``basis=gaussian,mixture=gmm``::

      import pytest

      @pytest.mark.mixip_backends("basis", "mixture", exclude=["mppca"])
      def test_my_pipeline(backends, my_demos):
          model = mixip.InteractionPrimitives(observed="leader", **backends).fit(my_demos)
          ...

  ``backends`` is a dict ``{kind: name}`` whose keys are the constructor's argument names
  (``basis``, ``mixture``, ``phase``, ``strategy``; ``safety`` for monitors);
- :func:`conformance_test`, the conformance checks of :mod:`mixip.testing` as a ready-made
  test a plugin author switches on in one line::

      from mixip.pytest_plugin import conformance_test

      test_my_basis_conforms = conformance_test("basis", "bernstein")
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Sequence
from typing import Any

__all__ = ["KINDS", "backend_combinations", "combination_id", "conformance_test"]

#: the kinds a combination may range over, in constructor order
KINDS = ("basis", "mixture", "phase", "strategy", "safety")


def backend_combinations(kinds: Sequence[str] = ("basis", "mixture", "phase", "strategy"),
                         exclude: Iterable[str] = ()) -> list[dict[str, str]]:
    """Every combination of the installed backends of ``kinds``.

    Parameters
    ----------
    kinds : sequence of str
        Any of :data:`KINDS`.
    exclude : iterable of str
        Registered names to leave out (of any kind).

    Returns
    -------
    list of dict
        ``{kind: name}`` per combination, in registry order.

    Raises
    ------
    ValueError
        For an unknown kind.
    """
    from .registry import default_registries

    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise ValueError(f"unknown backend kinds {unknown}; choose from {list(KINDS)}")
    left_out = set(exclude)
    regs = default_registries()
    names = [[n for n in getattr(regs, kind).names() if n not in left_out] for kind in kinds]
    return [dict(zip(kinds, combo, strict=True)) for combo in itertools.product(*names)]


def combination_id(combination: dict[str, str]) -> str:
    """``"basis=gaussian,mixture=gmm"``: the test id of one combination."""
    return ",".join(f"{kind}={name}" for kind, name in combination.items())


def conformance_test(kind: str, name: str, **params: Any) -> Callable[[], None]:
    """A test function running :func:`mixip.testing.check_registered` on one backend.

    Parameters
    ----------
    kind : str
        ``"basis"``, ``"mixture"``, ``"phase"``, ``"strategy"`` or ``"safety"``.
    name : str
        The registered name.
    **params
        Constructor parameters for the backend.
    """
    from .testing import check_registered

    def test() -> None:
        check_registered(kind, name, **params)

    test.__name__ = f"test_{kind}_{name}_conforms"
    test.__doc__ = f"The {kind} backend {name!r} passes mixip's conformance checks."
    return test


def pytest_configure(config: Any) -> None:
    """Declare the marker."""
    config.addinivalue_line(
        "markers", "mixip_backends(*kinds, exclude=()): run the test once per combination "
                   "of the installed mixip backends of those kinds (argument 'backends')")


def pytest_generate_tests(metafunc: Any) -> None:
    """Parametrise ``backends`` of tests marked ``mixip_backends``."""
    marker = metafunc.definition.get_closest_marker("mixip_backends")
    if marker is None or "backends" not in metafunc.fixturenames:
        return
    kinds = marker.args or ("basis", "mixture", "phase", "strategy")
    combos = backend_combinations(kinds, marker.kwargs.get("exclude", ()))
    metafunc.parametrize("backends", combos, ids=[combination_id(c) for c in combos])
