"""The pytest plugin shipped with mixip: backend combinations and ready-made conformance."""

import pytest

import mixip
from mixip.pytest_plugin import backend_combinations, combination_id, conformance_test


def test_combinations_cover_every_installed_backend():
    regs = mixip.default_registries()
    combos = backend_combinations(("basis", "strategy"))
    assert len(combos) == len(regs.basis.names()) * len(regs.strategy.names())
    assert {c["basis"] for c in combos} == set(regs.basis.names())
    assert combination_id(combos[0]) == f"basis={combos[0]['basis']},strategy=" \
                                        f"{combos[0]['strategy']}"
    fewer = backend_combinations(("basis",), exclude=["vonmises"])
    assert {c["basis"] for c in fewer} == set(regs.basis.names()) - {"vonmises"}
    with pytest.raises(ValueError, match=r"unknown backend kinds \['bases'\]; choose from"):
        backend_combinations(("bases",))


def test_a_third_party_backend_from_an_entry_point_is_in_the_combinations(third_party):
    assert {"basis": "steps"} in backend_combinations(("basis",))


def test_the_marker_parametrises_a_users_test(pytester):
    n_bases = len(mixip.default_registries().basis.names())
    n_strategies = len(mixip.default_registries().strategy.names())
    pytester.makepyfile(test_user="""
        import pytest

        @pytest.mark.mixip_backends("basis", "strategy")
        def test_each(backends):
            assert set(backends) == {"basis", "strategy"}

        @pytest.mark.mixip_backends("basis", exclude=["vonmises"])
        def test_some(backends):
            assert backends["basis"] != "vonmises"
    """)
    result = pytester.runpytest("-v", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=n_bases * n_strategies + n_bases - 1)
    result.stdout.fnmatch_lines(["*test_each?basis=gaussian,strategy=one-to-all? PASSED*"])


def test_conformance_in_one_line(pytester):
    pytester.makepyfile(test_author="""
        from mixip.pytest_plugin import conformance_test

        test_gaussian_conforms = conformance_test("basis", "gaussian", n_basis=6)
        test_missing = conformance_test("basis", "no-such-basis")
    """)
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*no-such-basis*"])
    test = conformance_test("strategy", "one-to-one")
    assert test.__name__ == "test_strategy_one-to-one_conforms"
    test()
