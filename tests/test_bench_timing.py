"""The benchmarks' timer: how many calls a median costs."""

import time

from mixip.bench import median_time


def test_a_call_long_enough_to_size_the_loop_is_the_first_run():
    """A call of 20 ms against ``min_time / 5 = 10 ms``: three runs are three calls."""
    calls = []

    def slow():
        calls.append(None)
        time.sleep(0.02)

    seconds = median_time(slow, repeats=3, min_time=0.05)
    assert len(calls) == 3
    assert seconds >= 0.02


def test_a_short_call_is_repeated_in_a_loop_of_doubling_length():
    """Sizing runs 1, 2, 4, ..., n calls; then each of the 5 runs is a loop of n calls."""
    calls = []

    def fast():
        calls.append(None)

    seconds = median_time(fast, repeats=5, min_time=0.05)
    n, rest = divmod(len(calls) + 1, 7)          # (1 + 2 + ... + n) + 5 n = 7 n - 1
    assert rest == 0 and n > 1 and n & (n - 1) == 0
    assert 0.0 < seconds < 1e-3
