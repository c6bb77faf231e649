"""``rgb_array`` frames of a CoISAC episode (matplotlib Agg canvas -> numpy array).

A frame shows the BSs (triangles), every UAV's trajectory so far (lines), current position
(dot) and end point (cross); the current beam scan as, for every BS, the ground footprint
of each codebook beam at the UAVs' altitude (dots, larger and darker for more sensing power
in the last slot); and the MI budget bar (collected / R^MI_min) with the slot counter.
"""

from __future__ import annotations

import numpy as np

from coisac_env.physics.geometry import codebook_angles
from coisac_env.sim import Simulator, SlotResult

__all__ = ["render_frame"]


def render_frame(sim: Simulator, env: int = 0, last: SlotResult | None = None, size_px: int = 480) -> np.ndarray:
    """One (H, W, 3) uint8 frame of environment ``env`` of ``sim``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    sc = sim.scenario
    dpi = 80
    fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.08, 0.16, 0.88, 0.78))
    bar = fig.add_axes((0.08, 0.05, 0.88, 0.04))
    played = int(sim.slot[env])
    bs = sim.bs[env]
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]
    # beam scan of the last slot: footprints of the codebook beams at the mean altitude
    if played > 0:
        theta, phi = codebook_angles(sc.codebook)
        h = float(np.mean(sc.altitudes))
        r = h * np.tan(np.minimum(theta, np.deg2rad(80.0)))
        power = sim.history_sense[env, played - 1]  # (M, B)
        top = max(float(power.max()), 1e-300)
        for m in range(sc.num_bs):
            w = power[m] / top
            ax.scatter(
                bs[m, 0] + r * np.cos(phi), bs[m, 1] + r * np.sin(phi), s=2 + 30 * w, c="0.5", alpha=0.15 + 0.6 * w,
                linewidths=0,
            )  # fmt: skip
    ax.scatter(bs[:, 0], bs[:, 1], marker="^", s=120, c="k", label="BS", zorder=3)
    traj = sim.history_traj[env, :played]
    for k in range(sc.num_uavs):
        c = colors[k % len(colors)]
        path = np.vstack([traj[:, k], sim.pos[env, k][None]]) if played else sim.pos[env, k][None]
        ax.plot(path[:, 0], path[:, 1], "-", c=c, lw=1.5)
        ax.plot(*sim.pos[env, k], "o", c=c, ms=7)
        ax.plot(*sim.end[env, k], "x", c=c, ms=9, mew=2)
    pts = np.vstack([bs, sim.start[env], sim.end[env]])
    lo, hi = pts.min(axis=0) - 80, pts.max(axis=0) + 80
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"slot {played}/{sc.num_slots}   sum rate {sim.total_rate[env]:.1f} bit/s/Hz")
    frac = sim.mi_bits[env] / sim.mi_min_bits if sim.mi_min_bits > 0 else 1.0
    bar.barh([0], [min(frac, 1.0)], color="tab:green" if frac >= 1 else "tab:orange")
    bar.set_xlim(0, 1)
    bar.set_yticks([])
    bar.set_xticks([0, 0.5, 1.0])
    bar.set_title(f"radar MI {sim.mi_bits[env]:.1f} / {sim.mi_min_bits:.0f} bits", fontsize=8)
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return img
