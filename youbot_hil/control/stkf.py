"""Strong Tracking Kalman Filter for the Jacobian, eqs. 4-13 of the paper.

The 24 entries of J (row-major, eq. 4) are the state; H(k) = blockdiag(omega^T, omega^T, omega^T)
(eq. 5) is never formed: every product with H is done block-wise, which is what makes a step
cost microseconds. The fading factor lambda_k (eqs. 10-13) inflates the covariance when the
innovations are larger than the filter expects, so the estimate follows a changing Jacobian.
The covariance step P(k+1) can be left for ``settle`` (``settle_later``): the loop runs it after
the drives have their command, since only the next sample needs it.

Deviations from the printed equations, each needed by a real estimator (docs/control.md):
  D1 measurement noise from the sensor, adapted: S = H P H^T + R, R = r I (the paper inverts
     H P H^T, singular at omega ~ 0). r starts at what the pose sensor's specified noise sigma and
     resolution q give for y = Delta chi / Ts: 2 (sigma^2 + q^2 / 12) / Ts^2. It then follows the
     innovations (Sage-Husa) through second differences: v(k) restated with J_hat(k - 1), less
     v(k - 1), is the pose noise's second difference (variance 3 r per axis) plus the change of
     the model error over one cycle, which is small while omega is smooth; so a model error (a
     poor J_hat(0), a change) is not taken for noise, as v^T v - tr M would take it. The first
     samples after a reset weigh 1 / (n + n0) while they raise r (a sensor noisier than its
     datasheet is found within tens of samples; an over-confident filter chases noise), then
     d = r_adapt; r falls only at d (a cautious filter is safe). Each sample is clipped to
     [r_bounds[0], r_bounds[1]] x the specified r.
  D2 update freeze: no update while ||omega|| < omega_min (nothing to learn, P would drift).
  D3 lambda cap: lambda_k <= lambda_max, so one outlier cannot blow the covariance up.
  D4 Q floor: q_floor I is added to P(k+1), so the filter never stops adapting.
  D5 symmetric P: P is re-symmetrised every step against round-off.
  D6 Cholesky solve: S^-1 through a Cholesky factor (linalg.spd3_inverse), never a general inverse.
  D7 covariance ceiling: trace P <= p_max_trace, bounding growth in unexcited directions.
  D8 Q weight: Q_k = kappa K C K^T with kappa < 1 (kappa = 1 is the paper). With kappa = 1, once the
     windowed innovation covariance C matches S, Q_k puts back exactly the information the update
     took out (K S K^T), P never contracts, and from a poor J_hat(0) the gain can lock onto the
     last samples' directions: the estimate zig-zags and never converges. After a 3x change of J
     (tests/test_stkf.py) kappa = 1 and 0.5 stay locked 600 samples later in 12 of 12 random
     systems; kappa = 0.1 converges in all 12.
  D9 outlier gate: a sample whose normalised innovation v^T S^-1 v exceeds nis_gate is not used
     (J, P and the innovation windows untouched), unless nis_persist such samples came in a
     row (then they are taken until one falls below the gate). Without it, one glitch (feedback
     frames of two different SYNCs after a stall, a pose spike, the jump of a sudden link
     change) enters C (eq. 9) for N steps, Q_k inflates P to the D7 ceiling, and the estimate
     leaves the excited subspace: seen over the bus as a divergence. A real change persists:
     from its nis_persist-th sample on, the next N samples are all taken (the gate stays open
     while the estimate converges to the new Jacobian); the fading factor does the rest.
  D10 the fading factor's evidence: eq. 12's V_k averages about two samples, whose chi-square
     spread hides any bias smaller than a few sigma. Instead, vbar, the mean innovation of the last
     n <= N samples of an unbroken run, against its prediction under a consistent filter: the pose
     noise telescopes in a sum of y = Delta chi / Ts, so vbar carries R / n^2 of it, while a model
     error that P does not explain stays at full size. lambda_0 = vbar^T vbar / (beta (tr M_k +
     3 r / n^2)) (eq. 10's ratio, beta the softening of Zhou and Frank's STF): lambda > 1 exactly
     when the innovations are biased beyond what P and R explain (the orthogonality principle).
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
from youbot_hil.control.window_sum import WindowSum

A_STATE = M_TASK * N_JOINT  #: a = 24, eq. 4


class STKFParams(BaseModel):
    """Tuning of the STKF; every guard of the module docstring has its knob here."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    window: int = Field(
        20, ge=1, le=10_000, description="N, innovations averaged in C (eq. 9) and in the fading factor's mean (D10)"
    )
    p0: float = Field(0.1, gt=0.0, description="P(0) = p0 I")
    pose_sigma_m: float = Field(
        2e-5, ge=0.0, le=0.1, description="D1: the pose sensor's specified noise, standard deviation per axis (m)"
    )
    pose_resolution_m: float = Field(1e-5, ge=0.0, le=0.1, description="D1: the pose sensor's quantum (m)")
    r_adapt: float = Field(
        0.002, ge=0.0, lt=1.0, description="D1: d of the Sage-Husa update of R (0: R stays as specified)"
    )
    r_start: int = Field(
        20, ge=1, description="D1: n0, the first samples' weight in R is 1 / (n + n0) until it falls to r_adapt"
    )
    r_margin: float = Field(
        2.0, ge=1.0, description="D1: R is this multiple of the pose noise the second differences show"
    )
    r_bounds: tuple[float, float] = Field(
        (0.01, 1000.0), description="D1: R stays within these multiples of the specified R"
    )
    softening: float = Field(
        6.0, ge=1.0, description="D10: beta, the innovations' mean must exceed beta x its predicted spread"
    )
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
    """Jacobian estimator of eqs. 4-13 with guards D1-D10; all buffers allocated once."""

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
        self._Sinv = np.empty((M_TASK, M_TASK))
        self._M = np.empty((M_TASK, M_TASK))  # M_k = H P H^T, kept for the covariance step (settle)
        self._KD = np.empty((A_STATE, M_TASK))
        self._KDKt = np.empty((A_STATE, A_STATE))
        self._vvT = np.empty((M_TASK, M_TASK))
        self._vvT_flat = self._vvT.reshape(-1)  # view: one slice assignment beats np.multiply.outer at 3x3
        self._C_window = WindowSum(p.window, (M_TASK, M_TASK))  # eq. 9: the last N v v^T
        self._C = np.zeros((M_TASK, M_TASK))
        self._D = np.empty((M_TASK, M_TASK))
        self._Psym = np.empty((A_STATE, A_STATE))
        self._P_diag = self.P.reshape(-1)[:: A_STATE + 1]  # strided view of diag(P)
        self._D_diag = self._D.reshape(-1)[:: M_TASK + 1]
        self._v_run = WindowSum(p.window, (M_TASK,))  # D10: the last N innovations of an unbroken run
        self._v_prev: tuple[float, float, float] | None = None  # D1: v(k - 1), when the next sample follows it
        self._dJv = np.zeros(A_STATE)  # the last update's K_F v, to restate v(k) with J_hat(k - 1) (D1)
        self._dJ = self._dJv.reshape(M_TASK, N_JOINT)
        self.innovation = np.zeros(M_TASK)
        self.lam = 1.0
        self.r = self.r_spec  #: R = r I, (m/s)^2 (D1)
        self._r_taken = self.r
        self._unsettled = False  #: the last update's covariance step is still to do (settle)
        self.trace_p = 0.0
        self.frozen = True
        self.nis = 0.0  #: v^T S^-1 v of the last sample (D9)
        self.rejected = 0  #: samples refused by the outlier gate since the last reset (D9)
        self._gate = OutlierGate(p.nis_gate, p.nis_persist, p.window)  # D9, held open for N after a change
        self.reset(J0 if J0 is not None else np.zeros((M_TASK, N_JOINT)))

    def reset(self, J0: Array) -> None:
        """Restart from J0 with P(0) = p0 I and empty innovation windows."""
        self._unsettled = False  # a covariance step still to do belonged to the estimate dropped here
        self.J[...] = J0
        self.P[...] = 0.0
        self._P_diag[...] = self.params.p0
        self._C_window.reset()
        self._n_r = 0
        self._break()
        self.lam = 1.0
        self.r = self.r_spec
        self.trace_p = A_STATE * self.params.p0
        self.frozen = True
        self.rejected = 0
        self._gate.reset()

    def _break(self) -> None:
        """The next sample does not follow the last one taken: D10's run and D1's second difference restart."""
        self._v_run.reset()
        self._v_prev = None

    def update(self, omega: Array, y: Array, follows: bool = True, settle_later: bool = False) -> None:
        """One STKF step with omega(k) and y(k) = Delta chi / Ts (eqs. 5-13).

        ``follows`` false: this y does not start where the last update's ended (a cycle in between
        gave the estimator nothing), so the innovations' run of D10 and D1's second difference restart.
        ``settle_later``: J_hat(k+1), lambda, R and the NIS now, the covariance P(k+1) (eqs. 6, 8, 9,
        D4, D5, D7: only the next update needs it) at ``settle`` or at the start of the next update;
        the loop sends its command in between. Either way every figure is the same, bit for bit.
        """
        self.settle()
        p = self.params
        if not follows:
            self._break()
        if math.sqrt(float(omega @ omega)) < p.omega_min:  # D2
            self.frozen = True
            self._break()
            return
        self.frozen = False
        r = self.r
        PHt, K = self._PHt, self._K
        np.matmul(self._P3, omega, out=PHt)  # P H^T, block by block (eq. 5)
        M = np.matmul(omega, self._PHt3, out=self._M)  # M_k = H P H^T (eq. 11)
        Sinv = spd3_inverse(M, self._Sinv, shift=r)  # S^-1 = (H P H^T + R)^-1 (D1, D6)
        v = self.innovation
        np.subtract(y, self.J @ omega, out=v)  # v(k) = Delta chi / Ts - H J_v (eq. 7)
        # v^T S^-1 v on Python floats: at 3x3 that is a third of the time of two numpy calls
        a, b, c = v.tolist()
        (s00, s01, s02), (_, s11, s12), (_, _, s22) = Sinv.tolist()
        self.nis = nis = a * (s00 * a + 2.0 * (s01 * b + s02 * c)) + b * (s11 * b + 2.0 * s12 * c) + c * s22 * c
        if not self._gate.admit(nis):  # D9
            self.rejected += 1
            self._break()
            return
        np.matmul(PHt, Sinv, out=K)  # K_F = P H^T S^-1 (eq. 6)
        # D10, in place of eq. 12's V_k: the mean innovation of the last n <= N samples of an
        # unbroken run, against its prediction M_k + R / n^2 (the pose noise telescopes)
        run = self._v_run
        run.push(v)
        n = run.n
        x, y1, z = run.sum.tolist()
        tr_V = (x * x + y1 * y1 + z * z) / (n * n)  # tr vbar vbar^T
        tr_M = float(M[0, 0] + M[1, 1] + M[2, 2])  # tr M_k (eq. 11)
        spread = p.softening * (tr_M + M_TASK * r / (n * n))
        lam0 = tr_V / spread if spread > 0.0 else 1.0  # eq. 10
        self.lam = min(lam0, p.lambda_max) if lam0 >= 1.0 else 1.0  # eq. 13, D3
        self._r_taken = r  # S's R, which the covariance step uses (D1 below moves self.r on)
        self._unsettled = True
        # D1 first: v(k) restated with J_hat(k - 1), the estimate v(k - 1) was taken with
        vp = self._v_prev
        if p.r_adapt > 0.0 and vp is not None:
            x, y1, z = (self._dJ @ omega).tolist()
            dx, dy, dz = a + x - vp[0], b + y1 - vp[1], c + z - vp[2]
            sample = min(max((dx * dx + dy * dy + dz * dz) * p.r_margin / 9.0, self._r_lo), self._r_hi)
            self._n_r += 1
            d = max(p.r_adapt, 1.0 / (self._n_r + p.r_start)) if sample > r else p.r_adapt
            self.r = (1.0 - d) * r + d * sample
        self._v_prev = (a, b, c)  # also the covariance step's v(k): nothing breaks the run before it settles
        np.matmul(K, v, out=self._dJv)
        self._Jv += self._dJv  # J_v(k+1) = J_v(k) + K_F v (eq. 6)
        if not settle_later:
            self.settle()

    def settle(self) -> None:
        """The last update's covariance step, if it is still to do: P(k+1) from K_F, M_k, v, lambda."""
        if not self._unsettled:
            return
        self._unsettled = False
        p, lam, r, K = self.params, self.lam, self._r_taken, self._K
        v = self._v_prev
        assert v is not None  # the update that left this step set it, and only a later update resets it
        a, b, c = v
        vvT = self._vvT
        self._vvT_flat[:] = (a * a, a * b, a * c, b * a, b * b, b * c, c * a, c * b, c * c)  # v v^T, as np.outer
        C = self._C_window
        C.push(vvT)  # C(k) = 1/N sum of the last N v v^T (eq. 9)
        kC = np.multiply(C.sum, p.q_weight / C.n, out=self._C)  # kappa C (D8)
        # P(k+1) = (I - K H) P lambda + Q_k (eq. 6) = lambda P + K (kappa C - lambda S) K^T,
        # since K H P = K S K^T; one 24x24 product instead of two.
        D = np.multiply(self._M, -lam, out=self._D)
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
