"""Adaptive sliding-surface gains G(k): the FREN of eq. 31 / Table 1, and fixed gains.

FREN (Fuzzy Rules Emulated Network): per axis five membership functions NL, NS, Ze, PS, PL on
the control error e(k) (layer 2), weighted by the linear consequence parameters beta_i of
Table 1 (layer 3) and summed into G(k) (eq. 31, layer 4). Fig. 3's shapes are not given in the
text; we use triangles centred at -2a, -a, 0, a, 2a with shoulders beyond +/-2a, a per axis.
They form a partition of unity, so at most two neighbours are non-zero and G is a convex
combination of the betas: G stays within Table 1's range. Table 1 labels its second row
beta_NL; it is beta_PS (the five rows are PL, PS, Ze, NS, NL).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from youbot_hil.control.estimator import M_TASK, Array

#: Table 1, columns G_x, G_y, G_z, ordered NL, NS, Ze, PS, PL.
TABLE1_BETA: tuple[tuple[float, ...], ...] = (
    (0.15, 0.25, 0.85, 0.85, 1.00),  # G_x
    (0.25, 0.50, 0.50, 1.00, 1.25),  # G_y
    (1.00, 0.85, 0.75, 0.35, 0.25),  # G_z
)
LABELS = ("NL", "NS", "Ze", "PS", "PL")


class GainSchedule(Protocol):
    """Maps the control error e(k) to the diagonal of G(k)."""

    name: str
    G: Array  #: last gains, shape (3,)

    def update(self, e: Array) -> Array:
        """Compute G(k) from e(k) into self.G and return it."""


class FRENParams(BaseModel):
    """Membership widths and consequence parameters of the FREN."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    width: tuple[float, float, float] = Field(
        (0.02, 0.02, 0.01), description="a per axis (m): MF centres at -2a, -a, 0, a, 2a"
    )
    beta: tuple[tuple[float, ...], ...] = Field(TABLE1_BETA, description="beta per axis, NL..PL (Table 1)")

    @field_validator("width")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(w > 0.0 for w in v):
            raise ValueError("every width must be > 0")
        return v

    @field_validator("beta")
    @classmethod
    def _shape(cls, v: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
        if len(v) != M_TASK or any(len(row) != len(LABELS) for row in v):
            raise ValueError("beta must be 3 rows (x, y, z) of 5 values (NL, NS, Ze, PS, PL)")
        return v


class FREN:
    """G(k) = sum_i beta_i mu_i(e(k)) per axis (eq. 31)."""

    name = "fren"

    def __init__(self, params: FRENParams | None = None) -> None:
        self.params = p = params or FRENParams()
        self._inv_a = tuple(1.0 / float(w) for w in p.width)
        self._beta = tuple(tuple(float(b) for b in row) for row in p.beta)
        self.G = np.array([row[2] for row in self._beta])  # Ze at e = 0

    def _segments(self, e: Array) -> list[tuple[int, float]]:
        """Per axis: index j of the left non-zero MF and the membership f of its right neighbour.

        With centres c_j = (j - 2) a and e clipped to [c_0, c_4]: mu_j = 1 - f, mu_{j+1} = f.
        """
        out = []
        for e_i, inv_a in zip(e.tolist(), self._inv_a, strict=True):
            u = min(4.0, max(0.0, e_i * inv_a + 2.0))
            j = min(3, int(u))
            out.append((j, u - j))
        return out

    def memberships(self, e: Array) -> Array:
        """Layer 2: mu_i(e) per axis, shape (3, 5), each row summing to 1."""
        mu = np.zeros((M_TASK, len(LABELS)))
        for axis, (j, f) in enumerate(self._segments(e)):
            mu[axis, j] = 1.0 - f
            mu[axis, j + 1] += f
        return mu

    def update(self, e: Array) -> Array:
        """Layers 3-4: G = sum beta mu, using only the two non-zero memberships per axis."""
        self.G[:] = [
            row[j] * (1.0 - f) + row[j + 1] * f for (j, f), row in zip(self._segments(e), self._beta, strict=True)
        ]
        return self.G


class FixedGainsParams(BaseModel):
    """Constant G for the fixed-gain SMC baseline."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    G: tuple[float, float, float] = Field((0.85, 0.5, 0.75), description="diagonal of G (Table 1's Ze row)")


class FixedGains:
    """G(k) = G: the sliding-mode controller without adaptation."""

    name = "fixed"

    def __init__(self, params: FixedGainsParams | None = None) -> None:
        self.params = params or FixedGainsParams()
        self.G = np.array(self.params.G, dtype=float)

    def update(self, e: Array) -> Array:
        """Return the constant gains."""
        return self.G
