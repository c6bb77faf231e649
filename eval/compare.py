"""Learned-versus-oracle comparison on episode plans.

Every policy's episode ends as a :class:`coisac_env.plan.Plan`; every number in the table is
computed from those plans by :meth:`Plan.evaluate` (the evaluator ``coisac evaluate`` uses),
and every plan is saved, so that any row can be checked with ``coisac evaluate``.

Per episode (:func:`episode_row`):

* ``sum_rate``: sum_n R[n], bits/s/Hz summed over slots; ``radar_mi``: bits.
* ``budget_met``: no ``radar_mi`` violation (MI >= R^MI_min within the checks' 1e-6).
* ``violations``: the number of *other* broken constraints of (P1) (start, end, speed,
  separation, powers, delta), so that a plan can meet the budget and still be infeasible.
* ``decision_ms_per_slot``: wall time the policy spent deciding, per slot, milliseconds
  (a network's forward passes; a plan policy's solve, spread over the slots).
* ``ratio``: sum rate over the reference's (AO-SCA's, with its global search unless told
  otherwise: the strongest plan the toolkit finds) on the same scenario.
* ``bound_ratio``: sum rate over the scenario's upper bound (:func:`optimizer.upper_bound`,
  its quick setting): no feasible plan can exceed 100 %.

Per policy (:func:`summarize`): means over episodes (sum rate also its standard deviation),
the share of episodes meeting the budget and the share with no violation at all.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coisac_env.plan import Plan, write_json_atomic, write_plan, write_text_atomic
from coisac_env.scenario import Scenario

__all__ = [
    "Episode",
    "episode_row",
    "summarize",
    "format_table",
    "write_results",
    "save_figures",
    "run_comparison",
    "quiet_solvers",
    "heartbeat",
    "SUMMARY_FIELDS",
    "EPISODE_FIELDS",
    "csv_text",
]

EPISODE_FIELDS = (
    "policy", "scenario", "episode", "sum_rate", "radar_mi", "mi_min", "budget_met", "violations",
    "feasible", "decision_ms_per_slot", "ratio", "bound", "bound_ratio", "plan",
)  # fmt: skip
SUMMARY_FIELDS = (
    "policy", "episodes", "sum_rate", "sum_rate_std", "radar_mi", "budget_met_share", "violations",
    "feasible_share", "decision_ms_per_slot", "ratio", "bound_ratio",
)  # fmt: skip


@dataclass(frozen=True)
class Episode:
    """One policy's episode on one scenario.

    Attributes:
        policy: the policy's label.
        scenario: the scenario's label (``paper-1``, ``seed-103``, ...).
        episode: the episode's index (or env seed) within that scenario.
        plan: the episode's plan (trajectory, delta and the powers actually used).
        decision_time_s: wall time the policy spent deciding over the whole episode, seconds.
    """

    policy: str
    scenario: str
    episode: int
    plan: Plan
    decision_time_s: float


def episode_row(
    ep: Episode, reference: Plan | None = None, plan_path: str | None = None, bound: float | None = None
) -> dict[str, Any]:
    """The table's figures for one episode (see the module docstring); ``bound``: the
    scenario's upper bound on the sum rate, if known."""
    ev = ep.plan.evaluate()
    sc = ep.plan.scenario
    budget_met = not any(v.constraint == "radar_mi" for v in ev.violations)
    ratio = None
    if reference is not None:
        ref = reference.evaluate().sum_rate
        ratio = ev.sum_rate / ref if ref > 0 else None
    return {
        "policy": ep.policy,
        "scenario": ep.scenario,
        "episode": ep.episode,
        "sum_rate": ev.sum_rate,
        "radar_mi": ev.radar_mi,
        "mi_min": sc.mi_min_bits,
        "budget_met": budget_met,
        "violations": sum(1 for v in ev.violations if v.constraint != "radar_mi"),
        "feasible": ev.feasible,
        "decision_ms_per_slot": 1e3 * ep.decision_time_s / sc.num_slots,
        "ratio": ratio,
        "bound": bound,
        "bound_ratio": ev.sum_rate / bound if bound else None,
        "plan": plan_path,
    }


