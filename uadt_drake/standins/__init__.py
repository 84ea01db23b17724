"""Stand-ins: programs that play a device when none is attached, written from the device's own
specification (the driver's source, object dictionary, SDK bindings), as strict as the device:
the Panda's driver (a process, and in process), the EPOS4, the Force Dimension SDK and a
simulated Omega.7, a hand on the handle, a kinematic tool, a virtual NDI Aurora."""
