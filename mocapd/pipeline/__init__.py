"""Bytes' records in, published messages out: frames, gaps, fills asked of interp, the wire format.

No I/O here (no ports, clocks or asyncio): time is passed in, so the pipeline is deterministic
and a capture replays exactly as it ran live.
"""
