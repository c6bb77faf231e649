"""Section IV of the paper as sweeps and figures, plus a generated fidelity report.

``coisac paper-figures --out DIR [--quick] [--backend local|ray] [--workers N]`` builds every
point of :func:`figure_points` (one sweep through :mod:`eval.sweep`, so points shared by
figures are solved once and reruns reuse the cache), then draws from the plan files:

=====================  ======================================================================
``trajectories.png``   setting 1 and 2 x R_min 60 and 100 bits (proposed, P = 10 W)
``slots.png``          setting 1, R_min = 60: per-slot speed, rate and comm power per UAV
``rate_vs_power.png``  five schemes, R_min = 60, P = P^c_max = P^s_max (infeasible marked)
``rate_vs_mi.png``     five schemes, P = 10 W (infeasible marked)
``mi_sensitivity.png`` K = 3, R_min in {60, 80, 100, 120}: rate, delta summary, powers, delta heatmap
``k_sensitivity.png``  K in {2, 3, 4}, R_min = 100: rate, delta, pairwise distances, powers
``k_trajectories.png`` the trajectories for each K
``radar_gain.png``     the largest MI the optimizer finds vs P for several ``radar_ref_gain``:
                       where uniform-power's infeasibility region appears
=====================  ======================================================================

``DIR/points.csv`` (and ``points.json``) has one row per (figure, run) with the columns of
:data:`eval.sweep.COLUMNS`; ``DIR/fidelity.md`` sets each claim of Section IV beside our
number, a verdict (reproduced / partly / not) and the reason, computed from these runs.

Every rate and MI comes from :meth:`coisac_env.plan.Plan.evaluate`; the summaries here
(speeds, powers, distances, delta statistics) read the plan's own variables.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eval.sweep import Point

__all__ = ["Grid", "GRIDS", "figure_points", "main", "SCHEMES_ORDER"]

#: The five schemes in the paper's order (proposed first).
SCHEMES_ORDER = ("proposed", "best-server", "uniform-time", "static", "uniform-power")
LABELS = {
    "proposed": "Proposed",
    "best-server": "Dynamic best-server",
    "uniform-time": "Uniform time division",
    "static": "Static trajectory",
    "uniform-power": "Uniform power",
}
#: The MI budget of the largest-MI runs: unreachable, so the optimizer reports the largest MI it found.
MI_PROBE_BITS = 1e5


@dataclass(frozen=True)
class Grid:
    """The values a figure set sweeps, and the optimizer options of every run.

    Attributes:
        options: :func:`optimizer.solve` options (search level, ``max_iter``).
        powers_w: P = P^c_max = P^s_max values of the rate-vs-power figure (R_min = 60).
        mi_bits: R_min values of the rate-vs-MI figure (P = 10 W).
        mi_sens_bits: R_min values of the MI sensitivity (K = 3, proposed).
        gains: ``radar_ref_gain`` values of the radar-gain sweep.
        gain_powers: {scheme: powers} of the radar-gain sweep.
        overrides: scenario overrides applied to every run (tests use a tiny mission).
        traj_mi_bits: the two R_min of the trajectory figure (the paper's 60 and 100).
        power_mi_bits: R_min of the rate-vs-power figure and the slot figure (60).
        k_mi_bits: R_min of the K sensitivity (100).
    """

    options: Mapping[str, Any]
    powers_w: tuple[float, ...]
    mi_bits: tuple[float, ...]
    mi_sens_bits: tuple[float, ...] = (60.0, 80.0, 100.0, 120.0)
    gains: tuple[float, ...] = (1000.0, 1.0, 0.2, 0.15, 0.1)
    gain_powers: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    overrides: Mapping[str, Any] = field(default_factory=dict)
    traj_mi_bits: tuple[float, float] = (60.0, 100.0)
    power_mi_bits: float = 60.0
    k_mi_bits: float = 100.0


GRIDS = {
    # --quick: the paper's AO-SCA alone (no global search), one AO iteration per start
    "quick": Grid(
        options={"search": "none", "max_iter": 1},
        powers_w=(2.0, 10.0, 18.0),
        mi_bits=(20.0, 60.0, 100.0, 200.0),
        gain_powers={"uniform-power": (2.0, 10.0, 16.0, 18.0), "proposed": (2.0, 10.0)},
    ),
    # the full set: the default search level (fast) and AO iterations (10)
    "full": Grid(
        options={"search": "fast"},
        powers_w=(2.0, 6.0, 10.0, 14.0, 18.0),
        mi_bits=(20.0, 60.0, 100.0, 150.0, 200.0, 250.0),
        gain_powers={"uniform-power": (2.0, 6.0, 10.0, 14.0, 16.0, 18.0), "proposed": (2.0, 6.0, 10.0, 14.0, 18.0)},
    ),
}


def _pt(figure: str, scenario: str, scheme: str, grid: Grid, **sets: Any) -> Point:
    return Point(scenario=scenario, set={**grid.overrides, **sets}, scheme=scheme, options=grid.options,
                 labels={"figure": figure})  # fmt: skip


def figure_points(grid: Grid) -> list[Point]:
    """Every run of the figure set (a point may appear under several figures; the sweep
    solves it once)."""
    o = grid
    pts = []
    for setting in ("paper-1", "paper-2"):
        for r in grid.traj_mi_bits:
            pts.append(_pt("trajectories", setting, "proposed", o, mi_min_bits=r, p_max_w=10.0))
    pts.append(_pt("slots", "paper-1", "proposed", o, mi_min_bits=grid.power_mi_bits, p_max_w=10.0))
    for p in grid.powers_w:
        for s in SCHEMES_ORDER:
            pts.append(_pt("rate_vs_power", "paper-1", s, o, mi_min_bits=grid.power_mi_bits, p_max_w=p))
    for r in grid.mi_bits:
        for s in SCHEMES_ORDER:
            pts.append(_pt("rate_vs_mi", "paper-1", s, o, mi_min_bits=r, p_max_w=10.0))
    for r in grid.mi_sens_bits:
        pts.append(_pt("mi_sensitivity", "paper-1", "proposed", o, mi_min_bits=r, p_max_w=10.0))
    for name in ("paper-1-k2", "paper-1", "paper-1-k4"):
        pts.append(_pt("k_sensitivity", name, "proposed", o, mi_min_bits=grid.k_mi_bits, p_max_w=10.0))
    for g in grid.gains:
        for s, powers in grid.gain_powers.items():
            for p in powers:
                pts.append(_pt("radar_gain", "paper-1", s, o, mi_min_bits=MI_PROBE_BITS, p_max_w=p, radar_ref_gain=g))
    return pts


def warm_start_points(
    points: Sequence[Point], records: Sequence[Mapping[str, Any]], out: Path
) -> list[tuple[int, Point]]:
    """(index of proposed's point, the same point warm-started) wherever a benchmark's feasible
    plan beats proposed's at the same figure point: every benchmark plan is feasible for the
    proposed problem, so the proposed solve is re-run with it as an extra start
    (``init_plan``); the better of the two proposed records is kept."""
    groups: dict[str, list[int]] = {}
    for i, p in enumerate(points):
        groups.setdefault(json.dumps([p.labels.get("figure"), p.scenario, dict(p.set)], sort_keys=True), []).append(i)
    warm = []
    for idx in groups.values():
        mine = [i for i in idx if points[i].scheme == "proposed"]
        rivals = [i for i in idx if points[i].scheme != "proposed" and _rate(records[i]) is not None
                  and records[i].get("plan")]  # fmt: skip
        if len(mine) != 1 or not rivals:
            continue
        best = max(rivals, key=lambda i: _rate(records[i]))
        own = _rate(records[mine[0]])
        if own is not None and own >= _rate(records[best]):
            continue
        p = points[mine[0]]
        options = {**dict(p.options), "init_plan": str((out / records[best]["plan"]).resolve())}
        warm.append((mine[0], Point(scenario=p.scenario, set=dict(p.set), scheme="proposed", options=options,
                                    labels=dict(p.labels))))  # fmt: skip
    return warm


# --- reading the runs ---------------------------------------------------------------------
class Runs:
    """The sweep's records by figure, with their plans loaded on demand."""

    def __init__(self, out: Path, points: Sequence[Point], records: Sequence[Mapping[str, Any]]):
        self.out = out
        self.rows = [{**rec, "figure": p.labels["figure"], "set": dict(p.set), "scenario": p.scenario}
                     for p, rec in zip(points, records, strict=True)]  # fmt: skip
        self._plans: dict[str, Any] = {}

    def of(self, figure: str, **match: Any) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["figure"] == figure and all(r.get(k) == v for k, v in match.items())]

    def one(self, figure: str, **match: Any) -> dict[str, Any] | None:
        found = self.of(figure, **match)
        return found[0] if found else None

    def plan(self, row: Mapping[str, Any] | None):
        from coisac_env.plan import read_plan

        if row is None or not row.get("plan"):
            return None
        if row["plan"] not in self._plans:
            self._plans[row["plan"]] = read_plan(self.out / row["plan"])
        return self._plans[row["plan"]]


def plan_summary(plan) -> dict[str, Any]:
    """Per-slot and mission summaries of a plan (its own variables; rates from evaluate()).

    Returns a dict of: ``speed`` (N-1, K) m/s; ``rate_uav`` (N, K) and ``rate`` (N,) bits/s/Hz;
    ``comm_uav`` (N, K) W (sum over BSs of eta^c_mk); ``comm_bs`` (N,) W (mean over BSs of
    sum_k eta^c_mk); ``sense_bs`` (N,) W (mean over BSs of the time-averaged sensing power
    delta/(QL) sum_b eta^s_mb, <= P^s_max); ``delta`` (N,); ``pair_dist`` (N, pairs) m (3-D);
    ``bs_dist`` (N, K) m (horizontal distance to the nearest BS); ``sum_rate``, ``radar_mi``.
    """
    sc = plan.scenario
    ev = plan.evaluate()
    traj = plan.trajectory
    speed = np.linalg.norm(np.diff(traj, axis=0), axis=-1) / sc.slot_s
    sp = plan.sensing_power.reshape(sc.num_slots, sc.num_bs, -1)
    sense_bs = (plan.delta[:, None] * sp.sum(axis=-1) / sp.shape[-1]).mean(axis=1)
    k = sc.num_uavs
    iu = np.triu_indices(k, 1)
    pos = np.concatenate([traj, np.broadcast_to(sc.altitudes[None, :, None], (sc.num_slots, k, 1))], axis=-1)
    pair = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)[:, iu[0], iu[1]]
    bs_dist = np.linalg.norm(traj[:, :, None] - sc.bs_xy[None, None], axis=-1).min(axis=-1)
    return {
        "speed": speed,
        "rate_uav": ev.rate_per_uav,
        "rate": ev.rate_per_slot,
        "comm_uav": plan.comm_power.sum(axis=1),
        "comm_bs": plan.comm_power.sum(axis=2).mean(axis=1),
        "sense_bs": sense_bs,
        "delta": plan.delta,
        "pair_dist": pair,
        "bs_dist": bs_dist,
        "sum_rate": ev.sum_rate,
        "radar_mi": ev.radar_mi,
        "feasible": ev.feasible,
    }


