"""The framework-cost benchmark (``bench --framework``): its mirror of the controller chain is
the chain the tick benchmark measures, and the command runs as a user runs it."""

import math
import subprocess
import sys
import time

from pydrake.systems.framework import DiagramBuilder, PortDataType

from uadt_drake.station import make_controller_plant
from uadt_drake.teleop import add_teleop_controller
from uadt_drake.validation import bench
from uadt_drake.validation.framework_cost import MIRROR, STRUCTURES, mirror_chain, run_framework_cost


# The chain's blocks (the joint positions' source is not one of them; the first test holds
# these names to the real chain's).
NAMES = {block.name for block in MIRROR}


def _ports(system, count, get):
    return [(get(system, i).get_name(), get(system, i).get_data_type() == PortDataType.kVectorValued,
             get(system, i).size()) for i in range(count)]


def _shape(system):
    """A block's input and output ports (name, vector-valued, size) and discrete state sizes."""
    context = system.CreateDefaultContext()
    return (_ports(system, system.num_input_ports(), lambda s, i: s.get_input_port(i)),
            _ports(system, system.num_output_ports(), lambda s, i: s.get_output_port(i)),
            [context.get_discrete_state(i).size() for i in range(context.num_discrete_state_groups())])


def _connections(builder):
    return sorted((f"{out_system.get_name()}.{out_system.get_output_port(o).get_name()}",
                   f"{in_system.get_name()}.{in_system.get_input_port(i).get_name()}")
                  for (in_system, i), (out_system, o) in builder.connection_map().items()
                  if out_system.get_name() in NAMES)


def test_the_mirror_has_the_benchmarked_chains_blocks_ports_states_and_connections():
    real_builder = DiagramBuilder()
    add_teleop_controller(real_builder, bench.bench_scenario("default"), make_controller_plant())
    real = {system.get_name(): system for system in real_builder.GetSystems()}
    mirror_builder = DiagramBuilder()
    mirror = mirror_chain(mirror_builder)
    assert sorted(mirror) == sorted(real)
    for name, system in mirror.items():
        assert _shape(system) == _shape(real[name]), name
    assert _connections(mirror_builder) == _connections(real_builder)


def test_each_structure_builds_and_simulates_and_is_reported_against_the_floor():
    results = run_framework_cost(0.02, wall_clock=True)
    assert results["unit"] == "s"
    assert results["floor_median"] > 0
    for name in STRUCTURES:
        assert math.isfinite(results[f"{name}_median"]) and results[f"{name}_median"] > 0, name
        assert results[f"{name}_over_floor"] == results[f"{name}_median"] / results["floor_median"]


def test_the_calls_a_block_makes_are_each_counted():
    """Counted in instructions (where the kernel grants the counter; they hardly vary), each
    pydrake call costs something, and an output whose Python calc runs costs more than one
    found cached."""
    from uadt_drake.realtime import instruction_counter
    from uadt_drake.validation.framework_cost import call_costs

    clock = instruction_counter()
    costs = call_costs(clock or time.perf_counter, repeats=500)
    assert {"vector_eval", "rigid_transform_eval", "matrix34_as_floats", "set_from_vector", "get_time", "has_value",
            "cached_output_eval", "recomputed_output_eval"} <= set(costs)
    assert all(math.isfinite(cost) for cost in costs.values()), costs
    if clock is not None:
        assert all(cost > 0 for cost in costs.values()), costs
        assert costs["recomputed_output_eval"] > costs["cached_output_eval"], costs


def test_bench_framework_from_the_command_line(tmp_path):
    out = tmp_path / "framework.json"
    run = subprocess.run([sys.executable, "-m", "uadt_drake.cli", "bench", "--framework", "--duration", "0.05",
                          "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    for key in ("floor_median", "mirror_over_floor", "bundled_over_floor", "vector_system_over_floor",
                "call_vector_eval", "call_recomputed_output_eval"):
        assert f"{key}: " in run.stdout, run.stdout
    assert out.exists()


def test_each_structure_computes_the_floors_kinematics_every_tick(monkeypatch):
    """The premise of ``*_over_floor`` as a lower bound: every tick of every structure makes the
    floor's Drake calls once."""
    from pydrake.systems.analysis import Simulator

    from uadt_drake.validation import framework_cost

    calls = []
    kinematics = framework_cost._Kinematics.__call__
    monkeypatch.setattr(framework_cost._Kinematics, "__call__",
                        lambda self, *args: calls.append(1) or kinematics(self, *args))
    for name, build in STRUCTURES.items():
        builder = DiagramBuilder()
        build(builder, framework_cost.joint_positions(builder))
        simulator = Simulator(builder.Build())
        simulator.Initialize()
        calls.clear()
        simulator.AdvanceTo(0.1)
        assert len(calls) == 100, (name, len(calls))
