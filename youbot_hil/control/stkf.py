"""Strong Tracking Kalman Filter for the Jacobian, eqs. 4-13 of the paper.

The 24 entries of J (row-major, eq. 4) are the state; H(k) = blockdiag(omega^T, omega^T, omega^T)
(eq. 5) is never formed: every product with H is done block-wise, which is what makes a step
cost microseconds. The fading factor lambda_k (eqs. 10-13) inflates the covariance when the
innovations are larger than the filter expects, so the estimate follows a changing Jacobian.

Deviations from the printed equations, each needed by a real estimator (docs/control.md):
  D1 measurement noise from the sensor, adapted: S = H P H^T + R, R = r I (the paper inverts
     H P H^T, singular at omega ~ 0). r starts at what the pose sensor's specified noise sigma and
     resolution q give for y = Delta chi / Ts: 2 (sigma^2 + q^2 / 12) / Ts^2; it then follows the
     innovations (Sage-Husa: r <- (1 - d) r + d (v^T v - tr H P H^T) / 3) on in-gate samples,
     each sample clipped to the bounds to [r_bounds[0], r_bounds[1]] x the specified r. So the NIS is
     consistent and the fading factor sees real change, not a mis-set noise level. R enters
     N_k = V_k - H Q H^T - beta R (eq. 11) with the softening factor beta of the standard strong
     tracking filter (Zhou and Frank): V_k (eq. 12) averages about two samples, so without beta
     the chi-square spread of single innovations alone would set lambda_k > 1 on a quarter of the
     steady steps.
  D2 update freeze: no update while ||omega|| < omega_min (nothing to learn, P would drift).
  D3 lambda cap: lambda_k <= lambda_max, so one outlier cannot blow the covariance up.
  D4 Q floor: q_floor I is added to P(k+1), so the filter never stops adapting.
  D5 symmetric P: P is re-symmetrised every step against round-off.
  D6 Cholesky solve: S^-1 through a Cholesky factor (linalg.spd3_inverse), never a general inverse.
  D7 covariance ceiling: trace P <= p_max_trace, bounding growth in unexcited directions.
  D8 Q weight: Q_k = kappa K C K^T with kappa < 1 (kappa = 1 is the paper). With kappa = 1, once the
     windowed innovation covariance C matches S, Q_k puts back exactly the information the update
     took out (K S K^T), P never contracts, and from a poor J_hat(0) the gain can lock onto the
     last samples' directions: the estimate zig-zags and never converges (2 of 12 random systems
     in tests/test_stkf.py; all 12 converge with kappa = 0.5).
  D9 outlier gate: a sample whose normalised innovation v^T S^-1 v exceeds nis_gate is not used
     (J, P and the innovation windows untouched), unless nis_persist such samples came in a
     row (then they are taken until one falls below the gate). Without it, one glitch (feedback
     frames of two different SYNCs after a stall, a pose spike, the jump of a sudden link
     change) enters C (eq. 9) for N steps, Q_k inflates P to the D7 ceiling, and the estimate
     leaves the excited subspace: seen over the bus as a divergence. A real change persists:
     from its nis_persist-th sample on, the next N samples are all taken (the gate stays open
     while the estimate converges to the new Jacobian); the fading factor does the rest.
  Eq. 6 prints P(k+1) = [I - K H P] lambda + Q; the dimensionally consistent form (I - K H) P is used.
  Eq. 8 prints Q = K C K; the dimensionally consistent Q = K C K^T is used.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from youbot_hil.control.estimator import M_TASK, N_JOINT, Array
from youbot_hil.control.linalg import spd3_inverse
from youbot_hil.control.outlier_gate import OutlierGate

A_STATE = M_TASK * N_JOINT  #: a = 24, eq. 4


class STKFParams(BaseModel):
    """Tuning of the STKF; every guard of the module docstring has its knob here."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    window: int = Field(20, ge=1, le=10_000, description="N, innovations averaged in C (eq. 9)")
    v_weight: float = Field(0.95, gt=0.0, lt=1.0, description="weight of V_{k-1} in eq. 12 (paper: 0.95)")
    p0: float = Field(0.1, gt=0.0, description="P(0) = p0 I")
    pose_sigma_m: float = Field(
        2e-5, ge=0.0, le=0.1, description="D1: the pose sensor's specified noise, standard deviation per axis (m)"
    )
    pose_resolution_m: float = Field(1e-5, ge=0.0, le=0.1, description="D1: the pose sensor's quantum (m)")
    r_adapt: float = Field(
        0.002, ge=0.0, lt=1.0, description="D1: d of the Sage-Husa update of R (0: R stays as specified)"
    )
    r_bounds: tuple[float, float] = Field(
        (0.01, 1000.0), description="D1: R stays within these multiples of the specified R"
    )
    softening: float = Field(6.0, ge=1.0, description="D1: beta in N_k = V_k - H Q H^T - beta R (eq. 11)")
    omega_min: float = Field(1e-3, ge=0.0, description="D2: freeze below this ||omega||")
    lambda_max: float = Field(2.0, ge=1.0, description="D3: cap on lambda_k")
    q_floor: float = Field(1e-5, ge=0.0, description="D4: added to the diagonal of P(k+1)")
    p_max_trace: float = Field(240.0, gt=0.0, description="D7: ceiling on trace P")
    q_weight: float = Field(0.1, gt=0.0, le=1.0, description="D8: kappa in Q_k = kappa K C K^T (paper: 1)")
    nis_gate: float = Field(
        100.0, gt=0.0, description="D9: refuse a sample with v^T S^-1 v above this (nominal p99.9 is about 2)"
    )
    nis_persist: int = Field(5, ge=1, description="D9: take the sample anyway when this many in a row exceed it")


