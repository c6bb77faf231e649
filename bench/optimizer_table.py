# ruff: noqa: E402  (the import-path fix below must run before the imports)
"""Regenerate docs/optimizer-results.md: the 5 schemes x {paper-1, paper-2} x {60, 100 bits} at P = 10 W.

/work/venv/bin/python bench/optimizer_table.py [--out docs/optimizer-results.md] [--max-iter N]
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="docs/optimizer-results.md")
    ap.add_argument("--max-iter", type=int, default=None)
    args = ap.parse_args(argv)
    opts = {} if args.max_iter is None else {"max_iter": args.max_iter}
    lines = [
        "# AO-SCA oracle: the paper's settings at P = 10 W",
        "",
        "Regenerate with `/work/venv/bin/python bench/optimizer_table.py` (2-core machine, shared).",
        "Sum rate in bits/s/Hz summed over the 40 slots, MI in bits, time in seconds. Every feasible",
        "row was checked by `coisac_env.physics.evaluate`.",
        "",
        "| setting | R_min | scheme | sum rate | MI | status | feasible | time |",
        "|---|---|---|---|---|---|---|---|",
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
                    f"| {m['feasible']} | {dt:.1f} |"
                )
                if name == "proposed":
                    notes.append(f"- {preset}, R_min = {mi:g}: {_behaviour(res.plan)}")
            else:
                lines.append(f"| {preset} | {mi:g} | {name} | - | {res.best_mi:.2f} | infeasible | False | {dt:.1f} |")
            print(lines[-1], flush=True)
    lines += ["", "Trajectory and delta of the proposed plans:", "", *notes, ""]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
