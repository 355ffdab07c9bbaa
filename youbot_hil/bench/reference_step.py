"""A straightforward, line-by-line implementation of one controller step (eqs. 5-13, 26-31).

It forms H(k) with a Kronecker product, inverts with numpy.linalg, keeps full matrices for Q,
the windows and the innovations' run, and evaluates all five memberships: the equations as one
would first type them. It is the baseline of ``youbot-hil bench step`` and, because it applies the same guards
(D1-D10) in the same order, the tests check the fast implementation against it number for number.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

from youbot_hil.control.controller import ControllerParams
from youbot_hil.protocol.joint_space import JointSpace

Array = NDArray[np.float64]


class ReferenceStep:
    """STKF + FREN + SMC, one cycle per call of ``step``."""

    def __init__(self, params: ControllerParams, J0: Array) -> None:
        self.p = params
        self.Jv = np.asarray(J0, dtype=float).reshape(24).copy()
        self.P = params.stkf.p0 * np.eye(24)
        self.window: deque[Array] = deque(maxlen=params.stkf.window)
        self.run: deque[Array] = deque(maxlen=params.stkf.window)  # D10: innovations of an unbroken run
        self.v_prev: Array | None = None  # D1: the last innovation, when the next sample follows it
        self.dJv = np.zeros(24)
        self.n_r = 0
        p = params.stkf
        ts = 0.005  # the loop period the tests and the step bench use
        self.r_spec = max(2.0 * (p.pose_sigma_m**2 + p.pose_resolution_m**2 / 12.0) / ts**2, 1e-12)
        self.r = self.r_spec
        self.over_gate = 0
        self.gate_open = 0
        self.e_prev: Array | None = None
        w = np.asarray(params.fren.width, dtype=float)
        self.centers = np.outer(w, np.array([-2.0, -1.0, 0.0, 1.0, 2.0]))
        self.width = w
        self.beta = np.asarray(params.fren.beta, dtype=float)
        self.omega_max = np.asarray(params.omega_max, dtype=float)
        self.T = JointSpace().to_drives  # omega (8) -> 9 drive velocities, the fixed wheel geometry
        self.omega_prev = np.zeros(8)

    def stkf(self, omega: Array, y: Array) -> None:
        """Eqs. 5-13 with D1-D10."""
        p = self.p.stkf
        if np.linalg.norm(omega) < p.omega_min:
            self.run.clear()
            self.v_prev = None
            return
        H = np.kron(np.eye(3), omega.reshape(1, 8))  # eq. 5
        R = self.r * np.eye(3)  # D1
        M = H @ self.P @ H.T  # eq. 11
        v = y - H @ self.Jv  # eq. 7
        in_gate = v @ np.linalg.inv(M + R) @ v <= p.nis_gate
        if self.gate_open > 0:  # D9: a change was seen, its next N samples are taken
            self.gate_open -= 1
        elif in_gate:  # D9
            self.over_gate = 0
        else:
            self.over_gate += 1
            if self.over_gate < p.nis_persist:
                self.run.clear()
                self.v_prev = None
                return
            self.gate_open = p.window
        K = self.P @ H.T @ np.linalg.inv(M + R)  # eq. 6
        self.window.append(np.outer(v, v))
        C = sum(self.window) / len(self.window)  # eq. 9
        Q = p.q_weight * K @ C @ K.T  # eq. 8
        self.run.append(v)
        n = len(self.run)
        vbar = np.sum(self.run, axis=0) / n  # D10: the run's mean innovation, in place of eq. 12's V
        b = (vbar @ vbar) / (p.softening * (np.trace(M) + 3 * self.r / n**2))  # eq. 10 with D10
        lam = min(b, p.lambda_max) if b >= 1.0 else 1.0  # eq. 13
        self.P = (np.eye(24) - K @ H) @ self.P * lam + Q + p.q_floor * np.eye(24)  # eq. 6
        self.P = (self.P + self.P.T) / 2.0
        tr = np.trace(self.P)
        if tr > p.p_max_trace:
            self.P = self.P * (p.p_max_trace / tr)
        if p.r_adapt > 0.0 and self.v_prev is not None:  # D1: second differences, bounded
            lo, hi = p.r_bounds[0] * self.r_spec, p.r_bounds[1] * self.r_spec
            d2 = v + self.dJv.reshape(3, 8) @ omega - self.v_prev  # v(k) with J_hat(k - 1), less v(k - 1)
            sample = float(np.clip(d2 @ d2 * p.r_margin / 9, lo, hi))
            self.n_r += 1
            d = max(p.r_adapt, 1 / (self.n_r + p.r_start)) if sample > self.r else p.r_adapt
            self.r = (1 - d) * self.r + d * sample
        self.v_prev = v
        self.dJv = K @ v
        self.Jv = self.Jv + self.dJv  # eq. 6

    def fren(self, e: Array) -> Array:
        """Eq. 31: triangles with shoulders, normalised, weighted by Table 1."""
        G = np.zeros(3)
        for i in range(3):
            ec = np.clip(e[i], self.centers[i, 0], self.centers[i, -1])
            mu = np.maximum(0.0, 1.0 - np.abs(ec - self.centers[i]) / self.width[i])
            mu = mu / mu.sum()
            G[i] = float(np.sum(self.beta[i] * mu))
        return G

    def step(self, chi: Array, chi_prev: Array, omega_meas: Array, chi_d: Array, chi_d_dot: Array, ts: float) -> Array:
        """One full cycle: estimator update, gains, sliding mode, damped pseudo-inverse, limits (no q)."""
        self.stkf(omega_meas, (chi - chi_prev) / ts)
        e = chi - chi_d  # eq. 26
        de = np.zeros(3) if self.e_prev is None else e - self.e_prev
        self.e_prev = e
        G = self.fren(e)  # eq. 31
        s = de + np.diag(G) @ e  # eq. 27
        nu = -np.tanh(s / self.p.smc.epsilon)  # eq. 28
        if self.p.smc.mode == "feedforward":
            nu = nu + chi_d_dot
        J = self.Jv.reshape(3, 8)
        smc = self.p.smc
        sigma_min = np.linalg.svd(J, compute_uv=False).min()
        d2 = smc.damping**2
        if sigma_min < smc.singular_threshold:  # variable damping near singularities
            d2 += max(0.0, smc.damping_max**2 - d2) * (1.0 - (sigma_min / smc.singular_threshold) ** 2)
        omega: Array = J.T @ np.linalg.inv(J @ J.T + d2 * np.eye(3)) @ nu  # eq. 29
        act = self.p.actuators  # limits: speed over omega and the 9 drives, then acceleration
        worst = max(np.max(np.abs(omega) / self.omega_max), np.max(np.abs(self.T @ omega) / np.array(act.speed_max)))
        if worst > 1.0:
            omega = omega / worst
        change = np.max(np.abs(self.T @ (omega - self.omega_prev)) / (np.array(act.accel_max) * ts))
        if change > 1.0:
            omega = self.omega_prev + (omega - self.omega_prev) / change
        self.omega_prev = omega
        return omega
