"""Learning curves from ``progress.csv`` files: sum rate (absolute and as a share of the
reference), radar MI against the budget, and violations, over env steps."""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping
from pathlib import Path

__all__ = ["read_progress", "plot_progress", "plot_runs"]


def read_progress(path: str | Path) -> dict[str, list[float]]:
    """The columns of a ``progress.csv`` as float lists (empty cells are NaN)."""
    cols: dict[str, list[float]] = {}
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            for key, value in row.items():
                cols.setdefault(key, []).append(float(value) if value not in ("", None) else float("nan"))
    return cols


def _agents_per_step(progress: str | Path) -> int:
    """K for a run of the old ``mappo`` (config.json without ``critic``: its timesteps count
    agent steps, K per env step), else 1 (runs since issue 14 count env steps for every algorithm)."""
    cfg = Path(progress).parent / "config.json"
    if not cfg.is_file():
        return 1
    data = json.loads(cfg.read_text())
    legacy = data.get("algo") == "mappo" and "critic" not in data
    return len(data.get("scenario", {}).get("start_m", [0])) if legacy else 1


def plot_runs(
    runs: Mapping[str, str | Path], out: str | Path, title: str = "", reference_sum_rate: float | None = None
) -> Path:
    """One figure with three stacked axes for several runs (label -> progress.csv).

    The top axis shows the sum rate as a percentage of ``reference_sum_rate`` when given, else
    of the run's own reference (progress.csv's ``ratio``), else in bits/s/Hz.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from coisac_env.figures import save_figure

    fig, axes = plt.subplots(3, 1, figsize=(7.5, 8), sharex=True)
    for label, path in runs.items():
        p = read_progress(path)
        if not p:
            continue
        x = [t / _agents_per_step(path) for t in p["timesteps"]]
        ratio = p.get("ratio", [])
        if reference_sum_rate:
            ratio = [r / reference_sum_rate for r in p["sum_rate"]]
        if ratio and any(r == r for r in ratio):
            axes[0].plot(x, [100 * r for r in ratio], marker=".", label=label)
            axes[0].set_ylabel("sum rate (% of AO-SCA)")
        else:
            axes[0].plot(x, p["sum_rate"], marker=".", label=label)
            axes[0].set_ylabel("sum rate (bits/s/Hz)")
        line = axes[1].plot(x, p["radar_mi"], marker=".", label=label)[0]
        axes[1].plot(x, p["mi_min"], ls="--", color=line.get_color(), alpha=0.6)
        axes[2].plot(x, p["violations"], marker=".", label=label)
    if any(ax.has_data() for ax in axes[:1]) and axes[0].get_ylabel().startswith("sum rate (%"):
        axes[0].axhline(90, color="grey", ls=":", lw=1)
        axes[0].axhline(100, color="black", ls=":", lw=1)
    axes[1].set_ylabel("radar MI (bits); dashed: budget")
    axes[2].set_ylabel("violations (count)")
    axes[2].set_xlabel("env steps (slots simulated)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    return save_figure(fig, out)


def plot_progress(progress: str | Path, out: str | Path, title: str = "") -> Path:
    """The learning curve of one run."""
    return plot_runs({Path(progress).parent.name: progress}, out, title=title)
