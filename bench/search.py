# ruff: noqa: E402  (the import-path fix below must run before the imports)
"""The oracle's targets (issue 9): the search levels on the paper's settings and on random scenarios.

    python bench/search.py                      # paper-1 and paper-2, R_min = 60: none / fast / full
    python bench/search.py --straight           # also the paper's AO-SCA alone from the straight line
    python bench/search.py --random 20          # fast >= none on 20 random scenarios (BSs moved too)
    python bench/search.py --levels fast --csv results/search.csv

Every figure is the returned plan's sum rate by the physics' evaluate (each plan is checked
feasible); times are wall clock on this machine. ``--csv`` writes the rows (atomically).
"""

from __future__ import annotations

import sys
from pathlib import Path

# this file's folder holds bench/optimizer.py, named like the package: keep it off the import path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import io
import os
import time

from coisac_env.scenario import get_scenario
from optimizer import solve


def run(sc, level: str, **opts) -> dict:
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    res = solve(sc, "proposed", search=level, **opts)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    if res.plan is None:
        return {"sum_rate": float("nan"), "feasible": False, "wall_s": wall, "cpu_s": cpu, "start": ""}
    ev = res.plan.evaluate()
    out = {"sum_rate": ev.sum_rate, "feasible": ev.feasible, "wall_s": wall, "cpu_s": cpu, "start": res.start}
    if res.search:  # the paper's AO-SCA alone, as the search's first step ran it
        ao = res.search["ao_sum_rate"]
        out["none"] = {"sum_rate": float("nan") if ao is None else ao, "feasible": ao is not None,
                       "wall_s": res.search["ao_time_s"], "cpu_s": float("nan"), "start": ""}  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default="paper-1,paper-2")
    ap.add_argument("--mi-min", type=float, default=60.0)
    ap.add_argument("--levels", default="none,fast,full")
    ap.add_argument("--straight", action="store_true", help="also --search none --init straight on each preset")
    ap.add_argument("--random", type=int, default=0, metavar="COUNT", help="random scenarios: fast vs none")
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--csv", default=None, metavar="FILE")
    args = ap.parse_args(argv)
    rows = []
    load = os.getloadavg()[0]
    print(f"load average at start {load:.2f} (2 cores)")
    for preset in filter(None, args.presets.split(",")):
        sc = get_scenario(preset, mi_min_bits=args.mi_min)
        cases = [(lv, {}) for lv in args.levels.split(",") if lv and (lv != "none" or "fast" not in args.levels)]
        if args.straight:
            cases.append(("none", {"init": ("straight",)}))
        for level, opts in cases:
            r = run(sc, level, **opts)
            name = level + (" (straight)" if opts else "")
            if "none" in r and level == "fast" and "none" in args.levels:
                rows.append({"scenario": preset, "level": "none", **r["none"]})
                print(f"{preset:8s} {'none':16s} sum rate {r['none']['sum_rate']:9.2f}  (the fast run's first step) "
                      f"wall {r['none']['wall_s']:6.1f} s", flush=True)  # fmt: skip
            r.pop("none", None)
            rows.append({"scenario": preset, "level": name, **r})
            print(f"{preset:8s} {name:16s} sum rate {r['sum_rate']:9.2f}  feasible {r['feasible']}  "
                  f"wall {r['wall_s']:6.1f} s  cpu {r['cpu_s']:6.1f} s", flush=True)  # fmt: skip
    if args.random:
        from eval.scenarios import random_scenario

        base = get_scenario(args.presets.split(",")[0], mi_min_bits=args.mi_min)
        worse = 0
        for seed in range(args.seed0, args.seed0 + args.random):
            sc = random_scenario(base, seed, bs=True)
            fast = run(sc, "fast")
            nan = float("nan")  # the fast run starts with the paper's AO-SCA alone: its result is none's
            none = fast.pop("none", {"sum_rate": nan, "feasible": False, "wall_s": nan, "cpu_s": nan, "start": ""})
            ok = fast["sum_rate"] >= none["sum_rate"] * (1 - 1e-9) or not none["feasible"]
            worse += not ok
            for level, r in (("none", none), ("fast", fast)):
                rows.append({"scenario": f"random-{seed}", "level": level, **r})
            print(f"random-{seed:<3d} none {none['sum_rate']:9.2f} ({none['wall_s']:5.1f} s)  fast "
                  f"{fast['sum_rate']:9.2f} ({fast['wall_s']:5.1f} s)  gain "
                  f"{100 * (fast['sum_rate'] / none['sum_rate'] - 1):+6.2f} %  {'ok' if ok else 'WORSE'}",
                  flush=True)  # fmt: skip
        print(f"fast >= none in {args.random - worse} of {args.random} random scenarios")
    if args.csv:
        import csv

        from coisac_env.plan import write_text_atomic

        keys = list(dict.fromkeys(k for r in rows for k in r))
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
        write_text_atomic(args.csv, buf.getvalue())
        print(f"wrote {args.csv}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
