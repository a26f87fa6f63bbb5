"""Smoke test of benchmarks/runtime.py: each measurement on a few packets and faults."""

import pytest
from conftest import benchmark_script

pytest.importorskip("mcap", reason="mcap is not installed (pip install 'mixip[sensors]')")


@pytest.fixture(scope="module")
def bench():
    with benchmark_script("runtime") as module:
        yield module


@pytest.mark.parametrize("fmt", ["binary", "json"])
def test_every_bad_datagram_is_counted_and_none_crashes(bench, fmt):
    out = bench.bench_fuzz(300, fmt)
    assert out["crashed"] == 0
    assert out["received"] >= 300
    stats = out["stats"]
    assert stats["delivered"] + stats["malformed"] + stats["duplicate"] + stats[
        "out_of_order"] + stats["untracked"] + stats["overflow"] + stats["ignored"] == stats[
        "received"]


def test_every_injected_fault_recovers(bench):
    out = bench.bench_faults(10, lambda _msg: None)
    assert out["not_recovered"] == 0
    by = out["by_fault"]
    assert by["protective_stop"]["reported"] == by["protective_stop"]["injected"] == 2
    assert by["program_stop"]["reasons"] == ["the servo program is not running"]
    assert all(row["recovered"] == row["injected"] for row in by.values())
