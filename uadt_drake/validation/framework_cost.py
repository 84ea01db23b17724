"""``uadt-drake bench --framework``: what pydrake's framework alone costs the controller tick.

The tick's goal (``bench``: tick over floor <= 10) leaves room for the blocks' work only if
the framework's share (Python callbacks called from C++, ``Eval`` of ports and cache
entries, state reads and writes, the Simulator's step) is well under it. This module
measures that share, in user-space instructions per 1 kHz tick (``bench.instruction_counter``;
the wall clock where the kernel refuses the counter), for three structures of the same nine
components, each block a LeafSystem whose bodies do no work (a constant out, one read of
each input that the real block reads):

- ``mirror``: the controller chain as ``teleop.add_teleop_controller`` wires it for the
  benchmark: the same blocks, ports (names, sizes, RigidTransform poses), discrete state
  groups, cache entries, periodic updates, state-backed outputs and connections
  (``MIRROR``; ``tests/test_framework_cost.py`` holds it to the real chain's ports and
  states);
- ``bundled``: one on-demand output per block carrying all of its values (a Python tuple),
  each block reading each of its upstream blocks once;
- ``vector_system``: each block a pydrake ``VectorSystem``, its inputs gathered into one
  vector by C++ ``Multiplexer`` / ``Demultiplexer`` (poses as 3x4 matrices), so the port
  evaluations are C++ and the block's Python is one callback.

``call_*``: what one pydrake call that a block makes each tick costs (``call_costs``: an input's
``Eval``, a pose's 3x4 matrix as floats, an output written, the time read, an output found
cached and one recomputed, its Python calc called from C++), the unit the structures add up.

Each is reported against the floor (``bench.floor_times``: forward kinematics of tip and
flange and the flange Jacobian from Python), which every structure's kinematics block also
calls, so ``*_over_floor`` of a structure is a lower bound of its tick over floor: the real
blocks' arithmetic and checks come on top.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.math import RigidTransform
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem, ValueProducer, VectorSystem
from pydrake.systems.primitives import Demultiplexer, Multiplexer, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from uadt_drake.station import EE_FRAME, TIP_FRAME, make_controller_plant

POSE, JACOBIAN = "pose", "jacobian"
"""Abstract port kinds: a RigidTransform, the 6 x 7 Jacobian (an ndarray)."""
PERIOD = 0.001
Q0 = (0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8)
SPAN = 100.0


def joint_positions(builder):
    """The joint positions every structure's kinematics reads: moving, so that each tick
    computes the kinematics again, as the recorded ones of ``bench``'s harness do (from a
    C++ TrajectorySource too); ``SPAN`` s long."""
    q0 = np.array(Q0)
    knots = np.column_stack([q0, q0 + 0.1])
    return builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold([0.0, SPAN], knots))).get_output_port()


@dataclasses.dataclass(frozen=True)
class Block:
    """One block of ``MIRROR``, as the real one is declared.

    - ``inputs``: (name, size, or POSE / JACOBIAN).
    - ``state``: the discrete state groups' sizes.
    - ``cache``: the inputs a cache entry reads (None: no cache entry); it also reads the
      first state group when ``cache_reads_state``.
    - ``update``: the inputs the periodic update reads (None: no update); it reads the cache
      when there is one and ``update_reads_cache``, reads the state groups
      ``update_reads_state`` and writes the groups ``update_writes``.
    - ``outputs``: (name, size or POSE / JACOBIAN, source): source ``("state", i)`` is a
      state-backed output (a copy in C++); otherwise the calc reads, in order, each of
      ``source``: ``"cache"`` the cache entry, ``"xd:i"`` state group i, ``"time"`` the
      time (the scripted sources), an input's name that input."""
    name: str
    inputs: tuple = ()
    state: tuple = ()
    cache: tuple | None = None
    cache_reads_state: bool = False
    update: tuple | None = None
    update_reads_cache: bool = False
    update_reads_state: tuple = ()
    update_writes: tuple = ()
    outputs: tuple = ()
    optional: tuple = ()
    """Inputs that the cache entry checks with HasValue (and reads if connected), as the real
    block does each step (unconnected in the benchmark's chain)."""


