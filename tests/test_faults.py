"""The fault-injection suite: one closed-loop run per fault class (see uadt_drake/validation/faults.py).

Each row injects its fault on the real path (LCM messages, the sim driver's status, virtual
CAN against the simulated EPOS4, a pty for the pedals' serial line) into the Diagram running
the simulated Panda, and checks on the simulated arm: detected and logged; the tool below
1 mm/s within 20 ms of detection; the RCM error within 0.5 mm; still while the pedals stay
down after the fault clears; moving again only after a fresh press. Limit rows check that
the arm slows within its acceleration limits and stops at the limit."""

import pytest

from uadt_drake.cli import main
from uadt_drake.validation.faults import FAULTS


@pytest.mark.parametrize("name", list(FAULTS))
def test_fault_is_survived(name):
    result = FAULTS[name]()
    failed = [check for check, ok in result.checks.items() if not ok]
    assert result.survived, f"{name}: {failed}"
    assert len(result.checks) >= 3


def test_faults_command_prints_the_table(capsys):
    assert main(["faults", "haptic_stale", "pedal_stale"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:2] == ["fault", "injected"] and "motion stopped at" in out[0] and "survived" in out[0]
    assert out[1].startswith("haptic stale") and out[1].rstrip().endswith("yes")
    assert out[-1] == "2 survived, 0 failed"


def test_faults_command_rejects_an_unknown_fault(capsys):
    assert main(["faults", "meteor_strike"]) == 2
    assert "unknown fault meteor_strike; allowed: haptic_stale" in capsys.readouterr().err
