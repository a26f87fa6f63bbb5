"""Loading demonstrations: folders of .csv/.txt files, numbered files, lists of arrays."""

from __future__ import annotations

import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mixip import Agent, DataError, DemonstrationSet, load_demonstrations
from mixip.loading import read_demonstration_file

AGENTS = (Agent("leader", 6), Agent("follower", 6))
SMALL = (Agent("a", 2), Agent("b", 1))
RECORDED = Path("/work/shared/data/coppelia_ur5_reach")
UR5 = (Agent("UR5l", 6), Agent("UR5c", 6))


def _write(path: Path, array: np.ndarray) -> Path:
    """Write ``array`` as .csv (comma) or .txt (whitespace), full precision."""
    sep = "," if path.suffix.lower() == ".csv" else " "
    path.write_text("".join(sep.join(repr(float(v)) for v in row) + "\n" for row in array))
    return path


def _array(n_steps: int, n_dofs: int = 3, offset: float = 0.0) -> np.ndarray:
    return offset + np.arange(n_steps * n_dofs, dtype=float).reshape(n_steps, n_dofs) / 7


def _exact(message: str) -> str:
    return f"^{re.escape(message)}$"


# ------------------------------------------------------------------------------ folders
def test_folder_of_csv_files_in_natural_order(tmp_path):
    # written out of order; lexicographic order would put demo_10 before demo_2
    for index, n_steps in ((10, 7), (2, 3), (1, 5), (11, 4)):
        _write(tmp_path / f"demo_{index}.csv", _array(n_steps, offset=index))
    demos = load_demonstrations(tmp_path, SMALL)
    assert isinstance(demos, DemonstrationSet)
    assert [Path(s.split("'")[1]).name for s in demos.sources] == [
        "demo_1.csv", "demo_2.csv", "demo_10.csv", "demo_11.csv"]
    assert demos.sources[0] == f"file '{tmp_path / 'demo_1.csv'}'"
    np.testing.assert_array_equal(demos.lengths, [5, 3, 7, 4])
    np.testing.assert_array_equal(demos[2], _array(7, offset=10))
    assert demos.agents == SMALL


def test_folder_given_as_string_and_ties_broken_by_name(tmp_path):
    _write(tmp_path / "demo_01.csv", _array(3))
    _write(tmp_path / "demo_1.csv", _array(4))
    demos = load_demonstrations(str(tmp_path), SMALL)
    assert [s.split("/")[-1] for s in demos.sources] == ["demo_01.csv'", "demo_1.csv'"]


