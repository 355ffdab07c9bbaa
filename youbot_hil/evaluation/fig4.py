"""A figure like the paper's Fig. 4, from any RunHistory (offline, live or recorded).

Panels: the xy path with the desired circle, each axis over time against its reference, the
control errors, the FREN gains, the joint velocities of the base and of the arm, and the
Jacobian error when the ground truth is known.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on robots, benches or CI

import matplotlib.pyplot as plt

from youbot_hil.evaluation.analysis import RunHistory
from youbot_hil.protocol.youbot import OMEGA_NAMES


def plot_fig4(history: RunHistory, path: Path, title: str = "") -> Path:
    """Draw the figure into path (PNG) and return path."""
    h = history
    fig = plt.figure(figsize=(13, 12))
    gs = fig.add_gridspec(4, 2)
    ax = fig.add_subplot(gs[0:2, 0])
    ax.plot(h.chi_d[:, 0], h.chi_d[:, 1], "k--", lw=1, label=r"$\chi_d$")
    ax.plot(h.chi[:, 0], h.chi[:, 1], "C0", lw=1.2, label=r"$\chi$")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("end-effector path")
    ax.legend(loc="upper right")
    ax = fig.add_subplot(gs[0, 1])
    for i, name in enumerate("xyz"):
        ax.plot(h.t, h.chi[:, i], f"C{i}", lw=1, label=name)
        ax.plot(h.t, h.chi_d[:, i], f"C{i}--", lw=0.8)
    ax.set_ylabel("position (m)")
    ax.set_title(r"axes: $\chi$ (solid), $\chi_d$ (dashed)")
    ax.legend(loc="upper right", ncol=3)
    ax = fig.add_subplot(gs[1, 1])
    e = h.e * 1e3
    for i, name in enumerate("xyz"):
        ax.plot(h.t, e[:, i], f"C{i}", lw=0.8, label=f"$e_{name}$")
    ax.set_ylabel("error (mm)")
    ax.set_title("control error e(k), eq. 26")
    ax.legend(loc="upper right", ncol=3)
    ax = fig.add_subplot(gs[2, 0])
    for i, name in enumerate("xyz"):
        ax.plot(h.t, h.G[:, i], f"C{i}", lw=0.8, label=f"$G_{name}$")
    ax.set_ylabel("gain")
    ax.set_title("FREN gains G(k), eq. 31")
    ax.legend(loc="upper right", ncol=3)
    ax = fig.add_subplot(gs[2, 1])
    for i in range(3):
        ax.plot(h.t, h.omega[:, i], f"C{i}", lw=0.8, label=OMEGA_NAMES[i])
    ax.set_ylabel("m/s, rad/s")
    ax.set_title("base velocities")
    ax.legend(loc="upper right", ncol=3)
    ax = fig.add_subplot(gs[3, 0])
    for i in range(3, 8):
        ax.plot(h.t, h.omega[:, i], f"C{i}", lw=0.8, label=OMEGA_NAMES[i])
    ax.set_ylabel("rad/s")
    ax.set_xlabel("t (s)")
    ax.set_title("arm joint velocities")
    ax.legend(loc="upper right", ncol=5, fontsize=7)
    if h.jacobian_error is not None:
        ax = fig.add_subplot(gs[3, 1])
        ax.plot(h.t, h.jacobian_error, "C3", lw=0.8)
        ax.set_ylabel(r"$\|\hat J - J\|_F / \|J\|_F$")
        ax.set_xlabel("t (s)")
        ax.set_title("Jacobian estimation error")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
