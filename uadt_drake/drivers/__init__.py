"""Hardware drivers: the devices of the teleoperation, read or commanded from the host."""
