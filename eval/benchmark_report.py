"""The tables and figures of ``coisac benchmark`` (:mod:`eval.benchmark`), from its task records.

Kept out of :func:`eval.benchmark.code_version`: they change no task's numbers, and every run
makes them again from the cached records, so an edit here re-runs nothing.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from coisac_env.plan import write_json_atomic, write_text_atomic

__all__ = ["SUMMARY_FIELDS", "RUN_FIELDS", "aggregate", "confidence_interval", "format_table", "write_results"]

SUMMARY_FIELDS = (
    "case", "policy", "seeds", "scenarios", "sum_rate", "sum_rate_ci95", "oracle_share", "oracle_share_ci95",
    "oracle_share_min", "bound_share", "bound_share_ci95", "budget_met_share", "violations", "decision_ms_per_slot",
    "train_wall_s",
)  # fmt: skip
RUN_FIELDS = (
    "case", "policy", "seed", "scenario", "sum_rate", "radar_mi", "mi_min", "budget_met", "violations", "feasible",
    "oracle_sum_rate", "oracle_share", "bound", "bound_share", "decision_ms_per_slot", "train_wall_s", "model",
    "plan",
)  # fmt: skip


def confidence_interval(values: Sequence[float], level: float = 0.95) -> float | None:
    """Half-width of the Student-t confidence interval of the mean (None for fewer than 2 values)."""
    from coisac_env.physics.stochastic import mean_interval

    vals = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if vals.size < 2:
        return None
    return mean_interval(vals, level)[1]


def _mean(values: Iterable[Any]) -> float | None:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.mean(vals)) if vals else None


def aggregate(records: Sequence[Mapping[str, Any]]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(summary rows: one per case and policy; run rows: one per case, policy, seed and scenario)."""
    from eval.benchmark import REFERENCE_POLICIES

    oracle: dict[tuple[str, str], float | None] = {}
    bounds: dict[tuple[str, str], float | None] = {}
    runs: list[dict[str, Any]] = []
    for rec in records:
        if rec["task"]["kind"] == "reference":
            case = rec["task"]["case"]["name"]
            for row in rec["rows"]:
                bounds[case, row["scenario"]] = row["bound"]
                if row["policy"] == "aosca":
                    oracle[case, row["scenario"]] = row["sum_rate"]
    for rec in records:
        case = rec["task"]["case"]["name"]
        for row in rec["rows"]:
            ref, bound = oracle.get((case, row["scenario"])), bounds.get((case, row["scenario"]))
            rate = row["sum_rate"]
            policy = row["policy"]
            seed = row.get("seed")
            runs.append({
                "case": case, "policy": policy, "seed": seed, "scenario": row["scenario"], "sum_rate": rate,
                "radar_mi": row["radar_mi"], "mi_min": row["mi_min"], "budget_met": row["budget_met"],
                "violations": row["violations"], "feasible": row["feasible"], "oracle_sum_rate": ref,
                "oracle_share": rate / ref if rate is not None and ref else None, "bound": bound,
                "bound_share": rate / bound if rate is not None and bound else None,
                "decision_ms_per_slot": row["decision_ms_per_slot"], "train_wall_s": row.get("train_wall_s"),
                "model": row.get("model", ""),
                "plan": f"plans/{case}/{row['scenario']}/{policy if seed is None else f'{policy}-s{seed}'}.json",
            })  # fmt: skip
    groups: dict[tuple[str, str], dict[Any, list[dict[str, Any]]]] = {}
    for r in runs:
        groups.setdefault((r["case"], r["policy"]), {}).setdefault(r["seed"], []).append(r)
    summary = []
    cases = list(dict.fromkeys(r["case"] for r in runs))
    order = sorted(groups, key=lambda cp: (cases.index(cp[0]), cp[1] not in REFERENCE_POLICIES, cp[1]))
    for case, policy in order:
        by_seed = groups[case, policy]
        per_seed = {
            name: [_mean(r[name] for r in rows) for rows in by_seed.values()]
            for name in ("sum_rate", "oracle_share", "bound_share", "train_wall_s")
        }
        every = [r for rows in by_seed.values() for r in rows]
        summary.append({
            "case": case, "policy": policy, "seeds": len(by_seed) if None not in by_seed else 0,
            "scenarios": len({r["scenario"] for r in every}),
            "sum_rate": _mean(per_seed["sum_rate"]), "sum_rate_ci95": confidence_interval(per_seed["sum_rate"]),
            "oracle_share": _mean(per_seed["oracle_share"]),
            "oracle_share_ci95": confidence_interval(per_seed["oracle_share"]),
            "oracle_share_min": _least(r["oracle_share"] for r in every),  # the worst episode, any seed
            "bound_share": _mean(per_seed["bound_share"]),
            "bound_share_ci95": confidence_interval(per_seed["bound_share"]),
            "budget_met_share": _mean(float(r["budget_met"]) for r in every),
            "violations": _mean(r["violations"] for r in every),
            "decision_ms_per_slot": _mean(r["decision_ms_per_slot"] for r in every),
            "train_wall_s": _mean(per_seed["train_wall_s"]),
        })  # fmt: skip
    return summary, runs


