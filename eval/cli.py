"""Subcommands of ``coisac`` from the evaluation package (registered by coisac_env.cli)."""

from __future__ import annotations

import argparse

__all__ = ["register"]


def cmd_plot(args: argparse.Namespace) -> int:
    from coisac_env.errors import InputError
    from coisac_env.plan import read_plan
    from eval.plots import plot_plans, save_figure

    plans = {}
    for item in args.plans:
        name, sep, path = item.partition("=")
        plan = read_plan(path if sep else item)
        plans[name if sep else plan.scheme] = plan
    first = next(iter(plans.values())).scenario
    for name, plan in plans.items():
        if plan.scenario != first:
            raise InputError(f"plot: plan {name!r} is for another scenario than the first plan")
    save_figure(plot_plans(plans), args.out)
    print(f"wrote {args.out}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="draw plans: trajectories over the BS layout, per-slot rate and delta")
    p.add_argument("plans", nargs="+", metavar="[NAME=]PLAN.json", help="plans of one scenario")
    p.add_argument("--out", required=True, metavar="FIG.png", help="figure file (png, pdf, svg)")
    p.set_defaults(func=cmd_plot)
