"""Tests for PedalGate: motion passes only while both pedals are pressed (pedal == 1)."""

import numpy as np
import pytest

from uadt_drake.systems.pedal_gate import PedalGate

V_IN = np.array([0.1, -0.2, 0.3, 0.004, -0.005, 0.006])   # [w; v], distinct values


def gated(V_in, pedal, gate=None, context=None):
    gate = gate or PedalGate()
    context = context or gate.CreateDefaultContext()
    gate.GetInputPort("V_in").FixValue(context, np.asarray(V_in, dtype=float))
    gate.GetInputPort("pedal").FixValue(context, np.array([pedal], dtype=float))
    return np.array(gate.GetOutputPort("V_in_gated").Eval(context))


def test_ports():
    gate = PedalGate()
    assert gate.GetInputPort("V_in").size() == 6
    assert gate.GetInputPort("pedal").size() == 1
    assert gate.GetOutputPort("V_in_gated").size() == 6
    assert gate.GetOutputPort("enabled").size() == 1


def enabled(pedal, V_in=V_IN):
    gate = PedalGate()
    context = gate.CreateDefaultContext()
    gate.GetInputPort("V_in").FixValue(context, np.asarray(V_in, dtype=float))
    gate.GetInputPort("pedal").FixValue(context, np.array([pedal], dtype=float))
    return gate.GetOutputPort("enabled").Eval(context)[0]


def test_enabled_is_one_exactly_when_pressed():
    assert enabled(1.0) == 1.0


@pytest.mark.parametrize("pedal", [0.0, 0.5, 0.999, 2.0, float("nan")])
def test_enabled_is_zero_when_released(pedal):
    assert enabled(pedal) == 0.0


def test_passes_exactly_when_pressed():
    np.testing.assert_array_equal(gated(V_IN, 1.0), V_IN)


@pytest.mark.parametrize("pedal", [0.0, 0.5, 0.999, 1.0 + 1e-9, 2.0, -1.0, float("nan"),
                                   float("inf")])
def test_closed_unless_pedal_is_exactly_one(pedal):
    np.testing.assert_array_equal(gated(V_IN, pedal), np.zeros(6))


@pytest.mark.parametrize("index", range(6))
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_twist_is_never_passed(index, bad):
    V_in = V_IN.copy()
    V_in[index] = bad
    out = gated(V_in, 1.0)
    np.testing.assert_array_equal(out, np.zeros(6))


def test_gate_reopens_and_closes_with_the_pedal():
    # The same context, the pedal toggled: no latching, no stale cached output.
    gate = PedalGate()
    context = gate.CreateDefaultContext()
    sequence = [(1.0, V_IN), (0.0, np.zeros(6)), (1.0, V_IN), (0.5, np.zeros(6)), (1.0, V_IN)]
    for pedal, expected in sequence:
        np.testing.assert_array_equal(gated(V_IN, pedal, gate, context), expected)


def test_follows_a_changing_twist_while_pressed():
    gate = PedalGate()
    context = gate.CreateDefaultContext()
    np.testing.assert_array_equal(gated(V_IN, 1.0, gate, context), V_IN)
    np.testing.assert_array_equal(gated(-2 * V_IN, 1.0, gate, context), -2 * V_IN)
