"""``coisac bound``: a rigorous upper bound on the mission sum rate (:func:`optimizer.upper_bound`).

    coisac bound --scenario paper-1 --mi-min 60
    coisac bound --scenario paper-2 --mi-min 100 --cell-m 4 --json --out bound.json

Every feasible plan's sum rate is at most the printed value (docs/optimizer.md, "Upper bound").
Exit status 0 on success, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json

from coisac_env.cli import add_scenario_args, scenario_from_args
from coisac_env.errors import InputError

__all__ = ["register", "cmd_bound"]


def _format(name: str, sc, b) -> str:
    return "\n".join(
        [
            f"upper bound  {b.value:10.2f}  bits/s/Hz summed over slots ({name}, R_min {sc.mi_min_bits:g} bits, "
            f"P^c {sc.p_comm_max_w:g} W, P^s {sc.p_sense_max_w:g} W)",
            f"rate part    {b.rate_part:10.2f}  (the bound with no MI budget, at the same multipliers)",
            f"sensing part {b.sensing_part:10.2f}  (how much the MI budget lowers the bound)",
            "per UAV      " + "  ".join(f"uav{k}={v:.2f}" for k, v in enumerate(b.per_uav)),
            f"lam {b.lam:.4g} bits/s/Hz per bit; grid {b.grid_cells} cells of {b.cell_m:g} m; "
            f"{b.evaluations} dual evaluations; {b.time_s:.1f} s",
            f"method: {b.method}",
        ]
    )


def cmd_bound(args: argparse.Namespace) -> int:
    from coisac_env.plan import write_json_atomic
    from optimizer.bound import upper_bound

    sc = scenario_from_args(args)
    options = {}
    if args.cell_m is not None:
        if not args.cell_m > 0:
            raise InputError(f"--cell-m: must be > 0, got {args.cell_m!r}")
        options["cell_m"] = args.cell_m
    if args.mu_iters is not None:
        if args.mu_iters < 0:
            raise InputError(f"--mu-iters: must be >= 0, got {args.mu_iters!r}")
        options["mu_iters"] = args.mu_iters
    b = upper_bound(sc, **options)
    data = {"scenario": args.scenario, "mi_min_bits": sc.mi_min_bits, **b.to_dict()}
    if args.out:
        write_json_atomic(args.out, data)
    if args.json:
        print(json.dumps(data))
    else:
        print(_format(args.scenario, sc, b) + (f"\nwrote {args.out}" if args.out else ""))
    return 0


def register(subparsers) -> None:
    """Add ``bound`` to the ``coisac`` command line."""
    p = subparsers.add_parser("bound", help="a rigorous upper bound on the sum rate of every feasible plan")
    add_scenario_args(p)
    p.add_argument("--cell-m", type=float, default=None, metavar="M", help="grid cell side (default 5 m)")
    p.add_argument(
        "--mu-iters", type=int, default=None, metavar="N", help="subgradient steps on the multipliers (default 40)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", metavar="FILE", help="also write the JSON object here (atomically)")
    p.set_defaults(func=cmd_bound)
