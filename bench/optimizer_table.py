# ruff: noqa: E402  (the import-path fix below must run before the imports)
"""Regenerate docs/optimizer-results.md: the 5 schemes x {paper-1, paper-2} x {60, 100 bits} at P = 10 W,
each without and with the global search, the upper bound, and the oracle against the heuristics
and a learned plan on paper-1, R_min = 60.

python bench/optimizer_table.py [--out docs/optimizer-results.md] [--max-iter N] [--levels none,fast]
    [--ppo-plan runs/ppo-paper1/best_plan.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

# this file is named like the package: keep its folder off the import path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import time

import numpy as np

from coisac_env.scenario import get_scenario
from optimizer import SCHEMES, solve
from optimizer.schemes import PAPER_SCHEMES

CASES = [("paper-1", 60.0), ("paper-1", 100.0), ("paper-2", 60.0), ("paper-2", 100.0)]


def _behaviour(plan) -> str:
    sc = plan.scenario
    speed = np.linalg.norm(np.diff(plan.trajectory, axis=0), axis=-1) / sc.slot_s  # (N-1, K)
    centre = sc.bs_xy.mean(axis=0)
    d_opt = np.linalg.norm(plan.trajectory - centre, axis=-1).min(axis=0)
    from coisac_env.plan import straight_line_trajectory

    d_str = np.linalg.norm(straight_line_trajectory(sc) - centre, axis=-1).min(axis=0)
    return (
        f"speed {speed.min():.1f}-{speed.max():.1f} m/s; closest approach to the BS centroid "
        f"{', '.join(f'{a:.0f}' for a in d_opt)} m (straight: {', '.join(f'{b:.0f}' for b in d_str)} m); "
        f"delta in [{plan.delta.min():.3f}, {plan.delta.max():.3f}], {int((plan.delta > 1e-9).sum())} slots sensing"
    )


def _starts(res) -> str:
    each = ", ".join(
        f"{s['name']} {s['objective']:.1f}" if s["objective"] is not None else f"{s['name']} {s['status']}"
        for s in res.starts
    )
    return f"{res.start} ({each})" if len(res.starts) > 1 else res.start


def _comparison(ppo_path: str, opts: dict) -> list[str]:
    """paper-1, R_min = 60: the oracle against the env heuristics and a learned plan."""
    from agents.heuristics import GreedyPolicy, StraightPolicy
    from coisac_env.plan import read_plan

    sc = get_scenario("paper-1", mi_min_bits=60.0, p_comm_max_w=10.0, p_sense_max_w=10.0)
    rows: list[tuple[str, object, float, str]] = []
    for pol in (StraightPolicy(), GreedyPolicy()):
        t0 = time.perf_counter()
        rows.append((f"{pol.name} (agents.heuristics, env allocator)", pol.plan(sc), time.perf_counter() - t0, ""))
    ppo = None
    if Path(ppo_path).exists():
        ppo = read_plan(ppo_path)
        rows.append((f"PPO (`{ppo_path}`)", ppo, float("nan"), ""))
    for level in ("none", "fast", "full"):
        t0 = time.perf_counter()
        res = solve(sc, "proposed", search=level, **opts)
        rows.append((f"proposed, search {level}", res.plan, time.perf_counter() - t0, _starts(res)))
    if ppo is not None:
        t0 = time.perf_counter()
        res = solve(sc, "proposed", init_plan=ppo, **opts)
        rows.append(("proposed (search fast, warm-started from PPO)", res.plan, time.perf_counter() - t0, _starts(res)))
    out = [
        "## The oracle against the heuristics and a learned policy (paper-1, R_min = 60 bits, P = 10 W)",
        "",
        "Every plan evaluated by `coisac_env.physics.evaluate` on the same scenario.",
        "",
        "| plan | sum rate | MI | feasible | time | start |",
        "|---|---|---|---|---|---|",
    ]
    for label, plan, dt, start in rows:
        ev = plan.evaluate()
        t = "-" if dt != dt else f"{dt:.1f}"
        out.append(f"| {label} | {ev.sum_rate:.2f} | {ev.radar_mi:.2f} | {ev.feasible} | {t} | {start} |")
        print(out[-1], flush=True)
    best = max((r[1] for r in rows), key=lambda p: p.evaluate().sum_rate)
    out += ["", f"- best plan: {_behaviour(best)}", ""]
    return out


def _bound(sc) -> float | None:
    try:
        from optimizer import upper_bound
    except ImportError:  # no bound in this version
        return None
    return float(upper_bound(sc).value)


def _versions() -> str:
    """The oracle's environment (:func:`coisac_env.provenance.environment`: the numerics and the
    solvers) as one line of text."""
    from coisac_env.provenance import environment

    env = environment()
    names = ("numpy", "scipy", "numba", "cvxpy", "clarabel", "scs")
    return ", ".join([f"coisac {env['coisac']}", f"Python {env['python']}",
                      *(f"{n} {env['packages'][n]}" for n in names)])  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/optimizer-results.md")
    ap.add_argument("--max-iter", type=int, default=None)
    ap.add_argument("--levels", default="none,fast", help="search levels, one column each")
    ap.add_argument("--ppo-plan", default="runs/ppo-paper1/best_plan.json", help="a learned plan for paper-1, 60 bits")
    args = ap.parse_args(argv)
    levels = [x for x in args.levels.split(",") if x]
    opts = {} if args.max_iter is None else {"max_iter": args.max_iter}
    cmd = "python bench/optimizer_table.py" + (f" --max-iter {args.max_iter}" if args.max_iter else "")
    cmd += f" --levels {args.levels}" if args.levels != "none,fast" else ""
    heads = " | ".join(f"sum rate ({lv}) | time ({lv})" for lv in levels)
    lines = [
        "# AO-SCA oracle: the paper's settings at P = 10 W",
        "",
        f"Regenerate with `{cmd}` (2-core machine, shared with other jobs, so times are indicative).",
        "Sum rate in bits/s/Hz summed over the 40 slots, MI in bits (of the last level's plan), time in",
        "seconds. `none` is the paper's AO-SCA alone (multi-start: `straight` and `bs-visit` for every",
        "scheme that optimizes the trajectory); `fast` adds the global search of docs/search.md, run",
        "from two start sets (its own, and the same plus the one-step rate ascent's flight), and",
        "AO-SCA from each search's plan, keeping the best (its first step is the `none` run, whose",
        "figures fill that column; `static` has a fixed trajectory: no search). Every feasible plan",
        "was checked by `coisac_env.physics.evaluate`. `bound` is `optimizer.upper_bound` (valid for",
        "every feasible plan of the setting); `gap` is (bound - best) / bound.",
        "",
        f"Made with {_versions()}.",
        "",
        f"| setting | R_min | scheme | {heads} | MI | status | bound | gap |",
        "|---|---|---|" + "---|---|" * len(levels) + "---|---|---|---|",
    ]
    notes = []
    for preset, mi in CASES:
        sc = get_scenario(preset, mi_min_bits=mi, p_comm_max_w=10.0, p_sense_max_w=10.0)
        bound = _bound(sc)
        for name in PAPER_SCHEMES:
            cells, best, last = [], float("-inf"), None
            for lv in levels:
                if lv == "none" and "fast" in levels and SCHEMES[name].optimize_trajectory:
                    cells.append("")  # filled in from the fast run below
                    continue
                t0 = time.perf_counter()
                res = solve(sc, name, search=lv, **opts)
                dt = time.perf_counter() - t0
                last = res
                if lv == "fast" and "none" in levels and res.search:
                    # the fast run starts with the paper's AO-SCA alone: its result is the none column
                    none = res.search["ao_sum_rate"]
                    i = levels.index("none")
                    cells[i] = "infeasible | -" if none is None else f"{none:.2f} | {res.search['ao_time_s']:.1f}"
                if res.plan is not None:
                    ev = res.plan.evaluate()
                    assert ev.feasible, ev.violations
                    best = max(best, ev.sum_rate)
                    cells.append(f"{ev.sum_rate:.2f} | {dt:.1f}")
                else:
                    cells.append(f"infeasible (MI {res.best_mi:.2f}) | {dt:.1f}")
            mi_txt = "-" if last.plan is None else f"{last.plan.metrics['radar_mi']:.2f}"
            b_txt = "-" if bound is None else f"{bound:.1f}"
            gap = "-" if bound is None or best == float("-inf") else f"{100 * (bound - best) / bound:.1f} %"
            lines.append(f"| {preset} | {mi:g} | {name} | {' | '.join(cells)} | {mi_txt} | {last.status} "
                         f"| {b_txt} | {gap} |")  # fmt: skip
            if name == "proposed" and last.plan is not None:
                notes.append(f"- {preset}, R_min = {mi:g} ({levels[-1]}): {_behaviour(last.plan)}")
            print(lines[-1], flush=True)
    lines += ["", "Trajectory and delta of the proposed plans:", "", *notes, ""]
    lines += _comparison(args.ppo_plan, opts)
    from coisac_env.plan import write_text_atomic

    write_text_atomic(args.out, "\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
