# ruff: noqa: E402  (the import-path fix below must run before the imports)
"""CPU and wall time of one oracle solve (default: proposed on paper-1, R_min = 100 bits), each block's
share, and how the sensing-power block's conic solves ended.

python bench/optimizer.py [--scenario paper-1] [--mi-min 100] [--scheme proposed] [--search none|fast|full]
    [--max-iter N] [--init straight,bs-visit] [--init-plan PLAN.json] [--bound]

Block shares (wall time) are summed over every start of the multi-start; each start's wall time
and final sum rate are listed too. CPU time is this process's and its worker processes' (user + system) over the solve,
wall the elapsed time: on a loaded machine the wall time grows, the CPU time hardly. The last
lines count the sensing-power block's solver runs in the returned history (every start): how
many ended ``optimal`` with Clarabel, their interior-point iterations, and the SCS retries.
``--bound`` also times the upper bound at ``coisac optimize``'s quick setting (the rest of that
command's CPU time besides the solve and its start-up).
Issue 12's figures: ``--mi-min 60 --search none`` on paper-1 and paper-2 (see docs/optimizer.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

# this file is named like the package: keep its folder off the import path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import os
import time

from coisac_env.scenario import get_scenario
from optimizer import solve


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="paper-1")
    ap.add_argument("--mi-min", type=float, default=100.0)
    ap.add_argument("--scheme", default="proposed")
    ap.add_argument("--max-iter", type=int, default=None)
    ap.add_argument("--init", default=None, help="comma-separated initial trajectories (default: the scheme's)")
    ap.add_argument("--init-plan", default=None, help="an extra start: a plan file")
    ap.add_argument("--search", default="fast", choices=["none", "fast", "full"], help="global search level")
    ap.add_argument("--bound", action="store_true", help="also time the quick upper bound of `coisac optimize`")
    args = ap.parse_args(argv)
    sc = get_scenario(args.scenario, mi_min_bits=args.mi_min)
    opts = {} if args.max_iter is None else {"max_iter": args.max_iter}
    if args.init:
        opts["init"] = tuple(args.init.split(","))
    t0, c0 = time.perf_counter(), _cpu()
    res = solve(sc, args.scheme, init_plan=args.init_plan, search=args.search, **opts)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    m = res.plan.metrics if res.plan else {"sum_rate": float("nan"), "radar_mi": res.best_mi}
    print(f"{args.scheme} on {args.scenario}, R_min = {args.mi_min:g} bits, search {args.search}: "
          f"CPU {cpu:.1f} s, wall {wall:.1f} s, {len(res.history) - 1} AO iterations, status {res.status}, "
          f"sum rate {m['sum_rate']:.3f}, MI {m['radar_mi']:.3f}, start {res.start}")  # fmt: skip
    for st in res.starts:
        obj = "-" if st["objective"] is None else f"{st['objective']:.3f}"
        it = f"{st['iterations']} it"
        print(f"  start {st['name']:10s} {st['time_s']:7.2f} s  {it}  {st['status']:9s} sum rate {obj}")
    times = res.block_times()
    total = sum(times.values())
    for name, t in sorted(times.items(), key=lambda kv: -kv[1]):
        print(f"  {name:14s} {t:7.2f} s  {100 * t / wall:5.1f} %")
    print(f"  {'other':14s} {wall - total:7.2f} s  {100 * (wall - total) / wall:5.1f} %  (evaluation, bookkeeping)")
    if res.search:
        print(f"  search {res.search['level']}: {res.search['time_s']:.1f} s of stages (beside AO-SCA alone, "
              f"{res.search['ao_time_s']:.1f} s), AO-SCA alone {res.search['ao_sum_rate']}")  # fmt: skip
    _print_solves(res)
    if args.bound:
        from optimizer import upper_bound
        from optimizer.cli import QUICK_BOUND

        t0, c0 = time.perf_counter(), _cpu()
        bound = upper_bound(sc, **QUICK_BOUND)
        print(f"  quick upper bound {bound.value:.4f}: CPU {_cpu() - c0:.2f} s, wall {time.perf_counter() - t0:.2f} s")
    return 0


def _cpu() -> float:
    """CPU seconds (user + system) of this process and of its finished child processes (the search's workers)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _print_solves(res) -> None:
    """The sensing-power block's solver runs over every start's history."""
    runs = [
        s
        for hist in (res.start_histories or {"": res.history}).values()
        for rec in hist
        for s in rec.blocks.get("sensing_power", {}).get("solves", [])
    ]
    clarabel = [s for s in runs if s["solver"] == "CLARABEL"]
    optimal = [s for s in clarabel if s["status"] == "optimal"]
    its = sorted(s["iterations"] for s in clarabel if s["iterations"] is not None)
    scs = len(runs) - len(clarabel)
    span = f"{its[0]}-{its[-1]} iterations (median {its[len(its) // 2]})" if its else "no iterations recorded"
    print(f"  sensing_power solves: {len(optimal)} of {len(clarabel)} Clarabel runs optimal, {span}, "
          f"{sum(i <= 40 for i in its)} within 40 iterations; {scs} SCS retries")  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
