"""The layouts of the vector ports that the devices' clients (uadt_drake.drivers, the console's
sources) output and the supervisors (uadt_drake.systems) read: one named view each
(``pydrake.common.containers.namedview``), so producer and consumer name the same fields.
Ports a system both outputs and reads live beside that system (``SafetyState`` in
systems/pedal_gate.py, ``RobotStatus`` in drivers/panda_lcm.py, ...)."""

from pydrake.common.containers import namedview

SourceStatus = namedview("SourceStatus", ["age", "rejected"])
"""``haptic_status`` / ``pedal_status`` of a source: the age of its latest sample (s; inf
before the first) and how many samples it rejected (malformed, absurd, frozen)."""

GripperStatus = namedview("GripperStatus", ["enabled", "fault", "heartbeat_ok"])
"""``gripper_status`` of the jaw drive: operation enabled, faulted, the drive's heartbeat seen
in time (each 1.0 or 0.0)."""

GripperHoming = namedview("GripperHoming", ["homed", "runs"])
"""``gripper_homing`` of the jaw drive: position referenced (1.0 / 0.0), homing runs completed."""

SequenceStatus = namedview("SequenceStatus", ["last_utime", "below_utime", "below_run", "dropped",
                                              "changed_at", "frozen", "late_run"])
"""``sequence_status`` of an LCM receiver: the last accepted ``utime``, the ``utime`` of the
last message below it and how many increasing ones below it came in a row (the sender's clock
stepped back after RESYNC_MESSAGES), the messages dropped (out of order, or late), the time the
values last changed, 1.0 while the stream is frozen, and how many late messages came in a row
(behind this machine's clock by more than ``max_clock_offset``; LATE_MESSAGES of them are a
clock offset)."""


def index(view, field: str) -> int:
    """The position of ``field`` in ``view`` (for a tick that reads one number without
    building a view, about 1 µs)."""
    return view.get_fields().index(field)
