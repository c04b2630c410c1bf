"""mocapd: magnetic motion-tracker acquisition with real-time rational-Bezier gap filling.

Data flows one way: bytes -> :mod:`mocapd.drivers` (records) -> :mod:`mocapd.daemon`
(frames, gaps) -> :mod:`mocapd.interp` (fills) -> :mod:`mocapd.daemon` (sinks).
"""

__version__ = "0.1.0"
