"""Closed-form 3x3 linear algebra for the controller's hot path.

Every matrix the controller inverts is 3x3 (the task space has m = 3 axes). numpy's
``linalg`` routines spend most of their time in dispatch and error checking at that size, so
these few lines are written by hand on Python floats: they are what must be fast.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def all_finite(a: Array) -> bool:
    """``np.isfinite(a).all()`` for the small arrays of a cycle, at a twentieth of its cost (numpy makes a
    temporary and reduces it): a sum of floats is finite exactly when every term is, unless finite terms
    overflow, which the exact check then settles."""
    return math.isfinite(sum(a.ravel().tolist())) or bool(np.isfinite(a).all())


class NotPositiveDefiniteError(ArithmeticError):
    """A matrix that must be symmetric positive definite is not."""


def spd3_inverse(S: Array, out: Array, shift: float = 0.0) -> Array:
    """Invert the symmetric positive definite 3x3 matrix S + shift I through its Cholesky factor.

    S = L L^T, then S^-1 = L^-T L^-1. Raises NotPositiveDefiniteError on a non-positive pivot,
    which for the controller's matrices (H P H^T + R, J J^T + delta^2 I) means a broken invariant.
    """
    (s00, s01, s02), (_, s11, s12), (_, _, s22) = S.tolist()
    s00 += shift
    s11 += shift
    s22 += shift
    d0 = s00
    if not d0 > 0.0:
        raise NotPositiveDefiniteError(f"pivot 0 = {d0!r}")
    l00 = math.sqrt(d0)
    l10 = s01 / l00
    l20 = s02 / l00
    d1 = s11 - l10 * l10
    if not d1 > 0.0:
        raise NotPositiveDefiniteError(f"pivot 1 = {d1!r}")
    l11 = math.sqrt(d1)
    l21 = (s12 - l20 * l10) / l11
    d2 = s22 - l20 * l20 - l21 * l21
    if not d2 > 0.0:
        raise NotPositiveDefiniteError(f"pivot 2 = {d2!r}")
    l22 = math.sqrt(d2)
    # M = L^-1 (lower triangular)
    m00 = 1.0 / l00
    m11 = 1.0 / l11
    m22 = 1.0 / l22
    m10 = -l10 * m00 * m11
    m21 = -l21 * m11 * m22
    m20 = -(l20 * m00 + l21 * m10) * m22
    # S^-1 = M^T M
    i00 = m00 * m00 + m10 * m10 + m20 * m20
    i01 = m10 * m11 + m20 * m21
    i02 = m20 * m22
    i11 = m11 * m11 + m21 * m21
    i12 = m21 * m22
    i22 = m22 * m22
    out[0, 0] = i00
    out[0, 1] = out[1, 0] = i01
    out[0, 2] = out[2, 0] = i02
    out[1, 1] = i11
    out[1, 2] = out[2, 1] = i12
    out[2, 2] = i22
    return out


def sym3_eigvals(A: Array) -> tuple[float, float, float]:
    """Eigenvalues of a symmetric 3x3 matrix, ascending (closed form, Smith 1961)."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = A.tolist()
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    if p1 <= 1e-30 * (q * q + 1e-300):
        e = sorted((a00, a11, a22))
        return e[0], e[1], e[2]
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    # r = det(B) / 2 with B = (A - q I) / p
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    r = det / (2.0 * p * p * p)
    r = min(1.0, max(-1.0, r))
    phi = math.acos(r) / 3.0
    e_max = q + 2.0 * p * math.cos(phi)
    e_min = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return e_min, 3.0 * q - e_max - e_min, e_max
