# ruff: noqa: E402  (the import-path fix below must run before the imports)
"""The sum-rate upper bound (optimizer.upper_bound) on the paper's settings: value, parts, time.

/work/main/.venv/bin/python bench/bound.py [--scenarios paper-1,paper-2] [--mi-min 60,100]
    [--cell-m 5] [--mu-iters 40]

One line per (scenario, R_min): the bound, its rate and sensing parts, lam, grid size, dual
evaluations, wall and CPU time (the CPU time is what one core costs on an idle machine).
"""

from __future__ import annotations

import sys
from pathlib import Path

# this file is named like the package's module: keep its folder off the import path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import time

from coisac_env.scenario import get_scenario
from optimizer import upper_bound


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenarios", default="paper-1,paper-2")
    ap.add_argument("--mi-min", default="60,100", help="comma-separated R_min values, bits")
    ap.add_argument("--cell-m", type=float, default=None)
    ap.add_argument("--mu-iters", type=int, default=None)
    args = ap.parse_args(argv)
    opts = {}
    if args.cell_m is not None:
        opts["cell_m"] = args.cell_m
    if args.mu_iters is not None:
        opts["mu_iters"] = args.mu_iters
    upper_bound(get_scenario("paper-1", num_slots=3, duration_s=60.0), cell_m=50.0, mu_iters=1)  # compile
    print(f"{'scenario':10s} {'R_min':>6s} {'bound':>9s} {'rate':>9s} {'sensing':>8s} {'lam':>7s} "
          f"{'cells':>7s} {'evals':>5s} {'wall s':>7s} {'cpu s':>6s}")  # fmt: skip
    for name in args.scenarios.split(","):
        for r in args.mi_min.split(","):
            sc = get_scenario(name, mi_min_bits=float(r))
            c0 = time.process_time()
            b = upper_bound(sc, **opts)
            cpu = time.process_time() - c0
            print(f"{name:10s} {float(r):6g} {b.value:9.2f} {b.rate_part:9.2f} {b.sensing_part:8.2f} {b.lam:7.3f} "
                  f"{b.grid_cells:7d} {b.evaluations:5d} {b.time_s:7.1f} {cpu:6.1f}", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