def test_folder_of_whitespace_txt_files(tmp_path):
    (tmp_path / "a1.txt").write_text("1 2 3\n4\t5   6\n  7 8 9  \n")
    (tmp_path / "a2.txt").write_text("1e-3 -2.5E2 +3\n.5 5. 6\n")
    demos = load_demonstrations(tmp_path, SMALL)
    np.testing.assert_array_equal(demos[0], [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    np.testing.assert_array_equal(demos[1], [[1e-3, -250.0, 3.0], [0.5, 5.0, 6.0]])


def test_mixed_suffixes_and_other_files_ignored(tmp_path):
    _write(tmp_path / "d2.txt", _array(3))
    _write(tmp_path / "d1.CSV", _array(4))
    (tmp_path / "README.md").write_text("not data\n")
    (tmp_path / "notes.json").write_text("{}")
    (tmp_path / "d3.csv").mkdir()  # a folder, even if named like a data file
    demos = load_demonstrations(tmp_path, SMALL)
    assert [s.split("/")[-1] for s in demos.sources] == ["d1.CSV'", "d2.txt'"]
    np.testing.assert_array_equal(demos.lengths, [4, 3])


def test_comments_blank_lines_crlf_and_bom(tmp_path):
    (tmp_path / "a.csv").write_text("# recorded 2024\n\n1, 2, 3\n   \n# pause\n4,5,6\n\n")
    (tmp_path / "b.csv").write_bytes("\ufeff1,2,3\r\n4,5,6\r\n".encode())
    demos = load_demonstrations(tmp_path, SMALL)
    np.testing.assert_array_equal(demos[0], [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(demos[1], [[1, 2, 3], [4, 5, 6]])


@settings(max_examples=25, deadline=None)
@given(st.lists(hnp.arrays(np.float64, st.tuples(st.integers(2, 6), st.just(3)),
                           elements=st.floats(-1e300, 1e300, allow_subnormal=True)),
                min_size=2, max_size=4),
       st.sampled_from([".csv", ".txt"]))
def test_files_round_trip_exactly(arrays, suffix):
    with tempfile.TemporaryDirectory() as tmp:
        for i, arr in enumerate(arrays):
            _write(Path(tmp) / f"demo_{i}{suffix}", arr)
        demos = load_demonstrations(tmp, SMALL)
        assert len(demos) == len(arrays)
        for loaded, arr in zip(demos, arrays, strict=True):
            np.testing.assert_array_equal(loaded, arr)


def test_trim_rest_option(tmp_path):
    traj = np.vstack([np.zeros((3, 3)), _array(4, offset=1.0), np.full((2, 3), 2.0)])
    _write(tmp_path / "d1.csv", traj)
    _write(tmp_path / "d2.csv", traj)
    demos = load_demonstrations(tmp_path, SMALL, trim_rest=1e-9)
    np.testing.assert_array_equal(demos[0], traj[2:8])
    with pytest.raises(ValueError, match=_exact(
            "trim tolerance must be a finite number >= 0, got -1.0")):
        load_demonstrations(tmp_path, SMALL, trim_rest=-1.0)


def test_labels_with_a_folder(tmp_path):
    for i in range(3):
        _write(tmp_path / f"d{i}.txt", _array(3))
    demos = load_demonstrations(tmp_path, SMALL, labels=[1, 0, 1])
    np.testing.assert_array_equal(demos.labels, [1, 0, 1])
    with pytest.raises(ValueError, match=_exact(
            "expected 3 labels (one per demonstration), got shape (2,)")):
        load_demonstrations(tmp_path, SMALL, labels=[1, 0])


# ------------------------------------------------------------------- numbered naming
def test_numbered_files_as_in_the_thesis(tmp_path):
    for i in range(5):
        _write(tmp_path / f"jointAngles{i}.txt", _array(3 + i))
    _write(tmp_path / "other0.txt", _array(2))
    demos = load_demonstrations(tmp_path, SMALL, prefix="jointAngles", start_index=0, count=3)
    assert [s.split("/")[-1] for s in demos.sources] == [
        "jointAngles0.txt'", "jointAngles1.txt'", "jointAngles2.txt'"]
    np.testing.assert_array_equal(demos.lengths, [3, 4, 5])
    later = load_demonstrations(tmp_path, SMALL, prefix="jointAngles", start_index=3, count=2)
    np.testing.assert_array_equal(later.lengths, [6, 7])


def test_numbered_files_may_be_csv(tmp_path):
    _write(tmp_path / "run1.csv", _array(3))
    _write(tmp_path / "run2.txt", _array(4))
    demos = load_demonstrations(tmp_path, SMALL, prefix="run", start_index=1, count=2)
    np.testing.assert_array_equal(demos.lengths, [3, 4])


def test_missing_numbered_file(tmp_path):
    _write(tmp_path / "jointAngles0.txt", _array(3))
    _write(tmp_path / "jointAngles2.txt", _array(3))
    with pytest.raises(DataError, match=_exact(
            f"missing demonstration file 'jointAngles1.txt' (or .csv) in '{tmp_path}' "
            f"(files jointAngles0..jointAngles2 were asked for)")):
        load_demonstrations(tmp_path, SMALL, prefix="jointAngles", start_index=0, count=3)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"prefix": "p"}, "count is required with prefix (the number of numbered files)"),
    ({"prefix": "p", "count": 0},
     "count must be an integer >= 1 (the number of numbered files), got 0"),
    ({"prefix": "p", "count": 2.5},
     "count must be an integer >= 1 (the number of numbered files), got 2.5"),
    ({"prefix": "p", "count": 2, "start_index": -1},
     "start_index must be an integer >= 0, got -1"),
    ({"prefix": "p", "count": 2, "start_index": "0"},
     "start_index must be an integer >= 0, got '0'"),
    ({"count": 2}, "count is only used with prefix (the numbered files' name)"),
])
def test_numbered_naming_arguments_are_checked(tmp_path, kwargs, message):
    _write(tmp_path / "p0.txt", _array(3))
    _write(tmp_path / "p1.txt", _array(3))
    with pytest.raises(ValueError, match=_exact(message)):
        load_demonstrations(tmp_path, SMALL, **kwargs)


