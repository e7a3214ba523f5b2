"""One set of equations for scalars and arrays.

Core functions pick their math namespace from their arguments: the ``math`` module
for Python floats (the FMU slaves, one vehicle each, where NumPy's per-call overhead
would dominate) and NumPy for arrays (the monolithic simulator, all vehicles at once).
The arithmetic is written once; only the elementary functions are dispatched.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["xp_of", "SCALAR"]


class _ScalarMath:
    """The subset of NumPy's namespace the core uses, on Python floats."""

    pi = math.pi
    cos = staticmethod(math.cos)
    sin = staticmethod(math.sin)
    sqrt = staticmethod(math.sqrt)
    exp = staticmethod(math.exp)
    arctan2 = staticmethod(math.atan2)
    copysign = staticmethod(math.copysign)
    hypot = staticmethod(math.hypot)
    abs = staticmethod(abs)

    @staticmethod
    def round(x):
        return float(round(x))

    @staticmethod
    def clip(x, lo, hi):
        return min(max(x, lo), hi)


SCALAR = _ScalarMath()


def xp_of(*args):
    """``math``-like namespace if every argument is a Python (or NumPy scalar) float, else NumPy."""
    for a in args:
        if not isinstance(a, float):
            return np
    return SCALAR
