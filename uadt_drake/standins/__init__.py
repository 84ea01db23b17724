"""Stand-ins: programs that play a device when none is attached, written from the device's own
specification (object dictionary, SDK bindings), as strict as the device."""
