# ruff: noqa: E402  (the import-path fix below must run before the imports)
"""Regenerate docs/optimizer-results.md: the 5 schemes x {paper-1, paper-2} x {60, 100 bits} at P = 10 W,
and the oracle against the heuristics and a learned plan on paper-1, R_min = 60.

/work/venv/bin/python bench/optimizer_table.py [--out docs/optimizer-results.md] [--max-iter N]
    [--ppo-plan runs/ppo-paper1/best_plan.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

# this file is named like the package: keep its folder off the import path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import time
from pathlib import Path

import numpy as np

from coisac_env.scenario import get_scenario
from optimizer import SCHEMES, solve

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
    t0 = time.perf_counter()
    res = solve(sc, "proposed", **opts)
    rows.append(("proposed (multi-start)", res.plan, time.perf_counter() - t0, _starts(res)))
    if ppo is not None:
        t0 = time.perf_counter()
        res = solve(sc, "proposed", init_plan=ppo, **opts)
        rows.append(("proposed (warm-started from PPO)", res.plan, time.perf_counter() - t0, _starts(res)))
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
    best = rows[-1][1]
    out += ["", f"- best oracle plan: {_behaviour(best)}", ""]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/optimizer-results.md")
    ap.add_argument("--max-iter", type=int, default=None)
    ap.add_argument("--ppo-plan", default="runs/ppo-paper1/best_plan.json", help="a learned plan for paper-1, 60 bits")
    args = ap.parse_args(argv)
    opts = {} if args.max_iter is None else {"max_iter": args.max_iter}
    cmd = "/work/venv/bin/python bench/optimizer_table.py" + (f" --max-iter {args.max_iter}" if args.max_iter else "")
    lines = [
        "# AO-SCA oracle: the paper's settings at P = 10 W",
        "",
        f"Regenerate with `{cmd}` (2-core machine, shared with other jobs, so times are indicative).",
        "Sum rate in bits/s/Hz summed over the 40 slots, MI in bits, time in seconds (all starts).",
        "Every feasible row was checked by `coisac_env.physics.evaluate`. `start` is the initial",
        "trajectory whose result won (the multi-start of docs/optimizer.md: `straight` and `bs-visit`",
        "for every scheme that optimizes the trajectory, `straight` only for `static`), with each",
        "start's final sum rate in brackets.",
        "",
        "| setting | R_min | scheme | sum rate | MI | status | feasible | time | start |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    notes = []
    for preset, mi in CASES:
        sc = get_scenario(preset, mi_min_bits=mi, p_comm_max_w=10.0, p_sense_max_w=10.0)
        for name in SCHEMES:
            t0 = time.perf_counter()
            res = solve(sc, name, **opts)
            dt = time.perf_counter() - t0
            if res.plan is not None:
                m = res.plan.metrics
                lines.append(
                    f"| {preset} | {mi:g} | {name} | {m['sum_rate']:.2f} | {m['radar_mi']:.2f} | {res.status} "
                    f"| {m['feasible']} | {dt:.1f} | {_starts(res)} |"
                )
                if name == "proposed":
                    notes.append(f"- {preset}, R_min = {mi:g}: {_behaviour(res.plan)}")
            else:
                lines.append(
                    f"| {preset} | {mi:g} | {name} | - | {res.best_mi:.2f} | infeasible | False | {dt:.1f} | - |"
                )
            print(lines[-1], flush=True)
    lines += ["", "Trajectory and delta of the proposed plans:", "", *notes, ""]
    lines += _comparison(args.ppo_plan, opts)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