MIRROR = (
    Block("haptic_source", outputs=(("V_in", 6, ("time",)), ("gripper_opening", 1, ("time",)))),
    Block("pedal_source", outputs=(("pedal", 1, ("time",)),)),
    Block("pedal_gate",
          inputs=(("V_in", 6), ("pedal", 1), ("haptic_status", 2), ("pedal_status", 2), ("robot_status", 1),
                  ("gripper_status", 3)),
          optional=("haptic_status", "pedal_status", "robot_status", "gripper_status"),
          state=(4, 2, 6), cache=("pedal", "V_in"), cache_reads_state=True,
          update=(), update_reads_cache=True, update_reads_state=(0, 1), update_writes=(2,),
          outputs=(("V_in_gated", 6, ("cache", "xd:2")), ("enabled", 1, ("cache",)),
                   ("safety_state", 4, ("state", 0)))),
    Block("tool_kinematics", inputs=(("q", 7),), cache=("q",),
          outputs=(("X_WF", POSE, ("cache",)), ("X_WE", POSE, ("cache",)), ("J_WE_E", JACOBIAN, ("cache",)))),
    # (The mapper checks its rcm_distance input only when it latches: not a per-tick read.)
    Block("rcm_mapper", inputs=(("V_in", 6), ("X_WF", POSE), ("enabled", 1), ("rcm_distance", 1)),
          state=(3, 1), cache=("X_WF",), cache_reads_state=True,
          update=("enabled",), update_reads_state=(1,),
          outputs=(("V_WC_C", 6, ("enabled", "xd:1", "cache", "V_in")), ("X_WC", POSE, ("cache",)),
                   ("p_W_rcm", 3, ("state", 0)), ("rcm_latched", 1, ("state", 1)), ("rcm_error", 1, ("cache",)))),
    Block("lumen_fixture", inputs=(("V_WC_C", 6), ("X_WC", POSE), ("X_WF", POSE)), cache=("X_WF", "V_WC_C", "X_WC"),
          outputs=(("V_WC_C_admissible", 6, ("cache",)), ("fixture_status", 3, ("cache",)))),
    Block("ee_twist_transform", inputs=(("V_WC_C", 6), ("X_WC", POSE), ("X_WE", POSE)),
          outputs=(("V_WE_E", 6, ("V_WC_C", "X_WC", "X_WE")),)),
    Block("cartesian_velocity_controller", inputs=(("V_WE_E", 6), ("q", 7), ("J_WE_E", JACOBIAN)),
          state=(7, 7, 6, 1, 1, 1), update=("q", "J_WE_E", "V_WE_E"), update_reads_state=(0, 1),
          update_writes=(0, 1, 2, 3, 4, 5),
          outputs=(("v_commanded", 7, ("state", 0)), ("V_WE_E_used", 6, ("state", 2)),
                   ("diff_ik_status", 1, ("state", 3)), ("twist_scaling", 1, ("state", 4)), ("limit", 1, ("state", 5)))),
    Block("gripper_controller", inputs=(("gripper_opening", 1),), state=(1,),
          outputs=(("jaw_position_desired", 1, ("state", 0)),)),
)
"""The benchmark's controller chain (``bench.controller_tick_times``), block by block. The
gripper controller's 100 Hz update is left out (a tenth of a callback a tick)."""

MIRROR_CONNECTIONS = (
    ("haptic_source.V_in", "pedal_gate.V_in"), ("pedal_source.pedal", "pedal_gate.pedal"),
    ("pedal_gate.V_in_gated", "rcm_mapper.V_in"), ("pedal_gate.enabled", "rcm_mapper.enabled"),
    ("tool_kinematics.X_WF", "rcm_mapper.X_WF"), ("rcm_mapper.V_WC_C", "lumen_fixture.V_WC_C"),
    ("rcm_mapper.X_WC", "lumen_fixture.X_WC"), ("tool_kinematics.X_WF", "lumen_fixture.X_WF"),
    ("lumen_fixture.V_WC_C_admissible", "ee_twist_transform.V_WC_C"), ("rcm_mapper.X_WC", "ee_twist_transform.X_WC"),
    ("tool_kinematics.X_WE", "ee_twist_transform.X_WE"), ("ee_twist_transform.V_WE_E", "cartesian_velocity_controller.V_WE_E"),
    ("tool_kinematics.J_WE_E", "cartesian_velocity_controller.J_WE_E"),
    ("haptic_source.gripper_opening", "gripper_controller.gripper_opening"),
)
"""The chain's connections (the recorded joint positions go to both ``q`` inputs)."""


