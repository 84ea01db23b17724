"""The simulated Panda's joint controller: with ki = 0 the PD MatrixGain + InverseDynamics
gives the torques of Drake's InverseDynamicsController, without its integral states."""

import gc

import numpy as np
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import PassThrough

from uadt_drake.config import load_scenario
from uadt_drake.station import add_joint_controller, make_controller_plant


def _controller(scenario, plant):
    builder = DiagramBuilder()
    x, x_d = (builder.AddNamedSystem(name, PassThrough(14)) for name in ("x", "x_d"))
    torque = builder.AddNamedSystem("torque", PassThrough(7))
    add_joint_controller(builder, scenario, plant, x.get_output_port(), x_d.get_output_port(),
                         torque.get_input_port())
    builder.ExportInput(x.get_input_port(), "x")
    builder.ExportInput(x_d.get_input_port(), "x_d")
    builder.ExportOutput(torque.get_output_port(), "u")
    return builder.Build()


def test_pd_inverse_dynamics_matches_the_drake_controller_without_states():
    scenario = load_scenario("default")
    assert scenario.panda.ki == 0.0
    diagram = _controller(scenario, make_controller_plant())   # the plant is dropped here
    gc.collect()
    plant = make_controller_plant()
    n = 7
    reference = InverseDynamicsController(plant, np.full(n, scenario.panda.kp), np.zeros(n),
                                          np.full(n, scenario.panda.kd), False)
    context, reference_context = diagram.CreateDefaultContext(), reference.CreateDefaultContext()
    assert context.num_continuous_states() == 0 and reference_context.num_continuous_states() == n
    rng = np.random.default_rng(7)
    for _ in range(5):
        x, x_d = rng.uniform(-1.0, 1.0, 14), rng.uniform(-1.0, 1.0, 14)
        diagram.GetInputPort("x").FixValue(context, x)
        diagram.GetInputPort("x_d").FixValue(context, x_d)
        reference.get_input_port_estimated_state().FixValue(reference_context, x)
        reference.get_input_port_desired_state().FixValue(reference_context, x_d)
        u = diagram.GetOutputPort("u").Eval(context)
        u_reference = reference.get_output_port_control().Eval(reference_context)
        assert np.linalg.norm(u_reference) > 1.0
        np.testing.assert_allclose(u, u_reference, rtol=1e-12, atol=1e-9)


def test_with_ki_the_drake_controller_is_used():
    scenario = load_scenario("default")
    scenario.panda.ki = 5.0
    assert _controller(scenario, make_controller_plant()).CreateDefaultContext().num_continuous_states() == 7
