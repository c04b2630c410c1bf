"""Files for analysis tools (C3D, TRC, CSV) made from published frames: ``mocapd export``."""
