"""What every capture format reads as: chunks ``(t, kind, data)``, and the error of a file that is
not a readable capture.

The kinds are those of the project's own format (``capture.py``), whose chunk heads store them;
an MCAP capture (``mcap_capture.py``) keeps them as channels and reads back the same tuples, so
a replay feeds either in one way.
"""

from __future__ import annotations

FROM_DEVICE = 0
"""Bytes the device sent while streaming: what a replay feeds to the decoder."""
TO_DEVICE = 1
"""Bytes the host sent to the device (set-up commands)."""
MARKER = 2
"""UTF-8 text about the line, e.g. ``reopen`` when the port was reopened."""
SETUP_REPLY = 3
"""Bytes the device sent while being set up (its replies): never fed to the decoder. Only MCAP
captures have them; the project's own format never stored this kind."""

Chunk = tuple[float, int, bytes]
"""``(t, kind, data)``: host receive (or send) time in seconds, one of the kinds above, bytes."""


class CaptureError(ValueError):
    """The file is not a readable capture (the message names the file and the problem)."""
