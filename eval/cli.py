"""Subcommands of ``coisac`` from the evaluation package (registered by coisac_env.cli):
``plot``, ``compare`` and ``demo``."""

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


def cmd_compare(args: argparse.Namespace) -> int:
    from eval.main import compare_main

    compare_main(args)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from eval.main import demo_main

    demo_main(args)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from eval.main import add_compare_args, add_demo_args

    p = sub.add_parser("plot", help="draw plans: trajectories over the BS layout, per-slot rate and delta")
    p.add_argument("plans", nargs="+", metavar="[NAME=]PLAN.json", help="plans of one scenario")
    p.add_argument("--out", required=True, metavar="FIG.png", help="figure file (png, pdf, svg)")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("compare", help="learned policies vs the AO-SCA oracle and heuristics: table, CSV/JSON, figures")
    add_compare_args(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("demo", help="train PPO briefly, solve AO-SCA, print the comparison and save a figure")
    add_demo_args(p)
    p.set_defaults(func=cmd_demo)
