"""The youBot's kinematics: 5-DOF arm on a 3-DOF omnidirectional base (the world's truth).

Forward kinematics and the analytic 3x8 Jacobian of the end-effector position with respect to
omega = (vx, vy, wz of the base in its own frame, 5 arm joint rates), from the public
youbot_description numbers. Joint angles theta are measured from the "candle" pose (arm
straight up), so theta = 0 is the middle of the joint ranges; the URDF's angles are
q = offset -/+ theta (offsets 170, 65, -146, 102.5, 167.5 deg).

Joints 2-4 share one pitch axis, so the arm is planar after joint 1: the closed forms below
are that planar chain. The tool point sits on joint 5's axis, so joint 5 never moves it (its
Jacobian column is zero, a property the estimator has to live with). ``link_scale`` stretches
the links (the emulator's model-mismatch fault).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from youbot_hil.protocol.youbot import ARM_MOUNT

Array = NDArray[np.float64]

DEG = math.pi / 180.0
PAPER_HOME = (0.1430, 0.0, 0.6480)  #: the paper's chi(0)


@dataclass(frozen=True)
class ArmGeometry:
    """Link offsets of youbot_description (m) and joint limits around the candle pose (rad)."""

    mount: tuple[float, float, float] = ARM_MOUNT  # base_link -> arm_link_0
    j1: tuple[float, float] = (0.024, 0.096)  # arm_link_0 -> joint 1 (x, z)
    j2: tuple[float, float] = (0.033, 0.019)  # link 1 -> joint 2 (x, z)
    l3: float = 0.155  # link 2 -> joint 3
    l4: float = 0.135  # link 3 -> joint 4
    j5: tuple[float, float] = (-0.002, 0.130)  # link 4 -> joint 5 (x, z)
    # Tool point on joint 5's axis past its flange, chosen so that the candle pose is at the
    # paper's home height z = 0.648 (the paper's model omits the URDF's x offsets).
    tool: float = 0.067
    droop: float = 0.0  # rad added to joint 2's pitch (an arm bent down by a payload)
    lower: tuple[float, ...] = (-169 * DEG, -65 * DEG, -151 * DEG, -102.5 * DEG, -167.5 * DEG)
    upper: tuple[float, ...] = (169 * DEG, 90 * DEG, 146 * DEG, 102.5 * DEG, 167.5 * DEG)

    def scaled(self, link_scale: float) -> ArmGeometry:
        """The same arm with links 2-5 and the tool stretched by link_scale (model mismatch)."""
        return replace(
            self,
            l3=self.l3 * link_scale,
            l4=self.l4 * link_scale,
            j5=(self.j5[0], self.j5[1] * link_scale),
            tool=self.tool * link_scale,
        )


class YoubotKinematics:
    """chi = f(base pose, theta) and J = d chi / d omega, in the world frame."""

    def __init__(self, geometry: ArmGeometry | None = None) -> None:
        self.geometry = geometry or ArmGeometry()

    def _plane(self, theta: Array) -> tuple[float, float, float, float, list[float], list[float]]:
        """Planar chain after joint 1: reach r, height h, and their derivatives wrt theta 2-4."""
        g = self.geometry
        t2, t3, t4 = float(theta[1]) + g.droop, float(theta[2]), float(theta[3])
        p2, p3, p4 = t2, t2 + t3, t2 + t3 + t4
        s2, c2, s3, c3, s4, c4 = (
            math.sin(p2),
            math.cos(p2),
            math.sin(p3),
            math.cos(p3),
            math.sin(p4),
            math.cos(p4),
        )
        x5, z5 = g.j5[0], g.j5[1] + g.tool
        # link 4 -> tool point, rotated by the cumulative pitch p4
        r4, h4 = x5 * c4 + z5 * s4, -x5 * s4 + z5 * c4
        dr4, dh4 = -x5 * s4 + z5 * c4, -x5 * c4 - z5 * s4
        r = g.j2[0] + g.l3 * s2 + g.l4 * s3 + r4
        h = g.j2[1] + g.l3 * c2 + g.l4 * c3 + h4
        dr = [g.l3 * c2 + g.l4 * c3 + dr4, g.l4 * c3 + dr4, dr4]
        dh = [-g.l3 * s2 - g.l4 * s3 + dh4, -g.l4 * s3 + dh4, dh4]
        c1, s1 = math.cos(float(theta[0])), math.sin(float(theta[0]))
        return c1, s1, r, h, dr, dh

    def arm_position(self, theta: Array) -> Array:
        """End-effector position in the base frame."""
        g = self.geometry
        c1, s1, r, h, _, _ = self._plane(theta)
        return np.array([g.mount[0] + g.j1[0] + c1 * r, g.mount[1] + s1 * r, g.mount[2] + g.j1[1] + h])

    def position(self, base: Array, theta: Array) -> Array:
        """End-effector position chi in the world frame; base = (x, y, phi)."""
        p = self.arm_position(theta)
        c, s = math.cos(float(base[2])), math.sin(float(base[2]))
        return np.array([base[0] + c * p[0] - s * p[1], base[1] + s * p[0] + c * p[1], p[2]])

    def jacobian(self, base: Array, theta: Array, out: Array | None = None) -> Array:
        """J (3x8) with chi_dot = J omega, omega = (vx, vy, wz in the base frame, theta_dot)."""
        g = self.geometry
        J = out if out is not None else np.zeros((3, 8))
        c1, s1, r, _, dr, dh = self._plane(theta)
        px, py = g.mount[0] + g.j1[0] + c1 * r, g.mount[1] + s1 * r
        c, s = math.cos(float(base[2])), math.sin(float(base[2]))
        J[:, 0] = (c, s, 0.0)  # vx along the base's x axis
        J[:, 1] = (-s, c, 0.0)  # vy along the base's y axis
        J[:, 2] = (-(s * px + c * py), c * px - s * py, 0.0)  # wz: z x (R p)
        ax, ay = -s1 * r, c1 * r  # joint 1: rotation about z of the arm plane
        J[:, 3] = (c * ax - s * ay, s * ax + c * ay, 0.0)
        for i in range(3):  # joints 2-4 in the arm plane
            bx, by = c1 * dr[i], s1 * dr[i]
            J[:, 4 + i] = (c * bx - s * by, s * bx + c * by, dh[i])
        J[:, 7] = 0.0  # joint 5 turns the tool about its own axis
        return J