class _Kinematics:
    """The floor's calls, shared by every structure's kinematics block."""

    def __init__(self):
        self.plant = make_controller_plant()
        self.frame_F, self.frame_E = self.plant.GetFrameByName(TIP_FRAME), self.plant.GetFrameByName(EE_FRAME)
        self.world, self.origin = self.plant.world_frame(), np.zeros(3)

    def __call__(self, plant_context, q):
        self.plant.SetPositions(plant_context, q)
        return (self.frame_F.CalcPoseInWorld(plant_context), self.frame_E.CalcPoseInWorld(plant_context),
                self.plant.CalcJacobianSpatialVelocity(plant_context, JacobianWrtVariable.kV, self.frame_E,
                                                       self.origin, self.world, self.frame_E))


def _model(kind):
    if kind == POSE:
        return AbstractValue.Make(RigidTransform())
    return AbstractValue.Make(np.zeros((6, 7)))


class _MirrorBlock(LeafSystem):
    """A ``Block``'s ports, states, cache entry and update, with bodies that only read."""

    def __init__(self, block: Block, kinematics: _Kinematics | None = None):
        super().__init__()
        self._block, self._kinematics = block, kinematics
        self._in = {}
        for name, kind in block.inputs:
            self._in[name] = (self.DeclareVectorInputPort(name, kind) if isinstance(kind, int)
                              else self.DeclareAbstractInputPort(name, _model(kind)))
        self._state = [self.DeclareDiscreteState(size) for size in block.state]
        self._cache = None
        if block.cache is not None:
            allocate = ((lambda: Value[object]([None, None, None, kinematics.plant.CreateDefaultContext()]))
                        if kinematics is not None else (lambda: Value[object](None)))
            tickets = {self.input_port_ticket(self._in[name].get_index()) for name in block.cache}
            if block.cache_reads_state:
                tickets.add(self.xd_ticket())
            self._cache = self.DeclareCacheEntry(
                description="cache", value_producer=ValueProducer(allocate=allocate, calc=self._calc_cache),
                prerequisites_of_calc=tickets)
        if block.update is not None:
            self.DeclarePeriodicDiscreteUpdateEvent(PERIOD, 0.0, self._update)
        for name, kind, source in block.outputs:
            if source[0] == "state":
                self.DeclareStateOutputPort(name, self._state[source[1]])
                continue
            calc = self._output_calc(name, kind, source)
            tickets = {self._ticket(s) for s in source}
            if isinstance(kind, int):
                self.DeclareVectorOutputPort(name, kind, calc, prerequisites_of_calc=tickets)
            else:
                self.DeclareAbstractOutputPort(name, lambda kind=kind: _model(kind), calc, prerequisites_of_calc=tickets)

    def _ticket(self, source):
        if source == "time":
            return self.time_ticket()
        if source == "cache":
            return self._cache.ticket()
        if source.startswith("xd:"):
            return self.discrete_state_ticket(self._state[int(source[3:])])
        return self.input_port_ticket(self._in[source].get_index())

    def _read(self, context, name):
        value = self._in[name].Eval(context)
        return value.GetAsMatrix34().tolist() if isinstance(value, RigidTransform) else value

    def _check_optional(self, context):
        for name in self._block.optional:
            if self._in[name].HasValue(context):
                self._in[name].Eval(context)

    def _calc_cache(self, context, value):
        if self._kinematics is not None:
            poses = value.get_mutable_value()
            poses[:3] = self._kinematics(poses[3], self._in["q"].Eval(context))
            return
        reads = [self._read(context, name) for name in self._block.cache]
        if self._block.cache_reads_state:
            reads.append(context.get_discrete_state(self._state[0]).value().tolist())
        self._check_optional(context)
        value.set_value(reads)

    def _output_calc(self, name, kind, source):
        kinematics = _KINEMATICS_OUTPUTS.get(name) if self._kinematics is not None else None

        def calc(context, output):
            cached = None
            for s in source:
                if s == "time":
                    context.get_time()
                elif s == "cache":
                    cached = self._cache.Eval(context)
                elif s.startswith("xd:"):
                    context.get_discrete_state(self._state[int(s[3:])]).value()
                else:
                    self._read(context, s)
            if kinematics is not None:
                output.set_value(cached[kinematics])
            elif kind == POSE:   # (the mapper's X_WC: its origin moved in place)
                output.get_mutable_value().set_translation(_ZEROS[3])
            else:
                output.SetFromVector(_ZEROS[kind])
        return calc

    def _update(self, context, discrete_state):
        for name in self._block.update:
            self._read(context, name)
        if self._block.update_reads_cache:
            self._cache.Eval(context)
        for i in self._block.update_reads_state:
            discrete_state.value(self._state[i]).tolist()
        for i in self._block.update_writes:
            discrete_state.set_value(self._state[i], _ZEROS[self._block.state[i]])


