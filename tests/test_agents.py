"""The data model: Agent, DemonstrationSet (lengths, columns, phases, views, trim_rest)."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import mixip
from mixip import Agent, DataError, DemonstrationSet
from mixip.agents import check_agents, describe_agents, normalised_phases

LEADER_FOLLOWER = (Agent("leader", 6), Agent("follower", 6))
SMALL = (Agent("a", 2), Agent("b", 1))


def _demos(lengths=(5, 7, 4), agents=SMALL, seed=0, **kwargs) -> DemonstrationSet:
    rng = np.random.default_rng(seed)
    n_dofs = sum(a.dofs for a in agents)
    return DemonstrationSet([rng.normal(size=(n, n_dofs)) for n in lengths], agents, **kwargs)


# ------------------------------------------------------------------------------- Agent
def test_agent_stores_name_and_integer_dofs():
    agent = Agent("leader", np.int64(6))
    assert agent.name == "leader"
    assert agent.dofs == 6
    assert type(agent.dofs) is int
    assert agent == Agent("leader", 6)


def test_agent_is_immutable():
    agent = Agent("leader", 6)
    with pytest.raises(dataclasses.FrozenInstanceError):
        agent.dofs = 7  # type: ignore[misc]


@pytest.mark.parametrize(("name", "dofs", "message"), [
    ("", 6, "Agent name must be a non-empty string, got ''"),
    ("   ", 6, "Agent name must be a non-empty string, got '   '"),
    (None, 6, "Agent name must be a non-empty string, got None"),
    (3, 6, "Agent name must be a non-empty string, got 3"),
    ("leader", 0, "Agent 'leader': dofs must be an integer >= 1, got 0"),
    ("leader", -2, "Agent 'leader': dofs must be an integer >= 1, got -2"),
    ("leader", 6.0, "Agent 'leader': dofs must be an integer >= 1, got 6.0"),
    ("leader", "6", "Agent 'leader': dofs must be an integer >= 1, got '6'"),
    ("leader", True, "Agent 'leader': dofs must be an integer >= 1, got True"),
    ("leader", None, "Agent 'leader': dofs must be an integer >= 1, got None"),
])
def test_agent_rejects_bad_parameters(name, dofs, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        Agent(name, dofs)


def test_check_agents_validates_the_sequence():
    assert check_agents(iter(LEADER_FOLLOWER)) == LEADER_FOLLOWER
    with pytest.raises(ValueError, match=r"^an interaction needs at least 2 agents, got 1$"):
        check_agents([Agent("leader", 6)])
    with pytest.raises(ValueError, match=r"^agent names must be unique, got 'a' twice$"):
        check_agents([Agent("a", 1), Agent("b", 1), Agent("a", 2)])
    with pytest.raises(ValueError, match=r"^agents must be mixip.Agent objects, got \('a', 2\)$"):
        check_agents([("a", 2), Agent("b", 1)])


def test_describe_agents():
    assert describe_agents(LEADER_FOLLOWER) == "leader (6) + follower (6)"


# ---------------------------------------------------------------- DemonstrationSet basics
def test_demonstrations_of_different_lengths():
    demos = _demos((5, 7, 4))
    assert len(demos) == 3
    assert demos.n_dofs == 3
    assert demos.agents == SMALL
    np.testing.assert_array_equal(demos.lengths, [5, 7, 4])
    assert [d.shape for d in demos] == [(5, 3), (7, 3), (4, 3)]
    assert all(d.dtype == np.float64 for d in demos)
    assert demos.sources == ("demonstration 0", "demonstration 1", "demonstration 2")
    assert demos.labels is None
    assert repr(demos) == "DemonstrationSet(3 demonstrations of a (2) + b (1), 4-7 steps)"


def test_integer_and_nested_list_input_becomes_float64():
    demos = DemonstrationSet([[[1, 2, 3], [4, 5, 6]], np.arange(9).reshape(3, 3)], SMALL)
    np.testing.assert_array_equal(demos[0], [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    assert demos[1].dtype == np.float64


def test_columns_give_each_agents_span():
    agents = (Agent("a", 2), Agent("b", 3), Agent("c", 1))
    demos = _demos((4, 5), agents)
    assert demos.columns("a") == slice(0, 2)
    assert demos.columns("b") == slice(2, 5)
    assert demos.columns("c") == slice(5, 6)
    assert demos[1][:, demos.columns("b")].shape == (5, 3)
    assert demos.agent("b") == Agent("b", 3)
    for lookup in (demos.columns, demos.agent):
        with pytest.raises(ValueError,
                           match=r"^unknown agent 'd'; the agents are 'a', 'b', 'c'$"):
            lookup("d")


@given(st.lists(st.integers(1, 5), min_size=2, max_size=5))
def test_columns_partition_the_dofs_in_agent_order(dofs):
    agents = [Agent(f"agent{i}", d) for i, d in enumerate(dofs)]
    demos = DemonstrationSet([np.zeros((2, sum(dofs)))] * 2, agents)
    spans = [demos.columns(a.name) for a in agents]
    covered = [c for span in spans for c in range(sum(dofs))[span]]
    assert covered == list(range(sum(dofs)))
    assert [s.stop - s.start for s in spans] == dofs


@given(st.integers(2, 500))
def test_phases_are_linspace_from_0_to_1(n_steps):
    demos = DemonstrationSet([np.zeros((n_steps, 3)), np.zeros((2, 3))], SMALL)
    phases = demos.phases(0)
    np.testing.assert_array_equal(phases, np.linspace(0.0, 1.0, n_steps))
    assert phases[0] == 0.0
    assert phases[-1] == 1.0
    assert np.all(np.diff(phases) > 0)
    np.testing.assert_allclose(phases, np.arange(n_steps) / (n_steps - 1), rtol=0, atol=1e-15)


def test_phases_of_every_demonstration_and_of_one_sample():
    demos = _demos((5, 3))
    np.testing.assert_array_equal(demos.phases(1), [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(demos.phases(-1), [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(normalised_phases(1), [0.0])
    with pytest.raises(IndexError, match=r"^demonstration index 2 is out of range for 2 "):
        demos.phases(2)


# -------------------------------------------------------------- views, copies, aliasing
def test_demonstrations_are_read_only():
    demos = _demos()
    view = demos[0]
    with pytest.raises(ValueError, match="read-only"):
        view[0, 0] = 1.0
    with pytest.raises(ValueError, match="cannot set WRITEABLE flag"):
        view.setflags(write=True)
    labelled = _demos(labels=[0, 1, 1])
    with pytest.raises(ValueError, match="read-only"):
        labelled.labels[0] = 5
    np.testing.assert_array_equal(labelled.labels, [0, 1, 1])


@settings(max_examples=30)
@given(hnp.arrays(np.float64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=2,
                                               max_side=6).map(lambda s: (s[0], 3)),
                  elements=st.floats(-1e6, 1e6)))
def test_input_is_copied_never_mutated_or_aliased(array):
    original = array.copy()
    other = array[::-1].copy()
    demos = DemonstrationSet([array, other], SMALL)
    np.testing.assert_array_equal(array, original)  # unchanged by construction
    assert array.flags.writeable  # the caller's flags are not touched
    assert not np.shares_memory(demos[0], array)
    array += 1.0  # the caller changing its array afterwards does not reach the set
    np.testing.assert_array_equal(demos[0], original)
    for derived in (demos.subset([0, 1]), demos.trim_rest(0.0), demos[:]):
        assert not np.shares_memory(derived[0], array)


def test_labels_are_copied():
    labels = np.array([0, 1, 1])
    demos = _demos(labels=labels)
    labels[0] = 7
    np.testing.assert_array_equal(demos.labels, [0, 1, 1])
    assert demos.labels.dtype == np.int64
    assert labels.flags.writeable


# --------------------------------------------------------------------- invalid input
@pytest.mark.parametrize(("trajectory", "message"), [
    (np.zeros((4, 2)), "demonstration 1 has 2 columns, but the agents a (2) + b (1) need 3"),
    (np.zeros(3), "demonstration 1: expected a 2-D array (n_steps, 3), got shape (3,)"),
    (np.zeros((2, 2, 3)), "demonstration 1: expected a 2-D array (n_steps, 3), "
                          "got shape (2, 2, 3)"),
    (np.zeros((1, 3)), "demonstration 1 has 1 row; a demonstration needs >= 2"),
    (np.zeros((0, 3)), "demonstration 1 has 0 rows; a demonstration needs >= 2"),
    ([[1, 2, 3], [4, 5]], "demonstration 1: not a numeric array of shape (n_steps, 3)"),
    ([["a", "b", "c"], ["d", "e", "f"]], "demonstration 1: not a numeric array"),
    (np.ones((3, 3)) * 1j, "demonstration 1: complex values (expected real numbers)"),
    (None, "demonstration 1: expected a 2-D array (n_steps, 3), got shape ()"),
])
def test_bad_demonstration_is_rejected_with_its_source(trajectory, message):
    with pytest.raises(DataError, match=f"^{re.escape(message)}"):
        DemonstrationSet([np.zeros((3, 3)), trajectory], SMALL)


@pytest.mark.parametrize(("value", "shown"), [(np.nan, "nan"), (np.inf, "inf"),
                                              (-np.inf, "-inf")])
def test_non_finite_value_names_row_and_column(value, shown):
    traj = np.zeros((5, 3))
    traj[3, 2] = value
    traj[4, 0] = value  # only the first is reported
    with pytest.raises(DataError, match=re.escape(
            f"walk.csv, row 4, column 3: value is {shown} (expected a finite number)")):
        DemonstrationSet([np.zeros((3, 3)), traj], SMALL, sources=["run.csv", "walk.csv"])


def test_one_demonstration_is_a_set_but_too_few_to_fit():
    one = DemonstrationSet([np.zeros((3, 3))], SMALL)
    assert len(one) == 1
    with pytest.raises(DataError, match=r"^need at least 1 demonstration, got 0$"):
        DemonstrationSet([], SMALL)
    with pytest.raises(DataError, match=r"^fit needs at least 2 demonstrations, got 1$"):
        mixip.InteractionPrimitives(observed=SMALL[0].name, n_basis=2).fit(one)


def test_sources_must_match_demonstrations():
    with pytest.raises(ValueError, match=r"^got 1 sources for 2 demonstrations$"):
        DemonstrationSet([np.zeros((3, 3))] * 2, SMALL, sources=["x"])


def test_bad_agents_are_rejected():
    with pytest.raises(ValueError, match="at least 2 agents"):
        DemonstrationSet([np.zeros((3, 3))] * 2, [Agent("a", 3)])


# ------------------------------------------------------------------------------ labels
@pytest.mark.parametrize(("labels", "expected"), [
    ([0, 1, 1], [0, 1, 1]),
    (np.array([2, 0, 2], dtype=np.uint8), [2, 0, 2]),
    ([1.0, 0.0, 3.0], [1, 0, 3]),
    ((5, 5, 5), [5, 5, 5]),
])
def test_valid_labels(labels, expected):
    demos = _demos(labels=labels)
    assert demos.labels.dtype == np.int64
    np.testing.assert_array_equal(demos.labels, expected)


@pytest.mark.parametrize(("labels", "message"), [
    ([0, 1], "expected 3 labels (one per demonstration), got shape (2,)"),
    ([[0, 1, 1]], "expected 3 labels (one per demonstration), got shape (1, 3)"),
    (5, "expected 3 labels (one per demonstration), got shape ()"),
    ([0, [1, 2], 3], "expected 3 integer labels (one per demonstration), got [0, [1, 2], 3]"),
    ([0.5, 1, 1], "labels must be integers, got dtype float64"),
    ([np.nan, 1, 1], "labels must be integers, got dtype float64"),
    ([True, False, True], "labels must be integers, got dtype bool"),
    (["a", "b", "c"], "labels must be integers, got dtype <U1"),
    ([None, 1, 1], "labels must be integers, got dtype object"),
])
def test_invalid_labels(labels, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        _demos(labels=labels)


# ----------------------------------------------------------------- indexing and subset
def test_indexing():
    demos = _demos((5, 7, 4))
    assert demos[-1].shape == (4, 3)
    assert demos[np.int64(1)].shape == (7, 3)
    with pytest.raises(IndexError,
                       match=r"^demonstration index 3 is out of range for 3 demonstrations$"):
        demos[3]
    with pytest.raises(IndexError, match=r"^demonstration index -4 is out of range"):
        demos[-4]
    with pytest.raises(TypeError, match=r"^demonstration index must be an integer or a "
                                        r"slice, got 1.0$"):
        demos[1.0]
    head = demos[:2]
    assert isinstance(head, DemonstrationSet)
    np.testing.assert_array_equal(head.lengths, [5, 7])


def test_subset_keeps_sources_labels_and_order():
    demos = _demos((5, 7, 4, 6), sources=["w", "x", "y", "z"], labels=[0, 1, 2, 3])
    sub = demos.subset([3, 0, 3])
    assert isinstance(sub, DemonstrationSet)
    assert sub.sources == ("z", "w", "z")
    np.testing.assert_array_equal(sub.labels, [3, 0, 3])
    np.testing.assert_array_equal(sub.lengths, [6, 5, 6])
    np.testing.assert_array_equal(sub[1], demos[0])
    assert sub.agents == demos.agents
    assert len(demos) == 4  # the original is unchanged
    np.testing.assert_array_equal(demos.subset(np.array([1, 2])).lengths, [7, 4])
    unlabelled = _demos((5, 7, 4)).subset(range(1, 3))
    assert unlabelled.labels is None


def test_subset_errors():
    demos = _demos((5, 7, 4))
    with pytest.raises(IndexError, match=r"^demonstration index 9 is out of range for 3 "):
        demos.subset([0, 9])
    with pytest.raises(TypeError, match=r"^demonstration index must be an integer"):
        demos.subset([True, False, True])  # a mask is not a list of indices
    assert len(demos.subset([2])) == 1


# -------------------------------------------------------------------------- trim_rest
def test_trim_rest_drops_leading_and_trailing_rest_rows():
    rest_start = np.zeros((4, 3))
    moving = np.linspace(0.1, 1.0, 6)[:, None] * np.ones((1, 3))
    rest_end = np.ones((3, 3))
    traj = np.vstack([rest_start, moving, rest_end])  # 13 rows
    demos = DemonstrationSet([traj, traj[::-1]], SMALL, sources=["f", "r"], labels=[1, 2])
    trimmed = demos.trim_rest(0.05)
    # one rest row is kept at each end: the movement starts and ends there
    np.testing.assert_array_equal(trimmed[0], traj[3:10])  # moving[-1] == 1 is at rest
    np.testing.assert_array_equal(trimmed[1], traj[::-1][3:10])
    assert trimmed.sources == ("f", "r")
    np.testing.assert_array_equal(trimmed.labels, [1, 2])
    np.testing.assert_array_equal(demos.lengths, [13, 13])  # a new set; the old unchanged


def test_trim_rest_within_tolerance_counts_as_rest():
    traj = np.array([[0.0, 0, 0], [0.01, 0, 0], [-0.01, 0, 0], [0.5, 0, 0], [1, 0, 0],
                     [1, 0.02, 0], [1, 0, 0]])
    demos = DemonstrationSet([traj, traj], SMALL)
    np.testing.assert_array_equal(demos.trim_rest(0.02)[0], traj[2:5])
    np.testing.assert_array_equal(demos.trim_rest(0.0)[0], traj)  # nothing exactly at rest
    np.testing.assert_array_equal(demos.trim_rest(0.015)[0], traj[2:])


@pytest.mark.parametrize("n_steps", [2, 3, 10])
def test_trim_rest_keeps_at_least_two_rows(n_steps):
    still = np.full((n_steps, 3), 0.25)
    spike = np.zeros((n_steps, 3))
    spike[n_steps // 2] = 1.0
    trimmed = DemonstrationSet([still, spike], SMALL).trim_rest(0.1)
    assert all(len(t) >= 2 for t in trimmed)
    np.testing.assert_array_equal(trimmed[0], still)  # nothing moves: everything is kept


@settings(max_examples=60)
@given(lead=st.integers(0, 6), tail=st.integers(0, 6), n_moving=st.integers(0, 8),
       step=st.floats(0.5, 3.0), seed=st.integers(0, 2**16))
def test_trim_rest_removes_exactly_the_rest_segments(lead, tail, n_moving, step, seed):
    assume(lead + n_moving + tail >= 1)  # a demonstration has at least two rows
    rng = np.random.default_rng(seed)
    tol = 0.1
    start, direction = rng.normal(size=3), rng.choice([-1.0, 1.0], size=3)
    # a monotone movement with steps well above the tolerance, at rest before and after
    # (rest rows jitter by less than the tolerance)
    path = start + direction * step * np.arange(1, n_moving + 1)[:, None]
    end = path[-1] if n_moving else start
    traj = np.vstack([start + rng.uniform(-tol / 3, tol / 3, size=(lead, 3)), start[None],
                      path, end + rng.uniform(-tol / 3, tol / 3, size=(tail, 3))])
    trimmed = DemonstrationSet([traj, traj], SMALL).trim_rest(tol)[0]
    if n_moving == 0:
        np.testing.assert_array_equal(trimmed, traj)  # at rest throughout: kept whole
    else:
        # from the movement's start (the last leading rest row) to its end
        np.testing.assert_array_equal(trimmed, traj[lead:lead + n_moving + 1])


@settings(max_examples=50)
@given(hnp.arrays(np.float64, st.tuples(st.integers(2, 12), st.just(3)),
                  elements=st.floats(-2, 2)), st.floats(0, 1))
def test_trim_rest_invariants(traj, tol):
    trimmed = DemonstrationSet([traj, traj], SMALL).trim_rest(tol)[0]
    n = len(trimmed)
    assert n >= 2
    # a contiguous window of the original
    starts = [i for i in range(len(traj) - n + 1) if np.array_equal(traj[i:i + n], trimmed)]
    assert starts
    first = starts[0]
    last = first + n - 1
    if n < len(traj):
        # every dropped leading row is at rest (within tol of row 0), likewise at the end
        assert np.all(np.abs(traj[:first] - traj[0]) <= tol)
        assert np.all(np.abs(traj[last + 1:] - traj[-1]) <= tol)


@pytest.mark.parametrize("tolerance", [-0.1, np.nan, np.inf, "0.1", None, True, [0.1]])
def test_trim_rest_validates_tolerance(tolerance):
    with pytest.raises(ValueError, match=re.escape(
            f"trim tolerance must be a finite number >= 0, got {tolerance!r}")):
        _demos().trim_rest(tolerance)
