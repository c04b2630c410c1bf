"""The optional compiled path: steady frames from bytes to payloads in C (``_lane.c``).

Removable as a unit: without the built extension every caller takes the Python path, which
gives the same frames and payloads.
"""