def test_one_numbered_file_loads(tmp_path):
    _write(tmp_path / "p0.txt", _array(3))
    assert len(load_demonstrations(tmp_path, SMALL, prefix="p", count=1)) == 1


# ------------------------------------------------------------------------ lists of arrays
def test_list_of_arrays():
    arrays = [_array(4), _array(6).tolist(), _array(2)]
    demos = load_demonstrations(arrays, SMALL, labels=[0, 1, 0])
    assert demos.sources == ("demonstration 0", "demonstration 1", "demonstration 2")
    np.testing.assert_array_equal(demos.lengths, [4, 6, 2])
    np.testing.assert_array_equal(demos[1], _array(6))
    np.testing.assert_array_equal(demos.labels, [0, 1, 0])
    assert not np.shares_memory(demos[0], arrays[0])
    from_generator = load_demonstrations((a for a in [_array(3), _array(3)]), SMALL)
    assert len(from_generator) == 2


def test_list_of_arrays_errors_name_the_demonstration():
    with pytest.raises(DataError, match=_exact(
            "demonstration 1 has 12 columns, but the agents a (2) + b (1) need 3")):
        load_demonstrations([_array(3), _array(3, 12)], SMALL)
    bad = _array(4)
    bad[2, 1] = np.nan
    with pytest.raises(DataError, match=_exact(
            "demonstration 0, row 3, column 2: value is nan (expected a finite number)")):
        load_demonstrations([bad, _array(3)], SMALL)


def test_one_array_is_not_a_list_of_demonstrations():
    with pytest.raises(DataError, match=_exact(
            "got one array of shape (5, 3); pass a list of demonstrations, each of shape "
            "(n_steps, n_dofs)")):
        load_demonstrations(_array(5), SMALL)
    with pytest.raises(DataError, match=_exact(
            "source must be a folder or a list of arrays, got int")):
        load_demonstrations(3, SMALL)


def test_prefix_needs_a_folder():
    with pytest.raises(ValueError, match=_exact(
            "prefix and count name numbered files; they need a folder as source")):
        load_demonstrations([_array(3), _array(3)], SMALL, prefix="p", count=2)


def test_demonstration_set_source():
    demos = load_demonstrations([_array(3), _array(4)], SMALL)
    assert load_demonstrations(demos, SMALL) is demos
    labelled = load_demonstrations(demos, SMALL, labels=[1, 0])
    np.testing.assert_array_equal(labelled.labels, [1, 0])
    assert demos.labels is None
    trimmed = load_demonstrations(demos, SMALL, trim_rest=0.0)
    np.testing.assert_array_equal(trimmed.lengths, [3, 4])
    with pytest.raises(DataError, match=_exact(
            "the DemonstrationSet has the agents a (2) + b (1), expected a (1) + b (2)")):
        load_demonstrations(demos, [Agent("a", 1), Agent("b", 2)])


def test_bad_agents():
    with pytest.raises(ValueError, match=_exact("an interaction needs at least 2 agents, got 1")):
        load_demonstrations([_array(3), _array(3)], [Agent("a", 3)])


# --------------------------------------------------------------------- folder errors
def test_missing_folder(tmp_path):
    missing = tmp_path / "nowhere"
    with pytest.raises(DataError, match=_exact(
            f"demonstration folder '{missing}' does not exist")):
        load_demonstrations(missing, SMALL)


def test_file_instead_of_folder(tmp_path):
    path = _write(tmp_path / "demo.csv", _array(3))
    with pytest.raises(DataError, match=_exact(
            f"'{path}' is not a folder (expected a folder of .txt/.csv files)")):
        load_demonstrations(path, SMALL)


