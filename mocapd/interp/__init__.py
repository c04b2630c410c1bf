"""Rational-Bezier gap filling of body-segment poses: pure numpy, no device knowledge.

The daemon calls :func:`fill_gaps` for gaps with a measured frame after them and
:func:`extrapolate` for open ones; see ``docs/interp.md`` for the method and its settings.
"""

from mocapd.interp.fill import FillResult, extrapolate, fill_gaps
from mocapd.interp.rotations import euler_to_matrix, matrix_to_euler, matrix_to_quat, quat_to_matrix
from mocapd.interp.settings import FillSettings
from mocapd.interp.skeleton import Skeleton, SkeletonError

__all__ = [
    "FillResult",
    "FillSettings",
    "Skeleton",
    "SkeletonError",
    "euler_to_matrix",
    "extrapolate",
    "fill_gaps",
    "matrix_to_euler",
    "matrix_to_quat",
    "quat_to_matrix",
]