_ZEROS = {n: np.zeros(n) for n in (1, 2, 3, 4, 6, 7)}
_KINEMATICS_OUTPUTS = {"X_WF": 0, "X_WE": 1, "J_WE_E": 2}


def _advance(builder, clock, duration) -> float:
    """Median of ``clock`` per step of the Diagram's Simulator over ``duration`` s."""
    simulator = Simulator(builder.Build())
    stamps = []
    simulator.set_monitor(lambda context: stamps.append(clock()))
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    return float(np.median(np.diff(stamps)))


def mirror_chain(builder, q=None) -> dict:
    """``MIRROR`` into ``builder``, connected as ``MIRROR_CONNECTIONS``, the joint positions
    from ``q`` (an output port; default ``joint_positions``); returns the blocks by name."""
    kinematics = _Kinematics()
    blocks = {b.name: builder.AddNamedSystem(b.name, _MirrorBlock(b, kinematics if b.name == "tool_kinematics" else None))
              for b in MIRROR}
    for source, sink in MIRROR_CONNECTIONS:
        (a, out), (b, inp) = source.split("."), sink.split(".")
        builder.Connect(blocks[a].GetOutputPort(out), blocks[b].GetInputPort(inp))
    q = joint_positions(builder) if q is None else q
    for name in ("tool_kinematics", "cartesian_velocity_controller"):
        builder.Connect(q, blocks[name].GetInputPort("q"))
    return blocks


class _BundledBlock(LeafSystem):
    """One on-demand output, a tuple of everything the block computes, from one read of each
    upstream block's output (and an optional periodic update reading the same inputs)."""

    def __init__(self, inputs, *, body=None, state=0):
        super().__init__()
        self._in = [self.DeclareVectorInputPort(name, size) if size else
                    self.DeclareAbstractInputPort(name, Value[object](None)) for name, size in inputs]
        self._body = body
        if inputs:
            self.DeclareAbstractOutputPort("y", lambda: Value[object](None), self._calc,
                                           prerequisites_of_calc={self.all_input_ports_ticket()})
        else:
            self.DeclareVectorOutputPort("y", 6, lambda context, output: output.SetFromVector(
                _ZEROS[6] + context.get_time()))
        if state:
            self._x = self.DeclareDiscreteState(state)
            self.DeclarePeriodicDiscreteUpdateEvent(PERIOD, 0.0, self._update)
            self.DeclareStateOutputPort("x", self._x)

    def _calc(self, context, value):
        reads = [port.Eval(context) for port in self._in]
        value.set_value(self._body(reads) if self._body is not None else reads)

    def _update(self, context, discrete_state):
        self.get_output_port(0).Eval(context)
        discrete_state.set_value(self._x, discrete_state.value(self._x))


