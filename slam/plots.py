"""Figures of a flight, laid out as the paper draws them (Figs. 6-13), and the one way every
``slam`` figure is written (:func:`save_figure`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from hwsim.support import atomic_path

__all__ = ["Curve", "plot_flights", "plot_trajectory", "plot_drift", "pyplot", "save_figure"]


def pyplot():
    """matplotlib's pyplot on the Agg backend (files only: no display is needed or opened)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, path: str | os.PathLike, title: str = "", dpi: int = 110) -> Path:
    """Write ``fig`` to ``path`` as a PNG and close it: ``title`` as its suptitle (none if
    empty), a tight layout, written atomically (whole or not at all) and without the
    matplotlib version in its metadata, so the same figure gives the same bytes."""
    import matplotlib.pyplot as plt

    out = Path(path)
    try:
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        with atomic_path(out, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=dpi, metadata={"Software": None})
    finally:
        plt.close(fig)
    return out


class Curve(NamedTuple):
    """One line of :func:`plot_flights`: positions (N, 3) [m], a matplotlib format string,
    a line width, a legend label, and whether the 3-D panel draws it too."""

    xyz_m: np.ndarray
    style: str
    lw: float
    label: str
    in_3d: bool = True


def plot_flights(path: str | os.PathLike, curves: Sequence[Curve], title: str = "") -> Path:
    """A PNG of flights as the paper draws them (Figs. 6-13, 12-13): (a) 3-D, (b) x-y at equal
    scale, (c) x-z; the launch (the first curve's first point) marked in black."""
    plt = pyplot()
    curves = [c._replace(xyz_m=np.asarray(c.xyz_m, float)) for c in curves]
    fig = plt.figure(figsize=(13, 4.2))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    for c in curves:
        if c.in_3d:
            ax3.plot(c.xyz_m[:, 0], c.xyz_m[:, 1], c.xyz_m[:, 2], c.style, lw=c.lw, label=c.label)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title("(a) 3-D")
    launch = curves[0].xyz_m[0]
    for k, (j, name) in enumerate([(1, "y"), (2, "z")]):
        ax = fig.add_subplot(1, 3, 2 + k)
        for c in curves:
            ax.plot(c.xyz_m[:, 0], c.xyz_m[:, j], c.style, lw=c.lw, label=c.label)
        ax.plot(launch[0], launch[j], "ko", ms=4, label="launch")
        ax.set_xlabel("x [m]")
        ax.set_ylabel(f"{name} [m]")
        ax.set_title(f"({'bc'[k]}) x-{name}")
        ax.grid(True, alpha=0.3)
        if name == "y":
            ax.set_aspect("equal", adjustable="datalim")
    fig.axes[1].legend(loc="best", fontsize=8)
    return save_figure(fig, path, title=title)


def plot_trajectory(path: str | os.PathLike, position_xyz_m: np.ndarray, title: str = "",
                    estimate_xyz_m: np.ndarray | None = None) -> Path:
    """A PNG of a flight (red) and, if given, its estimate (blue dashed, not in the 3-D
    panel): :func:`plot_flights`."""
    curves = [Curve(position_xyz_m, "r-", 1.5, "ground truth")]
    if estimate_xyz_m is not None:
        curves.append(Curve(estimate_xyz_m, "b--", 1.2, "estimate", in_3d=False))
    return plot_flights(path, curves, title=title)


def plot_drift(path: str | os.PathLike, drift: dict, quantiles, title: str = "") -> Path:
    """A PNG of the pose cells' memristance against time: per network, the quantiles of M
    over its cells (docs/design.md#memristor-drift)."""
    plt = pyplot()
    t = np.asarray(drift["t_s"], float)
    nets = [k for k in ("pose_cells_xyz", "pose_cells_yaw") if k in drift]
    rates = all(f"{k}_spikes_per_step" in drift for k in nets)
    fig, axes = plt.subplots(2 if rates else 1, len(nets), figsize=(6 * len(nets), 6.4 if rates else 3.6),
                             sharex=True, squeeze=False)
    if rates:
        # the packet's activity: spikes per neuron step, each frame (it fades if cells drift out)
        for ax, name in zip(axes[1], nets):
            ax.plot(t, np.asarray(drift[f"{name}_spikes_per_step"], float), lw=0.8, color="tab:purple")
            ax.set_xlabel("flight time [s]")
            ax.grid(True, alpha=0.3)
        axes[1][0].set_ylabel("spikes per step")
    for ax, name in zip(axes[0], nets):
        m = np.asarray(drift[name], float)
        for j, q in enumerate(quantiles):
            ax.plot(t, m[:, j] * 1e-3, lw=1.2, label="min" if q == 0 else f"{q:.0%} quantile")
        if not rates:
            ax.set_xlabel("flight time [s]")
        ax.set_title(name)
        ax.grid(True, alpha=0.3)
    axes[0][0].set_ylabel("M [kohm]")
    axes[0][0].legend(loc="best", fontsize=8)
    return save_figure(fig, path, title=title, dpi=100)
