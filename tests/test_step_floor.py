"""benchmarks/step_floor.py: its floor computes the session's command, and it reports."""

import importlib.util
import re
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "step_floor.py"


def test_the_floor_is_the_sessions_command_and_every_case_is_timed(capsys):
    spec = importlib.util.spec_from_file_location("mixip_step_floor", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        # main checks the floor's commands against session.step's (rtol 1e-10) first
        assert module.main(["--rounds", "1", "--calls", "20"]) == 0
    finally:
        sys.modules.pop(spec.name, None)
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == ["dense", "step", "floor"]
    for line in lines:
        assert re.search(r"\d+\.\d us +dense / \w+ +\d+\.\d\dx", line), line
