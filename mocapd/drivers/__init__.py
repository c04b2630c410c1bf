"""Sans-I/O tracker drivers: bytes in, records and events out (see :mod:`mocapd.drivers.base`)."""
