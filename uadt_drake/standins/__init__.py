"""Stand-ins: programs that play a device when none is attached, written from the real
device's source or specification (each behaviour names the file and line it follows)."""