def bundled_chain(builder, q) -> None:
    kinematics = _Kinematics()
    plant_context = kinematics.plant.CreateDefaultContext()
    add = builder.AddSystem
    haptic, pedal = add(_BundledBlock(())), add(_BundledBlock(()))
    gate = add(_BundledBlock((("V_in", 6), ("pedal", 6)), state=12))
    kin = add(_BundledBlock((("q", 7),), body=lambda reads: kinematics(plant_context, reads[0])))
    mapper = add(_BundledBlock((("gate", 0), ("kinematics", 0)), state=4))
    fixture = add(_BundledBlock((("mapper", 0), ("kinematics", 0))))
    transform = add(_BundledBlock((("fixture", 0), ("kinematics", 0))))
    controller = add(_BundledBlock((("transform", 0), ("q", 7), ("kinematics", 0)), state=30))
    out = {block: block.get_output_port(0) for block in (haptic, pedal, gate, kin, mapper, fixture, transform)}
    for sink, sources in ((gate, (out[haptic], out[pedal])), (kin, (q,)), (mapper, (out[gate], out[kin])),
                          (fixture, (out[mapper], out[kin])), (transform, (out[fixture], out[kin])),
                          (controller, (out[transform], q, out[kin]))):
        for i, source in enumerate(sources):
            builder.Connect(source, sink.get_input_port(i))


class _Vector(VectorSystem):
    """A VectorSystem that copies what it can of its input to its output; ``state`` > 0 adds
    a periodic update (pydrake binds no VectorSystem discrete update without a handler: the
    handler evaluates the input once)."""

    def __init__(self, n_in, n_out, state=0, feedthrough=True):
        VectorSystem.__init__(self, n_in, n_out, feedthrough)
        self._n = min(n_in, n_out)
        if state:
            self._x = self.DeclareDiscreteState(state)
            self.DeclarePeriodicDiscreteUpdateEvent(PERIOD, 0.0, self._update)

    def DoCalcVectorOutput(self, context, u, x, y):
        y[:self._n] = u[:self._n] if len(u) else 0.0

    def _update(self, context, discrete_state):
        self.get_input_port().Eval(context)
        discrete_state.set_value(self._x, discrete_state.value(self._x))


class _VectorKinematics(VectorSystem):
    def __init__(self, kinematics):
        VectorSystem.__init__(self, 7, 66, True)
        self._kinematics, self._context = kinematics, kinematics.plant.CreateDefaultContext()

    def DoCalcVectorOutput(self, context, u, x, y):
        X_WF, X_WE, J = self._kinematics(self._context, u)
        y[:12], y[12:24], y[24:] = X_WF.GetAsMatrix34().ravel(), X_WE.GetAsMatrix34().ravel(), J.ravel()


class _VectorSource(VectorSystem):
    def __init__(self, n):
        VectorSystem.__init__(self, 0, n, False)

    def DoCalcVectorOutput(self, context, u, x, y):
        y[:] = context.get_time()


def vector_system_chain(builder, q) -> None:
    add, connect = builder.AddSystem, builder.Connect

    def mux(sizes, sources):
        m = add(Multiplexer(sizes))
        for i, source in enumerate(sources):
            connect(source, m.get_input_port(i))
        return m.get_output_port()

    def demux(port, sizes):
        d = add(Demultiplexer(sizes))
        connect(port, d.get_input_port())
        return [d.get_output_port(i) for i in range(len(sizes))]

    haptic, pedal = add(_VectorSource(6)), add(_VectorSource(1))
    gate = add(_Vector(7, 7, state=12))
    connect(mux([6, 1], [haptic.get_output_port(), pedal.get_output_port()]), gate.get_input_port())
    kin = add(_VectorKinematics(_Kinematics()))
    connect(q, kin.get_input_port())
    X_WF, X_WE, J = demux(kin.get_output_port(), [12, 12, 42])
    mapper = add(_Vector(19, 18, state=4))
    connect(mux([7, 12], [gate.get_output_port(), X_WF]), mapper.get_input_port())
    V_WC_C, X_WC = demux(mapper.get_output_port(), [6, 12])
    fixture = add(_Vector(18, 9))
    connect(mux([6, 12], [V_WC_C, X_WF]), fixture.get_input_port())
    admissible, _ = demux(fixture.get_output_port(), [6, 3])
    transform = add(_Vector(30, 6))
    connect(mux([6, 12, 12], [admissible, X_WC, X_WE]), transform.get_input_port())
    controller = add(_Vector(55, 7, state=30, feedthrough=False))
    connect(mux([6, 7, 42], [transform.get_output_port(), q, J]), controller.get_input_port())


