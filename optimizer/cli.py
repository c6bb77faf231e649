"""``coisac optimize``: run one scheme of the AO-SCA oracle and write its plan.

    coisac optimize --scenario paper-1 --scheme proposed --mi-min 100 --p-max 10 --out plan.json
    coisac optimize --scenario paper-1 --mi-min 60 --init-plan runs/ppo-paper1/best_plan.json --out plan.json
    coisac optimize --scenario paper-1 --mi-min 60 --search none --init straight   # the paper's AO-SCA alone
    coisac optimize --scenario paper-1 --mi-min 60 --set channel.swerling=1 --plan-model average --out p.json
    coisac optimize --scenario paper-1 --mi-min 60 --mi-margin 0.1 --out p.json    # 10 % above the budget

Exit status 0 on success, 2 on bad input, 3 when the MI budget cannot be met (no plan written).
"""

from __future__ import annotations

import argparse

from coisac_env.cli import add_scenario_args, fail, scenario_from_args
from coisac_env.errors import InputError

__all__ = ["register", "cmd_optimize", "EXIT_INFEASIBLE"]

EXIT_INFEASIBLE = 3
#: the bound's quick setting for the gap ``coisac optimize`` prints (about 2 s at paper size,
#: about 1 % above the default setting's value)
QUICK_BOUND = {"cell_m": 10.0, "mu_iters": 20}


