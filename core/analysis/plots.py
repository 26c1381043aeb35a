"""The paper's figures from a run log (``log.npz`` arrays), as PNG files.

Everything plotted is the simulated robot's state as the backend reports it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flatslip.core.analysis.metrics import commanded_path, path_offset
from flatslip.core.runtime.outputs import pyplot


def _save(plt, fig, path: Path) -> Path:
    """Lay out ``fig``, write it to ``path`` at the figures' one resolution, close it; ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")  # keeps every axis label inside
    plt.close(fig)
    return path

def _flight_spans(ax, t: np.ndarray, phase: np.ndarray) -> None:
    flight = phase == 0
    edges = np.flatnonzero(np.diff(flight.astype(int)))
    starts = [0] if flight[:1].any() else []
    starts += [i + 1 for i in edges if flight[i + 1]]
    for s in starts:
        e = s
        while e + 1 < len(flight) and flight[e + 1]:
            e += 1
        ax.axvspan(t[s], t[e], color="0.9", lw=0)


def plot_velocity_height(log: dict, path: Path, title: str = "") -> Path:
    """Fig. 3: forward CoM velocity and CoM height against time (flight phases shaded)."""
    plt = pyplot()
    t, v, z = log["t"], log["com_vel"][:, 0], log["com_pos"][:, 2]
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    for ax in (a1, a2):
        _flight_spans(ax, t, log["phase"])
    a1.plot(t, v, label="CoM forward velocity")
    a1.plot(t, log["cmd_vx"], "--", label="command")
    a1.set_ylabel("v_x [m/s]")
    a1.legend(loc="lower right")
    a2.plot(t, z, label="CoM height")
    a2.set_ylabel("z [m]")
    a2.set_xlabel("t [s]")
    if title:
        a1.set_title(title)
    return _save(plt, fig, path)