@pytest.mark.parametrize("other_files", [(), ("README.md", "data.json")])
def test_folder_without_data_files(tmp_path, other_files):
    for name in other_files:
        (tmp_path / name).write_text("x")
    with pytest.raises(DataError, match=_exact(f"no .txt or .csv files in folder '{tmp_path}'")):
        load_demonstrations(tmp_path, SMALL)


def test_folder_with_one_file(tmp_path):
    _write(tmp_path / "only.csv", _array(3))
    demos = load_demonstrations(tmp_path, SMALL)
    assert len(demos) == 1 and demos.sources == (f"file '{tmp_path / 'only.csv'}'",)


# ---------------------------------------------------------------------- file errors
def _load_with_bad(tmp_path: Path, name: str, content: str | bytes,
                   agents=SMALL) -> tuple[Path, pytest.ExceptionInfo]:
    _write(tmp_path / "a_good.csv", _array(3))
    bad = tmp_path / name
    if isinstance(content, bytes):
        bad.write_bytes(content)
    else:
        bad.write_text(content)
    with pytest.raises(DataError) as info:
        load_demonstrations(tmp_path, agents)
    return bad, info


def test_ragged_row_names_file_and_row(tmp_path):
    bad, info = _load_with_bad(tmp_path, "b.csv", "# header comment\n1,2,3\n\n4,5,6\n7,8\n")
    assert str(info.value) == (f"file '{bad}', row 5: expected 3 values (as in the first "
                               f"row), got 2")


def test_too_many_values_in_a_row(tmp_path):
    bad, info = _load_with_bad(tmp_path, "b.txt", "1 2 3\n4 5 6 7\n")
    assert str(info.value) == (f"file '{bad}', row 2: expected 3 values (as in the first "
                               f"row), got 4")


@pytest.mark.parametrize(("name", "content", "message"), [
    ("b.csv", "1,2,3\n4,abc,6\n", "row 2, column 2: cannot read 'abc' as a number"),
    ("b.csv", "x,y,z\n1,2,3\n4,5,6\n", "row 1, column 1: cannot read 'x' as a number"),
    ("b.csv", "1,2,3,\n4,5,6,\n",
     "row 1, column 4: empty value (expected a number; a trailing or doubled comma?)"),
    ("b.csv", "1,,3\n4,5,6\n",
     "row 1, column 2: empty value (expected a number; a trailing or doubled comma?)"),
    ("b.csv", "1;2;3\n4;5;6\n",
     "row 1, column 1: cannot read '1;2;3' as a number (.csv files are comma separated)"),
    ("b.csv", "1 2 3\n4 5 6\n",
     "row 1, column 1: cannot read '1 2 3' as a number (.csv files are comma separated)"),
    ("b.txt", "1,2,3\n4,5,6\n", "row 1, column 1: cannot read '1,2,3' as a number (.txt "
                                "files are whitespace separated; name comma separated "
                                "files .csv)"),
    ("b.txt", "1 2 3\n1_0 5 6\n", "row 2, column 1: cannot read '1_0' as a number"),
    ("b.txt", "1 2 3\n4 5 0x10\n", "row 2, column 3: cannot read '0x10' as a number"),
])
def test_non_numeric_value_names_file_row_and_column(tmp_path, name, content, message):
    bad, info = _load_with_bad(tmp_path, name, content)
    assert str(info.value) == f"file '{bad}', {message}"


@pytest.mark.parametrize(("token", "shown"), [
    ("nan", "nan"), ("NaN", "nan"), ("inf", "inf"), ("-inf", "-inf"),
    ("Infinity", "inf"), ("1e999", "inf"), ("-1e400", "-inf"),
])
def test_non_finite_value_names_file_row_and_column(tmp_path, token, shown):
    bad, info = _load_with_bad(tmp_path, "b.csv",
                               f"1,2,3\n# comment\n\n4,5,{token}\n{token},0,0\n")
    assert str(info.value) == (f"file '{bad}', row 4, column 3: value is {shown} "
                               f"(expected a finite number)")


