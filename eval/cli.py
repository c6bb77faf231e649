"""Subcommands of ``coisac`` from the evaluation package (registered by coisac_env.cli):
``plot``, ``compare`` and ``demo``."""

from __future__ import annotations

import argparse

__all__ = ["register"]


#: Figure formats ``coisac plot --out`` writes (by the file's suffix).
FIGURE_FORMATS = ("png", "pdf", "svg")


def cmd_plot(args: argparse.Namespace) -> int:
    """Read every plan, check ``--out`` first, draw, write the figure atomically (regular files only)."""
    import io

    from coisac_env.errors import InputError
    from coisac_env.plan import check_output_path, read_plan, write_bytes_atomic
    from coisac_env.validate import safe_text, text

    fmt = str(args.out).rpartition(".")[2].lower() if "." in str(args.out) else ""
    if fmt not in FIGURE_FORMATS:
        raise InputError(f"--out: the figure's suffix must be one of {', '.join(FIGURE_FORMATS)}, got {args.out!r}")
    check_output_path(args.out, force=args.force)
    plans = {}
    for item in args.plans:
        name, sep, path = item.partition("=")
        plan = read_plan(path if sep else item)
        plans[text("plot: plan name", name) if sep else plan.scheme] = plan
    first = next(iter(plans.values())).scenario
    for name, plan in plans.items():
        if plan.scenario != first:
            raise InputError(f"plot: plan {name!r} is for another scenario than the first plan")
    from eval import plots  # selects matplotlib's Agg backend

    fig = plots.plot_plans(plans)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format=fmt, dpi=120)
    finally:
        plots.plt.close(fig)
    write_bytes_atomic(args.out, buf.getvalue(), force=args.force)
    print(f"wrote {safe_text(args.out)}")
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
    from coisac_env.cli import add_out_args
    from eval.main import add_compare_args, add_demo_args

    p = sub.add_parser("plot", help="draw plans: trajectories over the BS layout, per-slot rate and delta")
    p.add_argument("plans", nargs="+", metavar="[NAME=]PLAN.json", help="plans of one scenario")
    add_out_args(p, "figure file (png, pdf, svg), written atomically", required=True, metavar="FIG.png")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("compare", help="learned policies vs the AO-SCA oracle and heuristics: table, CSV/JSON, figures")
    add_compare_args(p)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("demo", help="train PPO briefly, solve AO-SCA, print the comparison and save a figure")
    add_demo_args(p)
    p.set_defaults(func=cmd_demo)
