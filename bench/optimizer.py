# ruff: noqa: E402  (the import-path fix below must run before the imports)
"""Wall time of the proposed scheme on paper-1 (R_min = 100 bits) and each block's share.

python bench/optimizer.py [--scenario paper-1] [--mi-min 100] [--scheme proposed] [--search none|fast|full]
    [--max-iter N] [--init straight,bs-visit] [--init-plan PLAN.json]

Block shares are summed over every start of the multi-start; each start's wall time and final
sum rate are listed too.
"""

from __future__ import annotations

import sys
from pathlib import Path

# this file is named like the package: keep its folder off the import path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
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
    args = ap.parse_args(argv)
    sc = get_scenario(args.scenario, mi_min_bits=args.mi_min)
    opts = {} if args.max_iter is None else {"max_iter": args.max_iter}
    if args.init:
        opts["init"] = tuple(args.init.split(","))
    t0 = time.perf_counter()
    res = solve(sc, args.scheme, init_plan=args.init_plan, search=args.search, **opts)
    wall = time.perf_counter() - t0
    m = res.plan.metrics if res.plan else {"sum_rate": float("nan"), "radar_mi": res.best_mi}
    print(f"{args.scheme} on {args.scenario}, R_min = {args.mi_min:g} bits: wall {wall:.1f} s, "
          f"{len(res.history) - 1} AO iterations, status {res.status}, "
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