STRUCTURES = {"mirror": mirror_chain, "bundled": bundled_chain, "vector_system": vector_system_chain}


class _OneCalc(LeafSystem):
    """Inputs of the two kinds the chain reads and two outputs whose Python calc does one
    write: ``y`` recomputed whenever the time changes, ``z`` never after its first."""

    def __init__(self):
        super().__init__()
        self.DeclareVectorInputPort("u", 6)
        self.DeclareAbstractInputPort("X", AbstractValue.Make(RigidTransform()))
        write = lambda context, output: output.SetAtIndex(0, 1.0)   # noqa: E731
        self.DeclareVectorOutputPort("y", 1, write, prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort("z", 1, write, prerequisites_of_calc={self.nothing_ticket()})


def call_costs(clock, repeats: int = 5000) -> dict:
    """The cost of one call (median of ``repeats``, in ``clock``'s unit, less an empty Python
    call's) of what a block does on each tick through pydrake: read a vector input (``Eval``),
    read a RigidTransform input, take its 3x4 matrix as floats, write a 6-vector output, read
    the time, ask whether an input is wired, read an output that is cached; and an output
    recomputed, its Python calc called from C++ (an ``Eval`` after the time changed, less one
    of a cached output after the same change)."""
    from pydrake.systems.framework import BasicVector

    system = _OneCalc()
    context = system.CreateDefaultContext()
    u, X_port = system.get_input_port(0), system.get_input_port(1)
    y, z = system.get_output_port(0), system.get_output_port(1)
    u.FixValue(context, np.zeros(6))
    X_port.FixValue(context, RigidTransform([0.1, 0.2, 0.3]))
    X = X_port.Eval(context)
    z.Eval(context)
    vector, six = BasicVector(6), (0.0,) * 6
    now = [0.0]

    def later_then(port):
        def call():
            now[0] += 1e-3
            context.SetTime(now[0])
            port.Eval(context)
        return call

    calls = {"vector_eval": lambda: u.Eval(context), "rigid_transform_eval": lambda: X_port.Eval(context),
             "matrix34_as_floats": lambda: X.GetAsMatrix34().tolist(),
             "set_from_vector": lambda: vector.SetFromVector(six),
             "get_time": lambda: context.get_time(), "has_value": lambda: u.HasValue(context),
             "cached_output_eval": lambda: z.Eval(context), "_recomputed": later_then(y), "_cached": later_then(z),
             "_empty": lambda: None}
    costs = {}
    for name, call in calls.items():
        samples = np.empty(repeats)
        for k in range(repeats):
            start = clock()
            call()
            samples[k] = clock() - start
        costs[name] = float(np.median(samples))
    empty = costs.pop("_empty")
    costs = {name: cost - empty for name, cost in costs.items()}
    costs["recomputed_output_eval"] = costs.pop("_recomputed") - costs.pop("_cached") + costs["cached_output_eval"]
    return costs


def run_framework_cost(duration: float = 2.0, *, wall_clock: bool = False) -> dict:
    """Per tick (median), each structure's cost with empty bodies and the floor, in
    instructions (or, with ``wall_clock`` or where the kernel refuses the counter, seconds of
    wall time: ``unit``), and each over the floor."""
    from uadt_drake.validation.bench import floor_times, instruction_counter

    clock, unit = (None if wall_clock else instruction_counter()), "instructions"
    if clock is None:
        clock, unit = time.perf_counter, "s"
    floor = float(np.median(floor_times(np.repeat(np.array([Q0]), 2000, axis=0), clock=clock)))
    results = {"unit": unit, "floor_median": floor}
    results.update({f"call_{name}": cost for name, cost in call_costs(clock).items()})
    for name, build in STRUCTURES.items():
        builder = DiagramBuilder()
        build(builder, joint_positions(builder))
        cost = _advance(builder, clock, duration)
        results[f"{name}_median"] = cost
        results[f"{name}_over_floor"] = cost / floor
    return results
