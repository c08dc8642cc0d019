"""Elementary functions that work on CasADi symbols and on numpy arrays alike."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
from scipy import special

_SQRT2 = math.sqrt(2.0)
#: symbolic Phi and phi multiply by 1/√2: a division costs several multiplications
_INV_SQRT2 = 1.0 / _SQRT2
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def is_symbolic(*xs) -> bool:
    return any(isinstance(x, (ca.SX, ca.MX, ca.DM)) for x in xs)


def Phi(a):
    """Standard normal CDF."""
    if is_symbolic(a):
        return 0.5 * (1.0 + ca.erf(a * _INV_SQRT2))
    return 0.5 * (1.0 + special.erf(np.asarray(a, dtype=float) / _SQRT2))


def phi(a):
    """Standard normal density."""
    if is_symbolic(a):
        # exp(−x·x) at x = a/√2 is the node CasADi's derivative of erf(x) in Phi builds,
        # (2/√π) exp(−x·x): with common subexpressions eliminated, a Newton step's
        # derivatives of Phi reuse phi's exp instead of calling exp again
        x = a * _INV_SQRT2
        return _INV_SQRT_2PI * ca.exp(-x * x)
    a = np.asarray(a, dtype=float)
    return _INV_SQRT_2PI * np.exp(-0.5 * a * a)


def exp(a):
    """e^a."""
    return ca.exp(a) if is_symbolic(a) else np.exp(a)


def pos(a):
    """max(0, a)."""
    if is_symbolic(a):
        return ca.fmax(a, 0.0)
    return np.maximum(np.asarray(a, dtype=float), 0.0)


def fmax(a, b):
    if is_symbolic(a, b):
        return ca.fmax(a, b)
    return np.maximum(a, b)