def plot_command_tracking(log: dict, path: Path, title: str = "", command: dict | None = None) -> Path:
    """Fig. 4: commanded against actual forward velocity.

    With ``command`` (``speed``, ``lateral`` and ``heading`` arrays at the log times, as
    :func:`flatslip.core.analysis.criteria.command_arrays` gives) whose lateral speed or heading
    is not zero, the CoM velocity is shown in the commanded heading frame, forward and lateral,
    each against its command; otherwise world v_x against the logged command (the paper's figure).
    """
    plt = pyplot()
    t, v = log["t"], np.asarray(log["com_vel"], float)
    framed = command is not None and (np.any(command["lateral"] != 0.0) or np.any(command["heading"] != 0.0))
    if not framed:
        fig, ax = plt.subplots(figsize=(8, 3.5))
        ax.plot(t, v[:, 0], label="actual CoM v_x")
        ax.plot(t, log["cmd_vx"], "--", label="command")
        ax.set_ylabel("v_x [m/s]")
        axes = [ax]
    else:
        psi = np.asarray(command["heading"], float)
        forward = v[:, 0] * np.cos(psi) + v[:, 1] * np.sin(psi)
        lateral = -v[:, 0] * np.sin(psi) + v[:, 1] * np.cos(psi)
        fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
        for ax, actual, cmd, name in ((axes[0], forward, command["speed"], "forward"),
                                      (axes[1], lateral, command["lateral"], "lateral")):
            ax.plot(t, actual, label=f"actual CoM {name} velocity (commanded heading frame)")
            ax.plot(t, cmd, "--", label="command")
            ax.set_ylabel(f"v_{name} [m/s]")
            ax.legend(loc="lower right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    if not framed:
        axes[0].legend()
    if title:
        axes[0].set_title(title)
    return _save(plt, fig, path)


def plot_push(log: dict, path: Path, lateral: bool, window: tuple[float, float] = (-1.0, 3.0), title: str = "") -> Path:
    """Figs. 5 and 6: forward velocity and CoM sagittal (x, z) or lateral (y) position around the impulse."""
    plt = pyplot()
    t = log["t"]
    t_push = float(log["pushes"][0, 0]) if len(log["pushes"]) else float(t[len(t) // 2])
    sel = (t >= t_push + window[0]) & (t <= t_push + window[1])
    fig, axes = plt.subplots(3 if not lateral else 2, 1, sharex=True, figsize=(8, 6))
    axes[0].plot(t[sel], log["com_vel"][sel, 0], label="CoM v_x")
    axes[0].plot(t[sel], log["cmd_vx"][sel], "--", label="command")
    axes[0].set_ylabel("v_x [m/s]")
    axes[0].legend(loc="lower right")
    if lateral:
        axes[1].plot(t[sel], log["com_pos"][sel, 1])
        axes[1].set_ylabel("CoM y [m]")
    else:
        axes[1].plot(t[sel], log["com_pos"][sel, 0])
        axes[1].set_ylabel("CoM x [m]")
        axes[2].plot(t[sel], log["com_pos"][sel, 2])
        axes[2].set_ylabel("CoM z [m]")
    for ax in axes:
        ax.axvline(t_push, color="r", lw=1)
    axes[-1].set_xlabel("t [s]")
    if title:
        axes[0].set_title(title)
    return _save(plt, fig, path)


def plot_estimation(log: dict, path: Path, robot=None, title: str = "") -> Path:
    """Estimated against true CoM velocity (x, y, z), and the CoM height error, against time.

    The estimated CoM is the controller's view: pinocchio at the logged estimate (``est_*``
    arrays, :func:`flatslip.core.analysis.metrics.estimated_com`); the truth is the simulator's.
    Flight phases are shaded.
    """
    from flatslip.core.analysis.metrics import estimated_com

    plt = pyplot()
    com_est, vel_est = estimated_com(log, robot)
    t = log["t"]
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(8, 8))
    for ax in axes:
        _flight_spans(ax, t, log["phase"])
    for i, (ax, name) in enumerate(zip(axes[:3], ("x", "y", "z"))):
        ax.plot(t, log["com_vel"][:, i], label="true (simulator)")
        ax.plot(t, vel_est[:, i], "--", label="estimated")
        ax.set_ylabel(f"CoM v_{name} [m/s]")
    axes[0].legend(loc="lower right")
    axes[3].plot(t, 1e3 * (com_est[:, 2] - log["com_pos"][:, 2]))
    axes[3].set_ylabel("CoM height error [mm]")
    axes[3].set_xlabel("t [s]")
    if title:
        axes[0].set_title(title)
    return _save(plt, fig, path)


def plot_top_view(log: dict, path: Path, command: dict | None = None, title: str = "") -> Path:
    """Top view: the CoM path, the footholds (where each foot touched down, from the simulator's
    contact flags and foot positions) and, with ``command``, the commanded path from the CoM's
    start (:func:`commanded_path`; ``command`` holds ``speed``, ``lateral`` and ``heading``
    arrays at the log times, as :func:`flatslip.core.analysis.criteria.command_arrays` gives).

    With ``command``, a panel below shows the CoM's signed distance from the commanded path
    against time (:func:`~flatslip.core.analysis.metrics.path_offset`, positive to the left of
    the path), and the top view marks where it is largest."""
    plt = pyplot()
    t, com = np.asarray(log["t"], float), np.asarray(log["com_pos"], float)
    if command is None:
        fig, ax = plt.subplots(figsize=(7, 6))
    else:
        fig, (ax, ax_d) = plt.subplots(2, 1, figsize=(7, 8), gridspec_kw={"height_ratios": [3, 1]})
        ref = commanded_path(t, command["speed"], command["lateral"], command["heading"], com[0, :2])
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="commanded path")
    ax.plot(com[:, 0], com[:, 1], lw=1.2, label="CoM")
    contact = np.asarray(log["contact"], bool)
    feet = np.asarray(log["foot_pos"], float)
    for foot, (name, marker) in enumerate((("left", "o"), ("right", "s"))):
        onset = np.flatnonzero(contact[1:, foot] & ~contact[:-1, foot]) + 1
        ax.plot(feet[onset, foot, 0], feet[onset, foot, 1], marker, ms=4, ls="none", label=f"{name} footholds")
    if command is not None:
        d = path_offset(log, command)
        k = int(np.argmax(np.abs(d)))
        ax.plot(com[k, 0], com[k, 1], "rx", ms=9, mew=2,
                label=f"farthest from the commanded path: {abs(d[k]):.3f} m at {t[k]:.1f} s")
        ax_d.axhline(0.0, color="k", ls="--", lw=1)
        ax_d.plot(t, 100.0 * d, lw=1)
        ax_d.plot(t[k], 100.0 * d[k], "rx", ms=8, mew=2)
        ax_d.set_xlabel("t [s]")
        ax_d.set_ylabel("from the path [cm]\n(+ left of it)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    return _save(plt, fig, path)
