"""LCM message types of the surgeon <-> patient link; the ``uadt`` package below is generated."""

from uadt_drake.lcmtypes.uadt import lcmt_haptic_state, lcmt_pedal_state

__all__ = ["lcmt_haptic_state", "lcmt_pedal_state"]
