"""Matplotlib figures of closed-loop runs (Agg backend: files only, no display needed).

Figures every system gets are here; the set written for one scenario, with the figures a
system registers, is :func:`clients.sim.experiment.plot_scenario`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def pyplot():
    """matplotlib.pyplot on the Agg backend (imported on first use, not with this module)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _label(rec) -> str:
    m = rec.metrics
    return f"{rec.controller} ({'ok' if m['success'] else 'FAIL'}, J={m['cost']:.3g})"


def plot_states(records, path: Path, title: str = "", state_names=None) -> Path:
    """One panel per plant state, one line per controller."""
    nx = records[0].x.shape[1]
    names = state_names or [f"x{i + 1}" for i in range(nx)]
    plt = pyplot()
    fig, axes = plt.subplots(nx, 1, figsize=(7, 2.2 * nx + 0.6), sharex=True, squeeze=False)
    for rec in records:
        for i in range(nx):
            axes[i, 0].plot(rec.t, rec.x[:, i], label=_label(rec) if i == 0 else None)
    for i in range(nx):
        axes[i, 0].set_ylabel(names[i])
        axes[i, 0].axhline(0.0, color="k", lw=0.5)
        axes[i, 0].grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(title or "states")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_inputs(records, path: Path, title: str = "") -> Path:
    """Controls (top) and disturbances (bottom), one line per controller."""
    plt = pyplot()
    fig, (au, aw) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for rec in records:
        n = len(rec.u)
        for j in range(rec.u.shape[1]):
            au.step(rec.t[:n], rec.u[:, j], where="post", label=f"{rec.controller} u{j + 1}")
        for j in range(rec.w.shape[1]):
            aw.plot(rec.t[:n], rec.w[:, j], label=f"{rec.controller} w{j + 1}")
    au.set_ylabel("u")
    aw.set_ylabel("w")
    aw.set_xlabel("t [s]")
    for a in (au, aw):
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")
    fig.suptitle(title or "controls and disturbances")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_phase(records, path: Path, title: str = "", ix: int = 0, iy: int = 1, names=("x1", "x2")) -> Path:
    """Phase portrait of two states (the COM x-position/velocity plot for biped3)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 5))
    for rec in records:
        ax.plot(rec.x[:, ix], rec.x[:, iy], label=_label(rec))
        ax.plot(rec.x[0, ix], rec.x[0, iy], "ko", ms=3)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.suptitle(title or "phase plot")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_step_times(records, path: Path, title: str = "") -> Path:
    """Per-step controller wall time (log scale) — where the online solves spend it."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3))
    for rec in records:
        st = np.maximum(np.asarray(rec.step_time_s) * 1e3, 1e-4)
        ax.semilogy(rec.t[: len(st)], st, ".", ms=2, label=rec.controller)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("controller time per step [ms]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.suptitle(title or "controller time per step")
    fig.tight_layout()
    return save_figure(fig, path)


def com_trajectory(rec) -> np.ndarray:
    """Horizontal COM position and velocity of a biped3 run, shape (len(t), 2).

    Uses the true torso mass of the run (θ(t) as applied; the last sample repeats the
    last applied value), so the COM is the plant's, not the controller's model's.
    """
    from offline.systems.biped3 import com_function

    com = com_function()
    th = np.asarray(rec.theta, float).reshape(len(rec.theta), -1)
    th = np.vstack([th, th[-1:]]) if len(th) else np.zeros((len(rec.x), 1))
    return np.array([[float(v) for v in com(x, th[min(k, len(th) - 1)])] for k, x in enumerate(rec.x)])


def plot_com_phase(records, path: Path, title: str = "") -> Path:
    """biped3: horizontal COM position vs velocity, one line per controller (thesis Fig. 6.2, 6.7)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 5))
    for rec in records:
        c = com_trajectory(rec)
        ax.plot(c[:, 0], c[:, 1], label=_label(rec))
        ax.plot(c[0, 0], c[0, 1], "ko", ms=3)
        if not rec.metrics["success"]:
            ax.plot(c[-1, 0], c[-1, 1], "rx", ms=6)
    ax.set_xlabel("x_com [m]")
    ax.set_ylabel("v_com [m/s]")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.axvline(0.0, color="k", lw=0.5)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.suptitle(title or "COM phase plot")
    fig.tight_layout()
    return save_figure(fig, path)


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` (parents created) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
    return path