def _least(values: Iterable[Any]) -> float | None:
    """The smallest value (a None or non-finite one, an episode without a number, counts as None)."""
    vals = [None if v is None or not math.isfinite(float(v)) else float(v) for v in values]
    return None if not vals or None in vals else min(vals)


def _pct(value: float | None, ci: float | None) -> str:
    if value is None:
        return "-"
    return f"{100 * value:.1f} %" + ("" if ci is None else f" +- {100 * ci:.1f}")


def format_table(summary: Sequence[Mapping[str, Any]]) -> str:
    """A markdown table of the summary rows (shares in %, +- the 95 % interval; ``lowest``: the
    worst episode's share of its scenario's oracle, over every seed and test scenario, ``-``
    when some episode has no number)."""
    width = max([len(str(r["policy"])) for r in summary] + [6])
    cw = max([len(str(r["case"])) for r in summary] + [4])
    lines = [
        f"| {'case':{cw}s} | {'policy':{width}s} | seeds | sum rate | of oracle | lowest | of bound | budget met "
        "| violations | ms/slot |",
        f"|{'-' * (cw + 2)}|{'-' * (width + 2)}|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        rate = "-" if r["sum_rate"] is None else f"{r['sum_rate']:.1f}"
        if r["sum_rate_ci95"] is not None:
            rate += f" +- {r['sum_rate_ci95']:.1f}"
        lines.append(
            f"| {r['case']:{cw}s} | {r['policy']:{width}s} | {r['seeds'] or '-'} | {rate} | "
            f"{_pct(r['oracle_share'], r['oracle_share_ci95'])} | {_pct(r['oracle_share_min'], None)} | "
            f"{_pct(r['bound_share'], r['bound_share_ci95'])} | "
            f"{_pct(r['budget_met_share'], None)} | {r['violations']:.2f} | {r['decision_ms_per_slot']:.3g} |"
        )
    return "\n".join(lines)


def write_results(out: Path, cfg: Any, summary: Sequence[Mapping], runs: Sequence[Mapping]) -> None:
    """``summary.csv``, ``runs.csv``, ``benchmark.json``, ``benchmark.md``, ``benchmark.png`` and, for
    cases with several test scenarios, ``benchmark_scenarios.png`` (``cfg``: the
    :class:`eval.benchmark.BenchmarkConfig`)."""
    from eval.benchmark import code_version
    from eval.compare import csv_text

    write_text_atomic(out / "summary.csv", csv_text(summary, SUMMARY_FIELDS))
    write_text_atomic(out / "runs.csv", csv_text(runs, RUN_FIELDS))
    from coisac_env.provenance import environment

    config = {**asdict(cfg), "cases": [c.to_dict() for c in cfg.suite_cases()], "code_version": code_version(),
              "environment": environment()}  # fmt: skip
    write_json_atomic(out / "benchmark.json", {"config": config, "summary": list(summary), "runs": list(runs)})
    write_text_atomic(out / "benchmark.md", format_table(summary) + "\n")
    _figure(out / "benchmark.png", summary)
    _scenario_figure(out / "benchmark_scenarios.png", runs)


def _scenario_figure(path: Path, runs: Sequence[Mapping[str, Any]]) -> None:
    """Share of the oracle per test scenario (x) and policy, one panel per case with several
    scenarios: the mean over seeds, the bar from the lowest to the highest seed; none without
    such a case."""
    by: dict[str, dict[str, dict[str, list[float]]]] = {}
    for r in runs:
        if r["policy"] != "aosca" and r["oracle_share"] is not None:
            by.setdefault(r["case"], {}).setdefault(r["policy"], {}).setdefault(r["scenario"], []).append(
                100 * r["oracle_share"]
            )
    cases = [c for c, pols in by.items() if len({s for p in pols.values() for s in p}) > 1]
    if not cases:
        path.unlink(missing_ok=True)  # a reused folder: no figure of an earlier suite left behind
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from coisac_env.figures import save_figure

    fig, axes = plt.subplots(len(cases), 1, figsize=(10, 3.4 * len(cases)), squeeze=False)
    for ax, case in zip(axes[:, 0], cases, strict=True):
        policies = by[case]
        scenarios = list(dict.fromkeys(s for p in policies.values() for s in p))
        x = np.arange(len(scenarios))
        for j, (policy, shares) in enumerate(policies.items()):
            off = (j - (len(policies) - 1) / 2) * 0.8 / len(policies)
            got = [shares.get(s, [np.nan]) for s in scenarios]
            mid = np.array([np.mean(v) for v in got])
            lo, hi = mid - np.array([min(v) for v in got]), np.array([max(v) for v in got]) - mid
            ax.errorbar(x + off, mid, yerr=[lo, hi], fmt="o", ms=3, capsize=2, label=policy)
        ax.axhline(100, color="k", lw=1, ls="--")
        ax.set_xticks(x, [s.split("-")[-1] for s in scenarios], rotation=60, fontsize=7)
        ax.set_ylabel("% of the oracle's plan")
        ax.set_title(f"{case}: each test scenario (mean over seeds, bars: lowest to highest seed)", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7, ncol=4, loc="lower left")
    fig.tight_layout()
    save_figure(fig, path)


def _figure(path: Path, summary: Sequence[Mapping[str, Any]]) -> None:
    """Share of the oracle per case (groups) and policy (bars), with the 95 % intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from coisac_env.figures import save_figure

    cases = list(dict.fromkeys(r["case"] for r in summary))
    policies = list(dict.fromkeys(r["policy"] for r in summary if r["policy"] != "aosca"))
    by = {(r["case"], r["policy"]): r for r in summary}
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(cases) * max(1, len(policies)) / 2), 4.2))
    width = 0.8 / max(1, len(policies))
    x = np.arange(len(cases))
    for j, policy in enumerate(policies):
        vals = [by.get((c, policy), {}).get("oracle_share") for c in cases]
        errs = [by.get((c, policy), {}).get("oracle_share_ci95") or 0.0 for c in cases]
        heights = [100 * v if v is not None else 0.0 for v in vals]
        ax.bar(x + (j - (len(policies) - 1) / 2) * width, heights, width, yerr=[100 * e for e in errs],
               capsize=3, label=policy)  # fmt: skip
    ax.axhline(100, color="k", lw=1, ls="--", label="oracle (aosca)")
    ax.set_xticks(x, cases, rotation=20, ha="right")
    ax.set_ylabel("sum rate, % of the oracle's plan")
    ax.set_title("Benchmark: mean over seeds, 95 % confidence intervals")
    ax.grid(axis="y", alpha=0.3)
    ax.set_ylim(0, 112)
    ax.legend(fontsize=8, ncol=3, loc="lower center")
    fig.tight_layout()
    save_figure(fig, path)