def cmd_optimize(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from coisac_env.plan import check_output_path, write_json_atomic
    from coisac_env.validate import safe_text
    from optimizer import solve

    sc = scenario_from_args(args)
    if args.out:
        check_output_path(args.out, force=args.force)  # before the solve: a bad --out fails at once
    if args.p_max is not None:
        if not args.p_max > 0:
            raise InputError(f"--p-max: must be > 0, got {args.p_max!r}")
        sc = sc.with_overrides(p_comm_max_w=args.p_max, p_sense_max_w=args.p_max)
    if args.max_iter is not None and args.max_iter < 1:
        raise InputError(f"--max-iter: must be >= 1, got {args.max_iter!r}")
    options = {} if args.max_iter is None else {"max_iter": args.max_iter}
    options["search"] = args.search
    if args.plan_model != "nominal":
        options["plan_model"] = args.plan_model
    if not (0.0 <= args.mi_margin <= 10.0):  # also refuses nan
        raise InputError(f"--mi-margin: expected a fraction in [0, 10], got {args.mi_margin!r}")
    if args.mi_margin:
        options["budget_margin"] = args.mi_margin
    if args.mi_confidence is not None:
        if not (0.0 < args.mi_confidence < 1.0):  # also refuses nan
            raise InputError(f"--mi-confidence: expected a probability in (0, 1), got {args.mi_confidence!r}")
        options["mi_confidence"] = args.mi_confidence
    if args.init:
        options["init"] = tuple(x.strip() for x in args.init.split(",") if x.strip())
    init_plan = None
    if args.init_plan:
        from optimizer.ao import load_init_plan

        init_plan = load_init_plan(sc, args.init_plan)  # InputError (exit 2) on a bad file
    bar = tqdm(desc=args.scheme, unit="it", disable=args.quiet, leave=False)

    def progress(rec) -> None:
        bar.set_postfix(rate=f"{rec.objective:.2f}", mi=f"{rec.radar_mi:.2f}")
        bar.update(1)

    def search_log(rec) -> None:
        rate = "-" if rec["sum_rate"] is None else f"{rec['sum_rate']:.2f}"
        bar.set_description(f"{args.scheme} search:{rec['stage']}")
        bar.set_postfix(rate=rate)

    try:
        res = solve(sc, args.scheme, progress=progress, init_plan=init_plan, search_log=search_log, **options)
    finally:
        bar.close()
    planning = res.planning
    if res.plan is None:
        raised = planning.get("steps", [{}])[-1].get("mi_min_bits", sc.mi_min_bits) if planning else sc.mi_min_bits
        aim = f" (planned for {raised:g} bits)" if raised != sc.mi_min_bits else ""
        return fail(
            f"infeasible: the radar-MI budget of {sc.mi_min_bits:g} bits{aim} cannot be met "
            f"(largest MI found {res.best_mi:.4f} bits); no plan written",
            status=EXIT_INFEASIBLE,
        )
    bound_line = ""
    if args.plan_model == "average" and not args.no_bound:
        bound_line = "  no upper bound: the bound is the paper's model's, not the average model's"
    elif not args.no_bound:
        from optimizer import certified_gap, upper_bound

        bound = upper_bound(sc, **QUICK_BOUND)
        gap = certified_gap(res.plan.metrics["sum_rate"], bound)
        res.plan.extra.setdefault("optimizer", {}).update({"upper_bound": bound.value, "certified_gap": gap})
        bound_line = (f"  upper bound {bound.value:.2f} ({bound.time_s:.1f} s; `coisac bound` gives the tighter "
                      f"one): certified within {100 * gap:.1f} % of the optimum")  # fmt: skip
    if args.out:
        from coisac_env.provenance import environment

        write_json_atomic(args.out, {**res.plan_dict, "environment": environment()}, force=args.force)
    m = res.plan.metrics
    times = ", ".join(f"{k} {v:.2f}s" for k, v in res.block_times().items())
    print(
        f"{args.scheme}: sum rate {m['sum_rate']:.4f} bits/s/Hz, radar MI {m['radar_mi']:.4f} bits "
        f"(budget {sc.mi_min_bits:g}), feasible {m['feasible']}, status {res.status}, "
        f"{len(res.history) - 1} iterations, {res.time_s:.1f} s ({times})"
        + (f"; wrote {safe_text(args.out)}" if args.out else "")
    )
    if planning:
        last = planning["steps"][planning["plan_step"]]
        what = "expected MI" if planning["expected_mi"] else f"{planning['plan_model']}-model MI"
        reached = last["expected_radar_mi"] if planning["expected_mi"] else last["radar_mi"]
        if planning["mi_confidence"] is not None:
            what = (
                f"P(MI >= {planning['mi_target_bits']:g}) = {last.get('budget_met_probability', 0.0):.3f} "
                f"(wanted {planning['mi_confidence']:g}, {planning['chance_draws']} draws), {what}"
            )
        print(f"  planned on the {planning['plan_model']} model for an MI of {planning['mi_target_bits']:g} bits "
              f"(margin {planning['budget_margin']:g}): {planning['plan_model']}-model sum rate "
              f"{last['sum_rate']:.4f}, {what} {reached:.4f} bits"
              + ("" if planning["target_met"] else " (target NOT met)")
              + f", {len(planning['steps'])} run(s) of the oracle, last on a budget of {last['mi_min_bits']:.4f}"
              "; the figures above are the paper's model's")  # fmt: skip
    if bound_line:
        print(bound_line)
    if res.search:
        stages = ", ".join(
            f"{st.get('start', '')}:{st['stage']} {st['sum_rate']:.2f}".lstrip(":")
            for st in res.search["stages"]
            if st["sum_rate"] is not None
        )
        ao = res.search["ao_sum_rate"]
        print(f"  AO-SCA alone {'infeasible' if ao is None else f'{ao:.2f}'} ({res.search['ao_time_s']:.1f} s); "
              f"search {res.search['level']} ({res.search['time_s']:.1f} s): {stages}; "
              f"returned: {returned_text(res.start, res.search)}")  # fmt: skip
    if len(res.starts) > 1:
        each = ", ".join(
            f"{s['name']} {s['objective']:.2f}" if s["objective"] is not None else f"{s['name']} {s['status']}"
            for s in res.starts
        )
        print(f"  best of {len(res.starts)} starts: {res.start} ({each})")
    return 0


def returned_text(start: str, search: dict) -> str:
    """What ``coisac optimize`` returned, for its summary line: AO-SCA's own plan (``start`` is
    not ``"search"``), or AO-SCA from the plan of the search that won (``search["won"]``, an
    index into ``search["search_names"]``: a start set, or ``"full"``)."""
    if start != "search":
        return "AO-SCA alone"
    won, names = search.get("won"), search.get("search_names", [])
    which = ""
    if won is not None and won < len(names):
        which = " (the full stages)" if names[won] == "full" else f" ({names[won]} starts)"
    return "AO-SCA from the search plan" + which


def cmd_schemes(args) -> int:
    """List the registered schemes: what each optimizes and what it holds fixed."""
    from optimizer.schemes import PAPER_SCHEMES, SCHEMES

    for name, cfg in SCHEMES.items():
        origin = "paper" if name in PAPER_SCHEMES else "coisac"
        print(f"{name:14s} [{origin}] {cfg.description}")
        print(f"{'':14s}   runs:  {', '.join(cfg.blocks())}")
        print(f"{'':14s}   fixes: {', '.join(cfg.fixed()) or 'nothing'}")
    return 0


def register(subparsers) -> None:
    """Add ``optimize`` and ``schemes`` to the ``coisac`` command line."""
    from optimizer import CHANCE_DRAWS, CHANCE_SEED, PLAN_MODELS
    from optimizer.schemes import SCHEMES

    q = subparsers.add_parser("schemes", help="list the schemes: which blocks each runs, which variables it fixes")
    q.set_defaults(func=cmd_schemes)

    p = subparsers.add_parser("optimize", help="the oracle (global search + AO-SCA) for one scheme, with its gap")
    add_scenario_args(p)
    p.add_argument(
        "--scheme",
        choices=list(SCHEMES),
        default="proposed",
        help="proposed or a benchmark (`coisac schemes` lists them)",
    )
    p.add_argument("--p-max", type=float, default=None, metavar="W", help="sets p_comm_max_w and p_sense_max_w")
    p.add_argument("--max-iter", type=int, default=None, metavar="N", help="AO iteration cap (default 10)")
    p.add_argument(
        "--init",
        metavar="NAMES",
        default=None,
        help="comma-separated initial trajectories: straight, bs-visit (default both; fixed-path schemes: their own)",
    )
    p.add_argument(
        "--init-plan",
        metavar="PLAN.json",
        default=None,
        help="an extra start: a plan file (e.g. a learned policy's); its powers and delta too if feasible",
    )
    p.add_argument(
        "--search",
        choices=["none", "fast", "full"],
        default="fast",
        help="global trajectory search before AO-SCA: none (the paper's algorithm alone), fast (default), full",
    )
    p.add_argument(
        "--plan-model",
        choices=list(PLAN_MODELS),
        default="nominal",
        help="plan on the paper's model (nominal) or on the scenario channel's average model: expected 3GPP "
        "factors, expected MI of a Swerling target (docs/channels.md)",
    )
    p.add_argument(
        "--mi-margin",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="plan for an MI of budget * (1 + FRACTION), to keep the budget under a random channel",
    )
    p.add_argument(
        "--mi-confidence",
        type=float,
        default=None,
        metavar="P",
        help="chance target: raise the planned budget until the MI meets budget * (1 + margin) in a share >= P "
        f"of {CHANCE_DRAWS} draws of the scenario's channel (seed {CHANCE_SEED})",
    )
    p.add_argument("--no-bound", action="store_true", help="do not compute the upper bound and the certified gap")
    p.add_argument("--out", metavar="PLAN.json", help="write the plan here (atomically)")
    p.add_argument("--force", action="store_true", help="allow --out to be a symbolic link (its target is replaced)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_optimize)