# --- figures ------------------------------------------------------------------------------
def _plt():
    from eval import plots  # selects the Agg backend

    return plots.plt


def fig_trajectories(runs: Runs, cases: Sequence[tuple[str, dict]], title: str):
    from eval.plots import plot_trajectories

    plt = _plt()
    cols = 2 if len(cases) == 4 else max(len(cases), 1)
    rows_n = math.ceil(len(cases) / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(6.0 * cols, 5.0 * rows_n), squeeze=False)
    for ax, (label, row) in zip(axes.flat, cases, strict=True):
        plan = runs.plan(row)
        if plan is None:
            ax.text(0.5, 0.5, f"{label}\ninfeasible / failed", ha="center", va="center", transform=ax.transAxes)
            ax.set_axis_off()
            continue
        plot_trajectories({"proposed": plan}, ax=ax)
        ax.set_title(f"{label}\nsum rate {row['sum_rate']:.1f} bits/s/Hz, MI {row['radar_mi']:.1f} bits", fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def fig_slots(runs: Runs):
    plt = _plt()
    row = runs.one("slots")
    plan = runs.plan(row)
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 8.0), sharex=True)
    if plan is None:
        axes[0].set_title("setting 1, R_min = 60 bits: infeasible / failed")
        return fig
    s = plan_summary(plan)
    n = np.arange(plan.scenario.num_slots)
    for k in range(plan.scenario.num_uavs):
        axes[0].plot(n[:-1] + 0.5, s["speed"][:, k], marker=".", label=f"UAV {k + 1}")
        axes[1].plot(n, s["rate_uav"][:, k], marker=".", label=f"UAV {k + 1}")
        axes[2].plot(n, s["comm_uav"][:, k], marker=".", label=f"UAV {k + 1}")
    axes[0].axhline(plan.scenario.v_max_mps, color="k", ls=":", lw=1, label="V_max")
    axes[1].plot(n, s["rate"], color="k", lw=1.5, label="sum")
    axes[2].plot(n, s["comm_uav"].sum(axis=1), color="k", lw=1.5, label="total")
    axes[0].set_ylabel("speed (m/s)")
    axes[1].set_ylabel("rate (bits/s/Hz)")
    axes[2].set_ylabel("comm power to UAV,\nsum over BSs (W)")
    axes[2].set_xlabel("slot n")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=5)
    axes[0].set_title(f"Setting 1, R_min = 60 bits, P = 10 W (proposed): sum rate {s['sum_rate']:.1f} bits/s/Hz")
    fig.tight_layout()
    return fig


