"""Figures of plans: trajectories over the BS layout, per-slot rate and delta.

Every figure is built from :class:`coisac_env.plan.Plan` objects (optimizer output, episode
plans of the environments, users' own files), so learned and optimized plans are drawn alike.
"""

from __future__ import annotations

from collections.abc import Mapping

import matplotlib

matplotlib.use("Agg")  # files only; never a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from coisac_env.figures import save_figure  # noqa: E402  (re-exported: the one figure writer)
from coisac_env.plan import Plan  # noqa: E402

__all__ = ["plot_trajectories", "plot_slots", "plot_plans", "save_figure"]


def plot_trajectories(plans: Mapping[str, Plan], ax: plt.Axes | None = None) -> plt.Axes:
    """Trajectories of several plans over the BS layout of the first plan's scenario.

    Dots mark the slots, so slowing down shows as dots bunching up.
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(6.5, 5.5))
    first = next(iter(plans.values())).scenario
    bs = first.bs_xy
    ax.scatter(bs[:, 0], bs[:, 1], marker="^", s=140, c="black", label="BS", zorder=5)
    for m, (x, y) in enumerate(bs):
        ax.annotate(f"BS{m}", (x, y), textcoords="offset points", xytext=(6, 6))
    ax.scatter(first.start_xy[:, 0], first.start_xy[:, 1], marker="o", s=60, facecolors="none", edgecolors="k",
               label="start")  # fmt: skip
    ax.scatter(first.end_xy[:, 0], first.end_xy[:, 1], marker="s", s=60, facecolors="none", edgecolors="k",
               label="end")  # fmt: skip
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = ["-", "--", ":", "-."]
    for p, (name, plan) in enumerate(plans.items()):
        traj = plan.trajectory
        for k in range(traj.shape[1]):
            ax.plot(traj[:, k, 0], traj[:, k, 1], styles[k % len(styles)], color=colors[p % len(colors)],
                    marker=".", markersize=4, label=name if k == 0 else None)  # fmt: skip
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("UAV trajectories (line style = UAV, colour = plan)")
    return ax


def plot_slots(plans: Mapping[str, Plan], axes: np.ndarray | None = None) -> np.ndarray:
    """Per-slot sum rate R[n] and sensing fraction delta[n] of several plans (two stacked axes)."""
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for name, plan in plans.items():
        ev = plan.evaluate()
        n = np.arange(plan.scenario.num_slots)
        axes[0].plot(n, ev.rate_per_slot, marker=".", label=f"{name} ({ev.sum_rate:.1f})")
        axes[1].step(n, plan.delta, where="mid", label=name)
    axes[0].set_ylabel("R[n] (bits/s/Hz)")
    axes[0].legend(fontsize=8, title="plan (sum rate)", title_fontsize=8)
    axes[0].grid(alpha=0.3)
    axes[1].set_ylabel("delta[n]")
    axes[1].set_xlabel("slot n")
    axes[1].set_ylim(-0.02, 1.02)
    axes[1].grid(alpha=0.3)
    return axes


def plot_plans(plans: Mapping[str, Plan]) -> plt.Figure:
    """One figure: trajectories (left), per-slot rate and delta (right)."""
    fig = plt.figure(figsize=(13, 5.5))
    grid = fig.add_gridspec(2, 2, width_ratios=[1.1, 1])
    plot_trajectories(plans, fig.add_subplot(grid[:, 0]))
    top = fig.add_subplot(grid[0, 1])
    plot_slots(plans, np.array([top, fig.add_subplot(grid[1, 1], sharex=top)]))
    fig.tight_layout()
    return fig
