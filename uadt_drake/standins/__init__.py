"""Stand-ins: programs that play a device when none is attached."""
