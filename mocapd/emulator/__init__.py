"""The tracker emulator behind ``mocapd emulate``: sans-I/O device models, faults, a pty runner."""