def _mean(values: Sequence[float]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def summarize(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per policy (in order of first appearance): means over its episodes."""
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault(row["policy"], []).append(row)
    out = []
    for name, group in groups.items():
        rates = [r["sum_rate"] for r in group]
        out.append(
            {
                "policy": name,
                "episodes": len(group),
                "sum_rate": float(np.mean(rates)),
                "sum_rate_std": float(np.std(rates)),
                "radar_mi": float(np.mean([r["radar_mi"] for r in group])),
                "budget_met_share": float(np.mean([bool(r["budget_met"]) for r in group])),
                "violations": float(np.mean([r["violations"] for r in group])),
                "feasible_share": float(np.mean([bool(r["feasible"]) for r in group])),
                "decision_ms_per_slot": float(np.mean([r["decision_ms_per_slot"] for r in group])),
                "ratio": _mean([r["ratio"] for r in group]),
                "bound_ratio": _mean([r.get("bound_ratio") for r in group]),
            }
        )
    return out


def format_table(summary: Sequence[Mapping[str, Any]], reference: str | None = "aosca") -> str:
    """The summary as a fixed-width text table (the policy column as wide as the longest name,
    at least 14; the ratio column as wide as its heading)."""
    ratio_head = f"/{reference}" if reference else "ratio"
    w = max([14, *(len(str(r["policy"])) for r in summary)])
    rw = max(8, len(ratio_head))
    head = (
        f"{'policy':<{w}s} {'eps':>4s} {'sum rate':>10s} {'± std':>8s} {'radar MI':>9s} {'budget':>7s} "
        f"{'viol.':>6s} {'feasible':>8s} {'ms/slot':>9s} {ratio_head:>{rw}s} {'/bound':>7s}"
    )
    lines = [head, "-" * len(head)]
    for r in summary:
        ratio = "-" if r["ratio"] is None else f"{100 * r['ratio']:7.1f}%"
        to_bound = "-" if r.get("bound_ratio") is None else f"{100 * r['bound_ratio']:6.1f}%"
        lines.append(
            f"{r['policy']:<{w}s} {r['episodes']:>4d} {r['sum_rate']:>10.2f} {r['sum_rate_std']:>8.2f} "
            f"{r['radar_mi']:>9.2f} {100 * r['budget_met_share']:>6.0f}% {r['violations']:>6.2f} "
            f"{100 * r['feasible_share']:>7.0f}% {r['decision_ms_per_slot']:>9.3f} {ratio:>{rw}s} {to_bound:>7s}"
        )
    return "\n".join(lines)


def csv_text(rows: Sequence[Mapping[str, Any]], fields: Sequence[str]) -> str:
    """CSV with a header row; None is an empty cell, keys outside ``fields`` are dropped."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(fields), extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in fields})
    return buf.getvalue()


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def write_results(
    out: str | Path,
    rows: Sequence[Mapping[str, Any]],
    summary: Sequence[Mapping[str, Any]],
    config: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """``summary.csv``, ``episodes.csv`` and ``results.json`` (config with the package versions,
    summary, episodes), atomically."""
    from coisac_env.provenance import environment

    out = Path(out)
    paths = {
        "summary_csv": write_text_atomic(out / "summary.csv", csv_text(summary, SUMMARY_FIELDS)),
        "episodes_csv": write_text_atomic(out / "episodes.csv", csv_text(rows, EPISODE_FIELDS)),
        "json": write_json_atomic(
            out / "results.json",
            _json_safe(
                {
                    "config": {**dict(config or {}), "environment": environment()},
                    "summary": list(summary),
                    "episodes": list(rows),
                }
            ),  # fmt: skip
        ),
    }
    return paths


def save_figures(out: str | Path, episodes: Sequence[Episode], max_scenarios: int = 3) -> list[Path]:
    """Per scenario (the first ``max_scenarios``): every policy's first episode drawn with
    :func:`eval.plots.plot_plans` (trajectories over the BS layout, per-slot rate and delta)."""
    from eval.plots import plot_plans, save_figure

    by_scenario: dict[str, dict[str, Plan]] = {}
    for ep in episodes:
        by_scenario.setdefault(ep.scenario, {}).setdefault(ep.policy, ep.plan)
    paths = []
    for name, plans in list(by_scenario.items())[:max_scenarios]:
        fig = plot_plans(plans)
        fig.suptitle(f"scenario {name}: " + ", ".join(plans))
        fig.tight_layout(rect=(0, 0, 1, 0.95))
        paths.append(save_figure(fig, Path(out) / f"compare_{name}.png"))
    return paths


@contextlib.contextmanager
def quiet_solvers():
    """Silence the ``RuntimeWarning`` s cvxpy emits while the oracle solves (its inaccuracies are
    recorded in the solve's status; the warnings only clutter the comparison's output)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=RuntimeWarning, module=r"cvxpy(\.|$)")
        yield


#: Seconds between the "still working" lines of a long solve.
HEARTBEAT_S = 15.0


@contextlib.contextmanager
def heartbeat(progress: Callable[[str], None] | None, label: str, every_s: float | None = None):
    """While the block runs, call ``progress(f"{label}: still working ({t} s)")`` every ``every_s``
    seconds (default :data:`HEARTBEAT_S`; nothing without ``progress``)."""
    every_s = HEARTBEAT_S if every_s is None else every_s
    if progress is None:
        yield
        return
    stop = threading.Event()
    start = time.perf_counter()

    def beat() -> None:
        while not stop.wait(every_s):
            progress(f"{label}: still working ({time.perf_counter() - start:.0f} s)")

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


#: ``rollout(policy, scenario, episode) -> (plan, decision_time_s)``
Rollout = Callable[[Any, Scenario, int], tuple[Plan, float]]


def run_comparison(
    scenarios: Mapping[str, Scenario],
    policies: Mapping[str, Any],
    episodes: int,
    out: str | Path | None,
    rollout: Rollout,
    reference: str | None = "aosca",
    config: Mapping[str, Any] | None = None,
    figures: bool = True,
    progress: Callable[[str], None] | None = None,
    bound: Callable[[Scenario], float | None] | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Run every policy on every scenario, score the episode plans, write the results.

    Args:
        scenarios: label -> scenario.
        policies: label -> policy (anything ``rollout`` accepts).
        episodes: episodes per policy and scenario (a plan policy is deterministic: its plan is
            computed once and reused; its decision time is that of the one computation).
        out: results folder (``plans/<scenario>/<policy>-<episode>.json``, CSV, JSON,
            figures), or None to write nothing.
        rollout: runs one episode, see :data:`Rollout`.
        reference: the policy whose sum rate is the ratio's denominator (None: no ratio).
        config: recorded in ``results.json``.
        figures: draw ``compare_<scenario>.png``.
        progress: called with a short message before a plan policy computes its plan (an
            AO-SCA solve can take minutes), every :data:`HEARTBEAT_S` s while it does, and after each episode.
        bound: scenario -> its upper bound on the sum rate (None: no ``bound_ratio``).

    Returns:
        (summary rows, episode rows).

    Raises:
        InputError: (with ``out``) a scenario or policy label that is not a plain file name
            (:func:`agents.registry.check_label`): the files stay inside ``out``.
    """
    if out is not None:
        from agents.registry import check_label

        for label in scenarios:
            check_label(label, "scenario")
        for label in policies:
            check_label(label, "--policies")
    eps: list[Episode] = []
    for sc_name, sc in scenarios.items():
        for pol_name, policy in policies.items():
            cached: tuple[Plan, float] | None = None
            for e in range(episodes):
                deterministic = not hasattr(policy, "act")
                if cached is None or not deterministic:
                    label = f"{sc_name} {pol_name}"
                    if progress and deterministic:
                        slow = hasattr(policy, "cache_path")  # an optimizer policy (agents.aosca)
                        note = " (an AO-SCA solve takes minutes unless cached)" if slow else ""
                        progress(f"{label}: computing its plan{note} ...")
                    with quiet_solvers(), heartbeat(progress, label):
                        cached = rollout(policy, sc, e)
                plan, seconds = cached
                if plan.scheme != pol_name:
                    plan = Plan(plan.scenario, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power,
                                pol_name, dict(plan.metrics), dict(plan.extra))  # fmt: skip
                eps.append(Episode(pol_name, sc_name, e, plan, seconds))
                if progress:
                    progress(f"{sc_name} {pol_name} episode {e}")
    refs = {ep.scenario: ep.plan for ep in eps if reference is not None and ep.policy == reference and ep.episode == 0}
    bounds: dict[str, float | None] = {}
    for name, sc in scenarios.items():
        if bound is not None and progress:
            progress(f"{name}: upper bound ...")
        with quiet_solvers(), heartbeat(progress, f"{name} upper bound"):
            bounds[name] = bound(sc) if bound is not None else None
    rows = []
    for ep in eps:
        path = None
        if out is not None:
            rel = Path("plans") / ep.scenario / f"{ep.policy}-{ep.episode}.json"
            write_plan(Path(out) / rel, ep.plan)
            path = str(rel)
        rows.append(episode_row(ep, refs.get(ep.scenario), path, bounds.get(ep.scenario)))
    summary = summarize(rows)
    if out is not None:
        write_results(out, rows, summary, config)
        if figures:
            save_figures(out, eps)
    return summary, rows