class STKF:
    """Jacobian estimator of eqs. 4-13 with guards D1-D9; all buffers allocated once."""

    name = "stkf"

    def __init__(self, params: STKFParams | None = None, J0: Array | None = None, ts: float = 0.005) -> None:
        self.params = p = params or STKFParams()
        lo, hi = p.r_bounds
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError("r_bounds must hold 1: (low <= 1 <= high), low > 0")
        # D1: the noise of y = Delta chi / Ts when chi carries sigma and a quantum q (uniform: q^2 / 12)
        self.r_spec = max(2.0 * (p.pose_sigma_m**2 + p.pose_resolution_m**2 / 12.0) / (ts * ts), 1e-12)
        self._r_lo, self._r_hi = lo * self.r_spec, hi * self.r_spec
        self._Jv = np.zeros(A_STATE)
        self.J = self._Jv.reshape(M_TASK, N_JOINT)  # view: J_v of eq. 4 is J row by row
        self.P = np.empty((A_STATE, A_STATE))
        self._P3 = self.P.reshape(A_STATE, M_TASK, N_JOINT)  # view for block products with H
        self._PHt = np.empty((A_STATE, M_TASK))
        self._PHt3 = self._PHt.reshape(M_TASK, N_JOINT, M_TASK)
        self._K = np.empty((A_STATE, M_TASK))
        self._K3 = self._K.reshape(M_TASK, N_JOINT, M_TASK)
        self._Sinv = np.empty((M_TASK, M_TASK))
        self._KD = np.empty((A_STATE, M_TASK))
        self._KDKt = np.empty((A_STATE, A_STATE))
        self._vvT = np.empty((M_TASK, M_TASK))
        self._vvT_flat = self._vvT.reshape(-1)  # view: one slice assignment beats np.multiply.outer at 3x3
        self._Cwin = np.zeros((p.window, M_TASK, M_TASK))
        self._Csum = np.zeros((M_TASK, M_TASK))
        self._C = np.zeros((M_TASK, M_TASK))
        self._D = np.empty((M_TASK, M_TASK))
        self._Psym = np.empty((A_STATE, A_STATE))
        self._P_diag = self.P.reshape(-1)[:: A_STATE + 1]  # strided view of diag(P)
        self._D_diag = self._D.reshape(-1)[:: M_TASK + 1]
        self._tr_V = 0.0
        self.innovation = np.zeros(M_TASK)
        self.lam = 1.0
        self.r = self.r_spec  #: R = r I, (m/s)^2 (D1)
        self.trace_p = 0.0
        self.frozen = True
        self.nis = 0.0  #: v^T S^-1 v of the last sample (D9)
        self.rejected = 0  #: samples refused by the outlier gate since the last reset (D9)
        self._gate = OutlierGate(p.nis_gate, p.nis_persist, p.window)  # D9, held open for N after a change
        self.k = 0
        self.reset(J0 if J0 is not None else np.zeros((M_TASK, N_JOINT)))

    def reset(self, J0: Array) -> None:
        """Restart from J0 with P(0) = p0 I and empty innovation windows."""
        self.J[...] = J0
        self.P[...] = 0.0
        self._P_diag[...] = self.params.p0
        self._Cwin[...] = 0.0
        self._Csum[...] = 0.0
        self._tr_V = 0.0
        self._n_innov = 0
        self._cidx = 0
        self.k = 0
        self.lam = 1.0
        self.r = self.r_spec
        self.trace_p = A_STATE * self.params.p0
        self.frozen = True
        self.rejected = 0
        self._gate.reset()

    def update(self, omega: Array, y: Array) -> None:
        """One STKF step with omega(k) and y(k) = Delta chi / Ts (eqs. 5-13)."""
        p = self.params
        if math.sqrt(float(omega @ omega)) < p.omega_min:  # D2
            self.frozen = True
            return
        self.frozen = False
        r = self.r
        PHt, K = self._PHt, self._K
        np.matmul(self._P3, omega, out=PHt)  # P H^T, block by block (eq. 5)
        M = omega @ self._PHt3  # M_k = H P H^T (eq. 11)
        Sinv = spd3_inverse(M, self._Sinv, shift=r)  # S^-1 = (H P H^T + R)^-1 (D1, D6)
        v = self.innovation
        np.subtract(y, self.J @ omega, out=v)  # v(k) = Delta chi / Ts - H J_v (eq. 7)
        # v^T S^-1 v on Python floats: at 3x3 that is a third of the time of two numpy calls
        a, b, c = v.tolist()
        (s00, s01, s02), (_, s11, s12), (_, _, s22) = Sinv.tolist()
        self.nis = nis = a * (s00 * a + 2.0 * (s01 * b + s02 * c)) + b * (s11 * b + 2.0 * s12 * c) + c * s22 * c
        if not self._gate.admit(nis):  # D9
            self.rejected += 1
            return
        np.matmul(PHt, Sinv, out=K)  # K_F = P H^T S^-1 (eq. 6)
        vvT = self._vvT
        self._vvT_flat[:] = (a * a, a * b, a * c, b * a, b * b, b * c, c * a, c * b, c * c)  # v v^T, as np.outer
        # C(k) = 1/N sum of the last N v v^T (eq. 9): a running sum over a ring of N
        i = self._cidx
        self._Csum += vvT
        self._Csum -= self._Cwin[i]
        self._Cwin[i] = vvT
        self._cidx = (i + 1) % p.window
        if self._cidx == 0:  # re-sum exactly once per window against round-off
            np.sum(self._Cwin, axis=0, out=self._Csum)
        self._n_innov = min(self._n_innov + 1, p.window)
        kC = np.multiply(self._Csum, p.q_weight / self._n_innov, out=self._C)  # kappa C (D8)
        HK = omega @ self._K3  # H K_F (3x3)
        tr_HQHt = float(np.vdot(HK @ kC, HK))  # tr(H Q_k H^T), Q_k = K_F kappa C K_F^T (eq. 8)
        # V_k (eq. 12) only ever enters through its trace (eq. 10), and the trace is linear:
        # tr V_k = (0.95 tr V_{k-1} + v^T v) / 1.95, so no 3x3 matrix is kept.
        vv = float(v @ v)
        self._tr_V = vv if self.k == 0 else (p.v_weight * self._tr_V + vv) / (1.0 + p.v_weight)
        tr_M = float(M[0, 0] + M[1, 1] + M[2, 2])  # tr M_k (eq. 11)
        tr_N = self._tr_V - tr_HQHt - p.softening * M_TASK * r  # tr N_k = tr(V_k - H Q_k H^T - beta R) (eq. 11, D1)
        b = tr_N / tr_M if tr_M > 0.0 else 1.0  # eq. 10
        self.lam = lam = min(b, p.lambda_max) if b >= 1.0 else 1.0  # eq. 13, D3
        # P(k+1) = (I - K H) P lambda + Q_k (eq. 6) = lambda P + K (kappa C - lambda S) K^T,
        # since K H P = K S K^T; one 24x24 product instead of two.
        D = np.multiply(M, -lam, out=self._D)
        D += kC
        self._D_diag -= lam * r  # D = kappa C - lambda S
        KD = np.matmul(K, D, out=self._KD)
        P = self.P
        if lam != 1.0:  # lambda = 1 on >= 99 % of steady steps: skip the exact no-op
            P *= lam
        P += np.matmul(KD, K.T, out=self._KDKt)
        self._P_diag += p.q_floor  # D4
        np.add(P, P.T, out=self._Psym)  # D5
        np.multiply(self._Psym, 0.5, out=P)
        tr = float(self._P_diag.sum())  # tr P(k+1), summed: a running formula drifts when lambda > 1 repeats
        if tr > p.p_max_trace:  # D7
            P *= p.p_max_trace / tr
            tr = p.p_max_trace
        self.trace_p = tr
        self._Jv += K @ v  # J_v(k+1) = J_v(k) + K_F v (eq. 6)
        # D1: Sage-Husa, bounded: on in-gate samples, each clipped to the bounds before averaging
        if p.r_adapt > 0.0 and nis <= p.nis_gate:
            sample = min(max((vv - tr_M) / M_TASK, self._r_lo), self._r_hi)
            self.r = (1.0 - p.r_adapt) * r + p.r_adapt * sample
        self.k += 1
