"""benchmarks/step_floor.py: its floor computes the session's command, and it reports."""

import re

from conftest import benchmark_script


def test_the_floor_is_the_sessions_command_and_every_case_is_timed(capsys):
    with benchmark_script("step_floor") as module:
        # main checks the floor's commands against session.step's (rtol 1e-10) first
        assert module.main(["--rounds", "1", "--calls", "20"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == ["dense", "step", "floor"]
    for line in lines:
        assert re.search(r"\d+\.\d us +dense / \w+ +\d+\.\d\dx", line), line
