"""Rational-Bezier gap filling of body-segment poses: pure numpy, no device knowledge."""