def _scheme_curves(ax, runs: Runs, figure: str, xkey: str, xlabel: str):
    """Sum rate vs ``xkey`` per scheme; infeasible points as red crosses on the x axis."""
    marks = dict(zip(SCHEMES_ORDER, "osD^v", strict=True))
    bad_x = []
    for s in SCHEMES_ORDER:
        rows = sorted(runs.of(figure, scheme=s), key=lambda r: r[xkey])
        xs = [r[xkey] for r in rows if r["feasible"]]
        ys = [r["sum_rate"] for r in rows if r["feasible"]]
        ax.plot(xs, ys, marker=marks[s], label=LABELS[s])
        bad_x += [(r[xkey], s) for r in rows if not r["feasible"]]
    ymin = ax.get_ylim()[0]
    for i, (x, _s) in enumerate(bad_x):
        ax.scatter([x], [ymin], marker="x", s=70, color="red", zorder=6,
                   label="infeasible (scheme in the note)" if i == 0 else None)  # fmt: skip
    if bad_x:
        note = "; ".join(f"{LABELS[s]} at {x:g}" for x, s in bad_x)
        ax.text(0.01, 0.01, f"infeasible: {note}", transform=ax.transAxes, fontsize=7, color="red", va="bottom",
                wrap=True)  # fmt: skip
    ax.set_xlabel(xlabel)
    ax.set_ylabel("sum rate (bits/s/Hz, summed over slots)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def fig_rate_vs(runs: Runs, figure: str, xkey: str, xlabel: str, title: str):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.0, 5.0))
    _scheme_curves(ax, runs, figure, xkey, xlabel)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def _sweep_summary(runs: Runs, figure: str, rows: Sequence[Mapping[str, Any]]):
    out = []
    for r in rows:
        plan = runs.plan(r)
        out.append(None if plan is None else plan_summary(plan))
    return out


def fig_mi_sensitivity(runs: Runs):
    plt = _plt()
    rows = sorted(runs.of("mi_sensitivity"), key=lambda r: r["mi_min_bits"])
    sums = _sweep_summary(runs, "mi_sensitivity", rows)
    ok = [(r, s) for r, s in zip(rows, sums, strict=True) if s is not None]
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    x = [r["mi_min_bits"] for r, _ in ok]
    axes[0, 0].plot(x, [s["sum_rate"] for _, s in ok], marker="o")
    axes[0, 0].set_ylabel("sum rate (bits/s/Hz)")
    axes[0, 0].set_title("(a) communication rate")
    axes[0, 1].plot(x, [s["delta"].mean() for _, s in ok], marker="o", label="mean delta")
    axes[0, 1].plot(x, [s["delta"].max() for _, s in ok], marker="s", label="max delta")
    axes[0, 1].set_ylabel("delta")
    axes[0, 1].set_ylim(-0.02, 1.05)
    axes[0, 1].set_title("(b) time-division summary")
    axes[1, 0].plot(x, [s["comm_bs"].mean() for _, s in ok], marker="o", label="comm, per BS (sum_k eta^c)")
    axes[1, 0].plot(x, [s["sense_bs"].mean() for _, s in ok], marker="s", label="sensing, per BS (time-averaged)")
    axes[1, 0].set_ylabel("mean power (W)")
    axes[1, 0].set_title("(c) power allocation")
    for ax in (axes[0, 0], axes[0, 1], axes[1, 0]):
        ax.set_xlabel("R_min (bits)")
        ax.grid(alpha=0.3)
    axes[0, 1].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    if ok:
        heat = np.array([s["delta"] for _, s in ok])
        im = axes[1, 1].imshow(heat, aspect="auto", cmap="viridis", vmin=0, vmax=1, interpolation="nearest")
        axes[1, 1].set_yticks(range(len(ok)), [f"{v:g}" for v in x])
        fig.colorbar(im, ax=axes[1, 1], label="delta[n]")
    axes[1, 1].set_xlabel("slot n")
    axes[1, 1].set_ylabel("R_min (bits)")
    axes[1, 1].set_title("(d) slot-wise delta")
    fig.suptitle("Sensitivity to the MI threshold (setting 1, K = 3, P = 10 W, proposed)")
    fig.tight_layout()
    return fig


def _k_rows(runs: Runs):
    return sorted(runs.of("k_sensitivity"), key=lambda r: r["num_uavs"])


def fig_k_sensitivity(runs: Runs):
    plt = _plt()
    rows = _k_rows(runs)
    sums = _sweep_summary(runs, "k_sensitivity", rows)
    ok = [(r, s) for r, s in zip(rows, sums, strict=True) if s is not None]
    x = [r["num_uavs"] for r, _ in ok]
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    axes[0, 0].plot(x, [s["sum_rate"] for _, s in ok], marker="o")
    axes[0, 0].set_ylabel("sum rate (bits/s/Hz)")
    axes[0, 0].set_title("(a) communication rate")
    axes[0, 1].plot(x, [s["delta"].mean() for _, s in ok], marker="o", label="mean delta")
    axes[0, 1].plot(x, [s["delta"].max() for _, s in ok], marker="s", label="max delta")
    axes[0, 1].set_ylim(-0.02, 1.05)
    axes[0, 1].set_ylabel("delta")
    axes[0, 1].set_title("(b) time-division summary")
    axes[1, 0].plot(x, [s["pair_dist"].mean() for _, s in ok], marker="o", label="mean pairwise")
    axes[1, 0].plot(x, [s["pair_dist"].min() for _, s in ok], marker="s", label="minimum pairwise")
    axes[1, 0].set_ylabel("distance (m)")
    axes[1, 0].set_title("(c) spatial separation")
    axes[1, 1].plot(x, [s["comm_bs"].mean() for _, s in ok], marker="o", label="comm per BS")
    axes[1, 1].plot(x, [s["sense_bs"].mean() for _, s in ok], marker="s", label="sensing per BS (time-avg.)")
    axes[1, 1].plot(x, [s["comm_uav"].sum(axis=1).mean() / r["num_uavs"] for r, s in ok], marker="^",
                    label="comm per UAV (all BSs)")  # fmt: skip
    axes[1, 1].set_ylabel("mean power (W)")
    axes[1, 1].set_title("(d) power allocation")
    for ax in axes.flat:
        ax.set_xlabel("K (UAVs)")
        ax.set_xticks(x)
        ax.grid(alpha=0.3)
    for ax in (axes[0, 1], axes[1, 0], axes[1, 1]):
        ax.legend(fontsize=8)
    fig.suptitle("Sensitivity to the number of UAVs (setting 1 lanes, R_min = 100 bits, P = 10 W, proposed)")
    fig.tight_layout()
    return fig


def fig_radar_gain(runs: Runs):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    gains = sorted({r["radar_ref_gain"] for r in runs.of("radar_gain")}, reverse=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, g in enumerate(gains):
        for s, ls, mk in (("uniform-power", "-", "o"), ("proposed", "--", "s")):
            rows = sorted(runs.of("radar_gain", scheme=s, radar_ref_gain=g), key=lambda r: r["p_max_w"])
            rows = [r for r in rows if r["best_mi"] is not None]
            ax.plot([r["p_max_w"] for r in rows], [r["best_mi"] for r in rows], ls=ls, marker=mk,
                    color=colors[i % len(colors)], label=f"{LABELS[s]}, gain {g:g}")  # fmt: skip
    for r_min in (60.0, 100.0):
        ax.axhline(r_min, color="k", ls=":", lw=1)
        ax.text(ax.get_xlim()[0], r_min, f" R_min = {r_min:g}", va="bottom", fontsize=8)
    ax.set_yscale("log")
    ax.set_xlabel("P = P^c_max = P^s_max (W)")
    ax.set_ylabel("largest radar MI found (bits)")
    ax.set_title("Where uniform power becomes infeasible: below a dotted line,\nthat R_min cannot be met")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def draw(runs: Runs, out: Path) -> list[Path]:
    """Every figure into ``out`` (PNG)."""
    from eval.plots import save_figure

    mis = sorted({r["mi_min_bits"] for r in runs.of("trajectories")})
    traj_cases = [(f"setting {s[-1]}, R_min = {r:g}", runs.one("trajectories", scenario=s, mi_min_bits=r))
                  for s in ("paper-1", "paper-2") for r in mis]  # fmt: skip
    k_cases = [(f"K = {r['num_uavs']}", r) for r in _k_rows(runs)]
    figs = {
        "trajectories.png": fig_trajectories(runs, traj_cases, "Optimized trajectories (proposed, P = 10 W)"),
        "slots.png": fig_slots(runs),
        "rate_vs_power.png": fig_rate_vs(
            runs,
            "rate_vs_power",
            "p_max_w",
            "P = P^c_max = P^s_max (W)",
            "Sum rate vs transmit power (setting 1, R_min = 60 bits)",
        ),  # fmt: skip
        "rate_vs_mi.png": fig_rate_vs(
            runs, "rate_vs_mi", "mi_min_bits", "R_min (bits)", "Sum rate vs MI requirement (setting 1, P = 10 W)"
        ),  # fmt: skip
        "mi_sensitivity.png": fig_mi_sensitivity(runs),
        "k_sensitivity.png": fig_k_sensitivity(runs),
        "k_trajectories.png": fig_trajectories(runs, k_cases, "Trajectories for K = 2, 3, 4 (R_min = 100 bits)"),
        "radar_gain.png": fig_radar_gain(runs),
    }
    return [save_figure(fig, out / name) for name, fig in figs.items()]


# --- the fidelity report ------------------------------------------------------------------
def _verdict(hits: int, total: int) -> str:
    if total == 0:
        return "not (no feasible run)"
    return "reproduced" if hits == total else ("partly" if hits > 0 else "not")


def _f(x: float | None, fmt: str = ".1f") -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, fmt)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    if a.size < 3 or a.std() == 0 or b.std() == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def _mid(n: int) -> np.ndarray:
    """Mask of the paper's "middle phase" slots: the middle half of the mission (10-29 of 40)."""
    idx = np.arange(n)
    return (idx >= n // 4) & (idx < n - n // 4)


def _claims(runs: Runs, grid: Grid) -> list[tuple[str, str, str, str, str]]:  # noqa: C901 (one claim per block)
    """(where, claim, ours, verdict, reason) per claim of Section IV."""
    search = grid.options.get("search", "fast")
    local_note = (
        f"these runs use search level `{search}`: AO-SCA alone refines its two starts (straight, bs-visit) locally, "
        "so the paths stay in the bs-visit start's basin (hovering at or near a BS); the global search of "
        "docs/search.md (`fast`, the full set) is what moves hover points off the BSs"
        if search == "none"
        else "the global search and AO-SCA are local/heuristic methods: no optimality guarantee (docs/search.md)"
    )
    out: list[tuple[str, str, str, str, str]] = []
    traj = [(f"S{r['scenario'][-1]}/R{r['mi_min_bits']:g}", r, runs.plan(r)) for r in runs.of("trajectories")]
    lo, hi = grid.traj_mi_bits
    traj = [(name, r, plan_summary(p)) for name, r, p in traj if p is not None]
    # 1. speed low near the BSs
    cs = []
    for _name, _r, s in traj:
        leg_dist = 0.5 * (s["bs_dist"][1:] + s["bs_dist"][:-1])
        cs.append(_corr(s["speed"], leg_dist))
    hits = sum(c > 0.3 for c in cs if math.isfinite(c))
    out.append(("IV-C, Fig. trajectories", "UAVs fly fast far from the BSs and slowly (dense markers) near them",
                "corr(speed, distance to nearest BS) per leg: "
                + ", ".join(f"{n} {c:+.2f}" for (n, _, _), c in zip(traj, cs, strict=True)),
                _verdict(hits, len(traj)), "" if hits == len(traj) else local_note))  # fmt: skip
    # 2. R_min = 100 moves the paths closer to the BSs than 60
    by = {n: s for n, _, s in traj}
    pairs = [(st, by.get(f"S{st}/R{lo:g}"), by.get(f"S{st}/R{hi:g}")) for st in ("1", "2")]
    pairs = [(st, a, b) for st, a, b in pairs if a is not None and b is not None]
    d = [(st, a["bs_dist"].mean(), b["bs_dist"].mean()) for st, a, b in pairs]
    hits = sum(b < a - 1e-6 for _, a, b in d)
    out.append(("IV-C, Fig. trajectories", "R_min = 100 moves the trajectories slightly closer to the BSs than 60",
                "; ".join(f"setting {st}: mean distance to nearest BS {a:.1f} m ({lo:g}) vs {b:.1f} m ({hi:g})"
                          for st, a, b in d),
                _verdict(hits, len(d)),
                "" if hits == len(d) else "with the pinned radar_ref_gain = 1e3 sensing is limited by inter-BS "
                "interference, not by range, so the MI budget is met with sensing time (delta) rather than by "
                "moving closer; " + local_note))  # fmt: skip
    # 3. standoff
    mins = [(n, s["bs_dist"].min(axis=0)) for n, _, s in traj]
    hits = sum(bool(np.all(m >= 10.0)) for _, m in mins)
    out.append(("IV-C, Fig. trajectories", "UAVs keep a clear standoff from the BSs (not arbitrarily close)",
                "closest horizontal approach to a BS per UAV (m): "
                + "; ".join(f"{n} " + "/".join(f"{v:.0f}" for v in m) for n, m in mins)
                + " (verdict: every UAV >= 10 m)",
                _verdict(hits, len(mins)), "" if hits == len(mins) else "some UAVs hover within 10 m of a BS; "
                + local_note))  # fmt: skip
    # 4. speed profile
    row = runs.one("slots")
    plan = runs.plan(row)
    if plan is not None:
        s = plan_summary(plan)
        sc = plan.scenario
        vmax = max(float(plan_summary(p)["speed"].max()) for p in (runs.plan(r) for r in runs.rows) if p is not None)
        mid = _mid(sc.num_slots - 1)
        v_mid, v_edge = s["speed"][mid].mean(), s["speed"][~mid].mean()
        out.append(("IV-C, Fig. speed", "V_max = 25 m/s is always satisfied",
                    f"largest speed over every plan of the sweep: {vmax:.3f} m/s",
                    _verdict(int(vmax <= sc.v_max_mps * (1 + 1e-6)), 1), ""))  # fmt: skip
        out.append(("IV-C, Fig. speed", "fast far from the BS cluster, slow in the middle slots",
                    f"mean speed, middle half of the legs {v_mid:.1f} m/s vs first/last quarters {v_edge:.1f} m/s",
                    _verdict(int(v_mid < v_edge), 1), "" if v_mid < v_edge else local_note))  # fmt: skip
        mid_n = _mid(sc.num_slots)
        rmid, redge = s["rate"][mid_n].mean(), s["rate"][~mid_n].mean()
        slot_speed = np.concatenate([s["speed"][:1], 0.5 * (s["speed"][1:] + s["speed"][:-1]), s["speed"][-1:]])
        c = _corr(s["rate"], slot_speed.mean(axis=1))
        # the rate before the sensing-time factor: evaluate's R[n] / (1 - delta[n]) (slots with delta < 1)
        live = s["delta"] < 1 - 1e-9
        raw = np.where(live, s["rate"] / np.where(live, 1 - s["delta"], 1.0), np.nan)
        raw_mid, raw_edge = np.nanmean(raw[mid_n]), np.nanmean(raw[~mid_n])
        c_raw = _corr(raw[live], slot_speed.mean(axis=1)[live])
        d_mid, d_edge = s["delta"][mid_n].mean(), s["delta"][~mid_n].mean()
        why_time = (f"the middle slots carry the sensing time (mean delta {d_mid:.2f} there vs {d_edge:.2f}), which "
                    f"costs them (1 - delta) of their rate: before that factor the middle slots' rate is "
                    f"{raw_mid:.1f} vs {raw_edge:.1f} and corr(rate, speed) is {c_raw:+.2f}")  # fmt: skip
        out.append(("IV-C, Fig. rate", "rate modest at the start and end, much higher mid-mission",
                    f"mean R[n], slots {sc.num_slots // 4}-{sc.num_slots - sc.num_slots // 4 - 1}: {rmid:.1f}; "
                    f"other slots: {redge:.1f} bits/s/Hz", _verdict(int(rmid > 1.05 * redge), 1),
                    "" if rmid > 1.05 * redge else why_time))  # fmt: skip
        out.append(("IV-C, Fig. rate", "the per-slot rate is inversely correlated with the speed",
                    f"corr(R[n], mean UAV speed around slot n) = {c:+.2f}", _verdict(int(c < -0.3), 1),
                    "" if c < -0.3 else why_time))  # fmt: skip
        p_tot = s["comm_uav"].sum(axis=1)
        pm, pe = p_tot[mid_n].mean(), p_tot[~mid_n].mean()
        budget = sc.num_bs * sc.p_comm_max_w
        out.append(("IV-C, Fig. power", "much more total comm power in the middle slots (about 10-30)",
                    f"total comm power (sum over BSs and UAVs), middle {pm:.2f} W vs other slots {pe:.2f} W "
                    f"(budget {budget:g} W)", _verdict(int(pm > pe * 1.05), 1),
                    "" if pm > pe * 1.05 else f"the BSs use {pe / budget:.0%} of their budget already in the "
                    "other slots, so there is little left to add mid-mission"))  # fmt: skip
        top_p = s["comm_uav"].argmax(axis=1)
        top_r = s["rate_uav"].argmax(axis=1)
        share = float(np.mean(top_p == top_r))
        chance = 1.0 / sc.num_uavs
        verdict = "reproduced" if share >= 0.75 else ("partly" if share > chance else "not")
        out.append(("IV-C, Fig. power", "power is asymmetric: the UAV with the best channel gets the most power",
                    f"slots where the UAV with the most comm power has the highest rate: {share:.0%} (chance "
                    f"{chance:.0%}; verdict: reproduced from 75 %)", verdict,
                    "" if verdict == "reproduced" else "the cooperative allocator also gives power to a UAV whose "
                    "link adds little interference to the others, and a UAV's rate is (1 - delta) log2(1 + SINR) "
                    "with interference, so the most-powered UAV is not always the highest-rate one"))  # fmt: skip
    # 5./6. scheme comparisons
    out += _scheme_claims(runs, "rate_vs_power", "p_max_w", "P", "W", local_note)
    out += _scheme_claims(runs, "rate_vs_mi", "mi_min_bits", "R_min", "bits", local_note)
    out += _sensitivity_claims(runs, local_note)
    out += _gain_claims(runs, grid)
    return out


def _table(runs: Runs, figure: str, xkey: str) -> dict[str, dict[float, dict[str, Any]]]:
    t: dict[str, dict[float, dict[str, Any]]] = {}
    for r in runs.of(figure):
        t.setdefault(r["scheme"], {})[r[xkey]] = r
    return t


def _rate(row: Mapping[str, Any] | None) -> float | None:
    return row["sum_rate"] if row is not None and row["feasible"] else None


def _scheme_claims(runs: Runs, figure: str, xkey: str, xname: str, unit: str, local_note: str):
    t = _table(runs, figure, xkey)
    xs = sorted({x for rows in t.values() for x in rows})
    where = "IV-D, Fig. rate vs " + ("power" if xkey == "p_max_w" else "MI")
    out = []
    mono_ok, mono_txt = 0, []
    for s in SCHEMES_ORDER:
        vals = [(x, _rate(t.get(s, {}).get(x))) for x in xs]
        vals = [(x, v) for x, v in vals if v is not None]
        sign = 1 if xkey == "p_max_w" else -1
        ok = all(sign * (b - a) >= -1e-6 * abs(a) for (_, a), (_, b) in zip(vals, vals[1:], strict=False))
        mono_ok += ok
        mono_txt.append(f"{s} {'yes' if ok else 'NO'}")
    out.append((where, f"sum rate {'increases' if xkey == 'p_max_w' else 'decreases'} with {xname} for every "
                "(feasible) scheme", "monotone: " + ", ".join(mono_txt), _verdict(mono_ok, len(SCHEMES_ORDER)),
                "" if mono_ok == len(SCHEMES_ORDER) else "each point is an independent local solve: a smaller "
                "budget can land in a better local optimum (" + local_note + ")"))  # fmt: skip
    exc = []
    total = 0
    for x in xs:
        p = _rate(t.get("proposed", {}).get(x))
        for s in SCHEMES_ORDER[1:]:
            b = _rate(t.get(s, {}).get(x))
            if b is None:
                continue
            total += 1
            if p is None or p < b:
                exc.append(f"{s} at {xname} = {x:g} {unit}: {_f(b)} vs proposed {_f(p)}")
    out.append((where, "proposed achieves the highest sum rate at every point",
                f"{total - len(exc)} of {total} (scheme, {xname}) pairs" + (": exceptions " + "; ".join(exc)
                                                                            if exc else ""),
                _verdict(total - len(exc), total),
                "" if not exc else "every benchmark's plan is feasible for the proposed problem, so the gap is the "
                "algorithm's, not the model's: AO-SCA is a local method, and a restricted problem (one delta for "
                "all slots, or one serving BS) can steer it into a better local optimum from the same starts "
                "(docs/optimizer.md 'Starts'); " + local_note))  # fmt: skip
    # best-server vs the weaker ablations; uniform-time vs static
    bs_hits, bs_tot, ut_hits, ut_tot = 0, 0, 0, 0
    for x in xs:
        b = _rate(t.get("best-server", {}).get(x))
        weak = [_rate(t.get(s, {}).get(x)) for s in ("static", "uniform-power")]
        weak = [w for w in weak if w is not None]
        if b is not None and weak:
            bs_tot += 1
            bs_hits += b > max(weak)
        u, st = _rate(t.get("uniform-time", {}).get(x)), _rate(t.get("static", {}).get(x))
        if u is not None and st is not None:
            ut_tot += 1
            ut_hits += u > st
    out.append((where, "best-server beats the weaker ablations (static, uniform power) in most regimes",
                f"{bs_hits} of {bs_tot} {xname} values", "reproduced" if bs_tot and bs_hits >= 0.5 * bs_tot
                else _verdict(bs_hits, bs_tot), ""))  # fmt: skip
    out.append((where, "uniform time division beats the static trajectory", f"{ut_hits} of {ut_tot} {xname} values",
                _verdict(ut_hits, ut_tot), ""))  # fmt: skip
    bsu = [(x, _rate(t.get("best-server", {}).get(x)), _rate(t.get("uniform-time", {}).get(x))) for x in xs]
    bsu = [(x, b, u) for x, b, u in bsu if b is not None and u is not None]
    out.append((where, "best-server vs uniform time (the paper ranks best-server above the ablations)",
                "; ".join(f"{x:g}: {b:.1f} vs {u:.1f}" for x, b, u in bsu), "(informative)", ""))  # fmt: skip
    up = t.get("uniform-power", {})
    feas = [f"{x:g} {'feasible' if up.get(x, {}).get('feasible') else 'INFEASIBLE'}" for x in xs]
    if xkey == "p_max_w":
        low = [x for x in xs if x < max(xs)]
        infeasible_low = sum(not up.get(x, {}).get("feasible") for x in low)
        out.append((where, "uniform power is infeasible at low and moderate P; feasible only at high P (about 18 W)",
                    "uniform power at " + ", ".join(feas) + f" {unit}", _verdict(infeasible_low, len(low)),
                    "" if infeasible_low == len(low) else "with the pinned radar_ref_gain = 1e3 sensing is limited "
                    "by inter-BS interference, not noise, so more power barely raises the MI and uniform power "
                    "meets R_min = 60 at every P (see the radar-gain rows below)"))  # fmt: skip
    else:
        hi = [x for x in xs if x >= 100.0]
        infeasible_hi = sum(not up.get(x, {}).get("feasible") for x in hi)
        out.append((where, "uniform power performs worst and becomes infeasible at moderate or high R_min",
                    "uniform power at " + ", ".join(feas) + f" {unit}", _verdict(infeasible_hi, len(hi)),
                    "" if infeasible_hi == len(hi) else "the pinned radar_ref_gain = 1e3 makes uniform power's "
                    "largest MI about 270 bits (issue 11), so it stays feasible up to there"))  # fmt: skip
        worst, below = 0, []
        for x in xs:
            vals = {s: _rate(t.get(s, {}).get(x)) for s in SCHEMES_ORDER}
            feas_vals = {s: v for s, v in vals.items() if v is not None}
            low = min(feas_vals, key=feas_vals.get) if feas_vals else None
            if "uniform-power" not in feas_vals or low == "uniform-power":
                worst += 1
            else:
                below.append(f"{low} {feas_vals[low]:.1f} < uniform power {feas_vals['uniform-power']:.1f} at {x:g}")
        out.append((where, "uniform power is the worst scheme (or infeasible)",
                    f"{worst} of {len(xs)} R_min values" + (" (" + "; ".join(below) + ")" if below else ""),
                    _verdict(worst, len(xs)),
                    "" if not below else "at a low R_min the MI budget is cheap and the straight path (static) "
                    "loses more than uniform powers do"))  # fmt: skip
        gaps = []
        for x in xs:
            p, u = _rate(t.get("proposed", {}).get(x)), _rate(t.get("uniform-time", {}).get(x))
            if p is not None and u is not None and p > 0:
                gaps.append((x, 100.0 * (p - u) / p))
        ok = len(gaps) >= 2 and gaps[0][1] < 2.0 and gaps[-1][1] > gaps[0][1]
        out.append((where, "uniform time is close to proposed at R_min = 20 and degrades faster as R_min grows",
                    "gap (proposed - uniform time) / proposed: " + ", ".join(f"{x:g}: {g:.2f} %" for x, g in gaps),
                    _verdict(int(ok), 1), "" if ok else local_note))  # fmt: skip
    return out


def _sensitivity_claims(runs: Runs, local_note: str):
    out = []
    rows = sorted(runs.of("mi_sensitivity"), key=lambda r: r["mi_min_bits"])
    ss = [(r["mi_min_bits"], plan_summary(p)) for r in rows if (p := runs.plan(r)) is not None]
    if len(ss) >= 2:
        rates = [s["sum_rate"] for _, s in ss]
        md = [s["delta"].mean() for _, s in ss]
        xd = [s["delta"].max() for _, s in ss]
        dec = all(b <= a for a, b in zip(rates, rates[1:], strict=False))
        inc = all(b >= a for a, b in zip(md, md[1:], strict=False))
        w = "IV-E, MI sensitivity"
        out.append((w, "the sum rate decreases as R_min grows", ", ".join(f"{x:g}: {s['sum_rate']:.1f}" for x, s in ss),
                    _verdict(int(dec), 1), "" if dec else local_note))  # fmt: skip
        out.append((w, "the mean delta rises with R_min; the max delta quickly reaches 1",
                    "mean " + ", ".join(f"{x:g}: {m:.3f}" for (x, _), m in zip(ss, md, strict=True))
                    + "; max " + ", ".join(f"{v:.2f}" for v in xd),
                    _verdict(int(inc) + int(xd[-1] >= 0.99), 2),
                    "" if inc and xd[-1] >= 0.99 else local_note))  # fmt: skip
        conc = []
        for x, s in ss:
            d = np.sort(s["delta"])[::-1]
            tot = d.sum()
            n80 = int(np.searchsorted(np.cumsum(d), 0.8 * tot) + 1) if tot > 0 else 0
            conc.append((x, n80, len(d)))
        ok = all(n <= 0.5 * n_all for _, n, n_all in conc)
        out.append((w, "the extra sensing time is concentrated in a subset of critical slots",
                    "slots holding 80 % of sum delta: " + ", ".join(f"{x:g}: {n}/{m}" for x, n, m in conc),
                    _verdict(int(ok), 1), ""))  # fmt: skip
        out.append((w, "powers need not vary monotonically with R_min (coupled problem)",
                    "mean comm / sensing power per BS (W): "
                    + ", ".join(f"{x:g}: {s['comm_bs'].mean():.2f}/{s['sense_bs'].mean():.2f}" for x, s in ss),
                    "(informative)", ""))  # fmt: skip
    rows = _k_rows(runs)
    ks = [(r["num_uavs"], plan_summary(p)) for r in rows if (p := runs.plan(r)) is not None]
    if len(ks) >= 2:
        w = "IV-E, K sensitivity"

        def series(f):
            return [f(s) for _, s in ks]

        def mono(vals, up=True):
            return all((b > a) if up else (b < a) for a, b in zip(vals, vals[1:], strict=False))

        def show_vals(vals, fmt=".1f"):
            return ", ".join(f"K={k}: {format(v, fmt)}" for (k, _), v in zip(ks, vals, strict=True))

        rate = series(lambda s: s["sum_rate"])
        md = series(lambda s: s["delta"].mean())
        pm = series(lambda s: s["pair_dist"].mean())
        pn = series(lambda s: s["pair_dist"].min())
        comm = series(lambda s: s["comm_bs"].mean())
        sense = series(lambda s: s["sense_bs"].mean())
        per_uav = [s["comm_uav"].sum(axis=1).mean() / k for k, s in ks]
        cap = next(p for r in rows if (p := runs.plan(r)) is not None).scenario.p_sense_max_w
        k_note = (
            "depends on our K = 2 and K = 4 start and end points (the paper gives none; the fourth lane "
            "runs north of BS 1) and on the search level; " + local_note
        )
        out.append((w, "the sum rate increases with K", show_vals(rate), _verdict(int(mono(rate)), 1),
                    "" if mono(rate) else k_note))  # fmt: skip
        sharp = len(md) == 3 and md[1] < 0.8 * md[0] and md[2] <= md[1] * 1.2
        out.append((w, "the mean delta falls sharply from K = 2 to 3 and stays low at K = 4", show_vals(md, ".3f"),
                    _verdict(int(sharp), 1), "" if sharp else k_note))  # fmt: skip
        out.append((w, "the mean pairwise distance increases with K", show_vals(pm),
                    _verdict(int(mono(pm)), 1), "" if mono(pm) else k_note))  # fmt: skip
        out.append((w, "the minimum pairwise distance decreases with K", show_vals(pn),
                    _verdict(int(mono(pn, up=False)), 1), "" if mono(pn, up=False) else k_note))  # fmt: skip
        both = mono(comm) and mono(sense)
        out.append((w, "total average comm and sensing powers increase with K",
                    "per BS, comm " + show_vals(comm, ".2f") + "; sensing " + show_vals(sense, ".2f"),
                    _verdict(int(mono(comm)) + int(mono(sense)), 2),
                    "" if both else f"sensing power per BS is at or near its cap ({sense[-1]:.2f} of {cap:g} W at "
                    "the largest K), so it cannot grow; "
                    "comm power per BS is below its cap and set by each geometry's interference (the allocator "
                    "idles power that would only add interference), so it need not grow with K; "
                    + k_note))  # fmt: skip
        out.append((w, "the average BS power per UAV decreases with K", show_vals(per_uav, ".2f"),
                    _verdict(int(mono(per_uav, up=False)), 1), "" if mono(per_uav, up=False) else k_note))  # fmt: skip
    return out


def _gain_claims(runs: Runs, grid: Grid):
    from coisac_env.scenario import Scenario

    r_min, pinned_gain = grid.power_mi_bits, Scenario().radar_ref_gain
    rows = runs.of("radar_gain")
    if not rows:
        return []
    out = []
    up = {(r["radar_ref_gain"], r["p_max_w"]): r["best_mi"] for r in rows if r["scheme"] == "uniform-power"}
    pr = {(r["radar_ref_gain"], r["p_max_w"]): r["best_mi"] for r in rows if r["scheme"] == "proposed"}
    gains = sorted({g for g, _ in up}, reverse=True)
    txt = []
    for g in gains:
        ps = sorted(p for gg, p in up if gg == g)
        feas = [p for p in ps if up[(g, p)] is not None and up[(g, p)] >= r_min]
        pp10 = pr.get((g, 10.0))
        txt.append(f"gain {g:g}: uniform power meets {r_min:g} bits from "
                   + (f"{min(feas):g} W" if feas else "no tested P")
                   + f"; proposed at 10 W reaches {_f(pp10)} bits")  # fmt: skip
    pinned = [p for gg, p in up if gg == pinned_gain and up[(gg, p)] is not None and up[(gg, p)] >= r_min]
    ok = bool(pinned) and min(pinned) >= 16.0
    # the gains where uniform power first meets r_min at 16 W or more (or at no tested P): the paper's boundary
    first = {}
    for g in gains:
        feas = [p for (gg, p), mi in up.items() if gg == g and mi is not None and mi >= r_min]
        first[g] = min(feas) if feas else math.inf
    late = [g for g in gains if first[g] >= 16.0]
    reason = ""
    if not ok and late:
        g_star = max(late)
        p10 = pr.get((g_star, 10.0))
        where = f"at {first[g_star]:g} W" if math.isfinite(first[g_star]) else "at no tested P"
        reason = (f"with the pinned radar_ref_gain = {pinned_gain:g} sensing is limited by inter-BS interference, "
                  "not noise, so power barely changes the MI. Lowering the gain moves the boundary up: at gain "
                  f"{g_star:g} uniform power first meets {r_min:g} bits {where}, but there proposed's largest MI at "
                  f"10 W is {_f(p10)} bits, so the paper's default R_min = 100 would be infeasible for proposed: "
                  "no single gain reproduces both claims")  # fmt: skip
    elif not ok:
        reason = "no tested gain moves the boundary to 16 W or more"
    out.append(("IV-D + issue 11", f"uniform power infeasible at R_min = {r_min:g} until about 18 W",
                "; ".join(txt), _verdict(int(ok), 1), reason))  # fmt: skip
    return out


def _gain_table(runs: Runs) -> list[str]:
    rows = runs.of("radar_gain")
    if not rows:
        return []
    by = {(r["scheme"], r["radar_ref_gain"], r["p_max_w"]): r["best_mi"] for r in rows}
    gains = sorted({r["radar_ref_gain"] for r in rows}, reverse=True)
    cols = [(s, p) for s in ("uniform-power", "proposed")
            for p in sorted({r["p_max_w"] for r in rows if r["scheme"] == s})]  # fmt: skip
    head = "| radar_ref_gain | " + " | ".join(f"{LABELS[s]} {p:g} W" for s, p in cols) + " |"
    lines = [head, "|---|" + "---|" * len(cols)]
    for g in gains:
        lines.append(f"| {g:g} | " + " | ".join(_f(by.get((s, g, p))) for s, p in cols) + " |")
    return lines


def report(runs: Runs, level: str, grid: Grid, res, wall_s: float, figures: Sequence[str]) -> str:
    """docs/fidelity.md: every claim of Section IV beside our number and a verdict."""
    import os

    claims = _claims(runs, grid)
    distinct = {r["key"]: r for r in res.records}
    solver_s = sum(r["seconds"] or 0.0 for r in distinct.values())
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    counts = {v: sum(c[3] == v for c in claims) for v in ("reproduced", "partly", "not")}
    lines = [
        "# Fidelity: Section IV of the paper against CoISAC",
        "",
        f"Generated by `coisac paper-figures --out DIR{' --quick' if level == 'quick' else ''} --fidelity "
        "docs/fidelity.md` (eval/paper_figures.py); do not edit by hand. The paper's figure files are "
        "placeholders, so its text is the reference. Figures: " + ", ".join(f"`{f}`" for f in figures) + " in DIR.",
        "",
        f"Grid `{level}`: optimizer options {dict(grid.options)}; P in {list(grid.powers_w)} W (R_min = 60); "
        f"R_min in {list(grid.mi_bits)} bits (P = 10 W); MI sensitivity R_min in {list(grid.mi_sens_bits)}; "
        f"K in 2, 3, 4 (presets paper-1, paper-1-k2, paper-1-k4); radar_ref_gain in {list(grid.gains)}. "
        f"{len(res.records)} runs, {len(distinct)} distinct ({res.solved} solved now, {res.cached} from the cache); "
        f"{wall_s:.0f} s wall, {solver_s:.0f} s of solver time over the distinct points (load average at the end "
        f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}). Every plan's numbers are `coisac evaluate`'s.",
        "",
        f"Verdicts: {counts['reproduced']} reproduced, {counts['partly']} partly, {counts['not']} not "
        f"(of {len(claims)} claims; informative rows carry no verdict).",
        "",
        "| where | claim of the paper | ours | verdict | reason for a deviation |",
        "|---|---|---|---|---|",
    ]
    for where, claim, ours, verdict, reason in claims:
        cells = [c.replace("|", "/").replace("\n", " ") for c in (where, claim, ours, verdict, reason)]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Largest radar MI the optimizer finds (bits), by radar_ref_gain",
        "",
        f"Runs with R_min = {MI_PROBE_BITS:g} bits (unreachable), so each reports the largest MI it found "
        "(`best_mi`); a budget R_min is infeasible for that scheme and power where the entry is below R_min. "
        "Figure `radar_gain.png`.",
        "",
        *_gain_table(runs),
        "",
        "The issue's own measurement (paper-1, `coisac optimize ... --mi-min 100000`, search `fast`): uniform power "
        "10 / 16 / 18 W: 269.6 / - / 285.2 at 1e3, 85.4 / - / 99.1 at 1, 54.0 / 62.3 / 64.5 at 0.2, 43.1 / 50.3 / "
        "52.3 at 0.1; proposed 2 / 10 W: 269.9 / 275.7, 86.0 / 123.5, 58.2 / 86.0, 48.0 / 73.1.",
        "",
    ]
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """``coisac paper-figures``: the sweep, the figures, points.csv, fidelity.md."""
    from coisac_env.plan import check_output_path, write_text_atomic
    from coisac_env.validate import safe_text
    from eval import sweep

    out = Path(args.out)
    if args.fidelity:
        check_output_path(args.fidelity, what="--fidelity")
    level = "quick" if args.quick else "full"
    grid = GRIDS[level]
    points = figure_points(grid)
    t0 = time.perf_counter()
    res = sweep.run_sweep(points, out, backend=args.backend, workers=args.workers, address=args.address,
                          progress=not args.no_progress, retry_errors=args.retry_errors)  # fmt: skip
    records = list(res.records)
    warm = warm_start_points(points, records, out)
    warmed = 0
    if warm:  # the oracle must not lose to a benchmark: proposed again, from the leading plan
        wres = sweep.run_sweep(
            [w for _, w in warm], out, backend=args.backend, workers=args.workers, address=args.address,
            progress=not args.no_progress, retry_errors=args.retry_errors,
        )  # fmt: skip
        for (i, _), rec in zip(warm, wres.records, strict=True):
            if _rate(rec) is not None and (_rate(records[i]) is None or _rate(rec) > _rate(records[i])):
                records[i] = rec
                warmed += 1
    cols, rows = sweep.table_rows(points, records)
    sweep.write_tables(out, cols, rows)
    runs = Runs(out, points, records)
    figs = draw(runs, out)
    wall = time.perf_counter() - t0
    text = report(runs, level, grid, res, wall, [f.name for f in figs])
    write_text_atomic(out / "fidelity.md", text)
    if args.fidelity:
        write_text_atomic(args.fidelity, text)
    solved_s = sum(r["seconds"] or 0.0 for r in {r["key"]: r for r in res.records}.values())
    print(f"{len(points)} runs ({len(set(res.keys))} distinct: {res.solved} solved, {res.cached} cached) in "
          f"{wall:.0f} s wall ({solved_s:.0f} s of solver time over the distinct points; proposed warm-started "
          f"from a leading benchmark's plan at {len(warm)} point(s), better at {warmed}); "
          f"wrote {len(figs)} figures, points.csv and fidelity.md in {safe_text(str(out))}")  # fmt: skip
    return 0