def test_column_count_not_matching_the_agents(tmp_path):
    _write(tmp_path / "d1.csv", _array(3, 12))
    bad = _write(tmp_path / "d2.csv", _array(3, 11))
    with pytest.raises(DataError, match=_exact(
            f"file '{bad}' has 11 columns, but the agents leader (6) + follower (6) "
            f"need 12")):
        load_demonstrations(tmp_path, AGENTS)


@pytest.mark.parametrize("content", ["", "\n\n   \n", "# only a comment\n# another\n"])
def test_empty_file(tmp_path, content):
    bad, info = _load_with_bad(tmp_path, "b.txt", content)
    assert str(info.value) == f"file '{bad}' is empty (no data rows)"


def test_file_with_one_row(tmp_path):
    bad, info = _load_with_bad(tmp_path, "b.csv", "1,2,3\n")
    assert str(info.value) == f"file '{bad}' has 1 row; a demonstration needs >= 2"


def test_binary_file(tmp_path):
    bad, info = _load_with_bad(tmp_path, "b.txt", bytes(range(128, 256)))
    assert str(info.value) == f"file '{bad}' is not a text file (invalid start byte)"


def test_read_demonstration_file_errors(tmp_path):
    missing = tmp_path / "gone.csv"
    with pytest.raises(FileNotFoundError, match=_exact(
            f"demonstration file '{missing}' does not exist")):
        read_demonstration_file(missing)
    with pytest.raises(DataError, match=f"^file '{re.escape(str(tmp_path))}' cannot be read"):
        read_demonstration_file(tmp_path)
    np.testing.assert_array_equal(read_demonstration_file(
        _write(tmp_path / "x.csv", _array(2, 4))), _array(2, 4))


# --------------------------------------------------------------------- recorded data
@pytest.fixture(scope="module")
def recorded_folder(tmp_path_factory) -> Path:
    """The first 10 recorded CoppeliaSim UR5 reaching demonstrations, in a folder."""
    if not RECORDED.is_dir():
        pytest.skip(f"recorded data not available at {RECORDED}")
    files = sorted(RECORDED.glob("demo_*.csv"))[:10]
    if len(files) < 10:
        pytest.skip(f"recorded data not available at {RECORDED} (fewer than 10 files)")
    folder = tmp_path_factory.mktemp("ur5")
    for f in files:
        shutil.copy(f, folder / f.name)
    return folder


def test_recorded_ur5_data(recorded_folder):
    demos = load_demonstrations(recorded_folder, UR5)
    assert len(demos) == 10
    assert demos.n_dofs == 12
    assert [s.split("/")[-1] for s in demos.sources] == [
        f"demo_{i:03d}.csv'" for i in range(10)]
    assert demos.columns("UR5l") == slice(0, 6)
    assert demos.columns("UR5c") == slice(6, 12)
    assert np.all(demos.lengths > 100)
    for traj in demos:
        assert np.all(np.isfinite(traj))
        assert np.all(np.abs(traj) < 2 * np.pi + 0.5)  # joint angles in radians
    np.testing.assert_array_equal(
        demos[0], read_demonstration_file(recorded_folder / "demo_000.csv"))


def test_recorded_ur5_data_trim_rest(recorded_folder):
    demos = load_demonstrations(recorded_folder, UR5)
    tol = 1e-3
    trimmed = load_demonstrations(recorded_folder, UR5, trim_rest=tol)
    assert np.all(trimmed.lengths <= demos.lengths)
    for raw, cut in zip(demos, trimmed, strict=True):
        starts_at_rest = np.all(np.abs(raw[1] - raw[0]) <= tol)
        if starts_at_rest:
            assert len(cut) < len(raw)
        # a contiguous window; what was dropped at either end was at rest
        n = len(cut)
        starts = [i for i in range(len(raw) - n + 1) if np.array_equal(raw[i:i + n], cut)]
        assert starts
        first = starts[0]
        assert np.all(np.abs(raw[:first] - raw[0]) <= tol)
        assert np.all(np.abs(raw[first + len(cut):] - raw[-1]) <= tol)
    assert np.sum(trimmed.lengths) < np.sum(demos.lengths)
    assert sum(np.all(np.abs(r[1] - r[0]) <= tol) for r in demos) >= 5  # most start at rest
