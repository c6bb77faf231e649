"""The oracle's search from one start set with the ascent flight: ``python -m bench.oracle_starts 1000000:1000020``.

An experiment beside the default oracle: :func:`optimizer.solve` (``search="fast"``) with one
global search only (:data:`optimizer.SEARCH_START_SETS` set to ``("own",)`` for the run), offered
:func:`coisac_env.ascent.ascent_trajectory` beside its own starts (bs-visit, straight) by
wrapping ``optimizer.search._run``; AO-SCA's own starts are unchanged. That is the second of the
default oracle's two searches (since 2026-12-24), alone. It writes ``DIR/oracle-<seed>.json``
for the scenarios of :meth:`agents.set_policy.ScenarioSampler.draw_seeded` (as
``bench.set_oracles``), skipping seeds already solved, and prints each sum rate beside the
plain solve's when ``--compare DIR`` holds it. The flight is of
:class:`coisac_env.ascent.AscentRule`'s defaults, or with ``--rule plain`` of
:data:`coisac_env.ascent.PLAIN_RULE`, the settings ``results/set-oracles-ascent`` was made
with, or with ``--rule portfolio`` one flight per rule of the set policy's portfolio
(:func:`agents.set_policy.portfolio_rules` of :data:`agents.set_policy.PORTFOLIO`). On the 20
held-out scenarios of docs/learning.md the default rule's start changed the one-search oracle
by -2.6 % to +10.3 % (15 higher, mean +2.1 %); the plain rule's by -3.1 % to +3.0 %.
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Sequence
from pathlib import Path


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("seeds", nargs="+", help="A:B ranges or single seeds")
    p.add_argument("--base", default="paper-1")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="default by --rule: results/set-oracles-prior (default), results/set-oracles-ascent (plain), "
                        "results/set-oracles-portfolio (portfolio); seeds already there are skipped")  # fmt: skip
    p.add_argument("--compare", default="results/set-oracles", metavar="DIR", help="plain solves to print beside")
    p.add_argument("--rule", default="default", choices=("default", "plain", "portfolio"),
                   help="the extra start's ascent rule: its defaults, PLAIN_RULE (the earlier ones), or one flight "
                        "per rule of the set policy's portfolio (agents.set_policy.PORTFOLIO)")  # fmt: skip
    args = p.parse_args(argv)

    import optimizer
    import optimizer.search as search
    from agents.set_policy import PRIOR_RULE, ScenarioSampler, portfolio_rules
    from bench.set_oracles import parse_seeds
    from coisac_env.ascent import PLAIN_RULE, AscentRule, ascent_trajectory
    from coisac_env.plan import read_plan, write_plan
    from coisac_env.scenario import get_scenario

    plain_run = search._run
    rules = {"plain": (PLAIN_RULE,), "default": (AscentRule(),), "portfolio": portfolio_rules(PRIOR_RULE, True)}
    rules = rules[args.rule]

    def with_ascent(s, starts, seed):
        return plain_run(s, (*starts, *(ascent_trajectory(s.sc, rule) for rule in rules)), seed)

    sampler = ScenarioSampler(get_scenario(args.base))
    # one folder per rule by default: a folder's existing plans are taken as solved, so the rules must not share one
    default_out = {"default": "results/set-oracles-prior", "plain": "results/set-oracles-ascent",
                   "portfolio": "results/set-oracles-portfolio"}  # fmt: skip
    folder = Path(args.out or default_out[args.rule])
    folder.mkdir(parents=True, exist_ok=True)
    search._run = with_ascent
    start_sets, optimizer.SEARCH_START_SETS = optimizer.SEARCH_START_SETS, ("own",)  # one search: the experiment
    try:
        for seed in parse_seeds(args.seeds):
            target = folder / f"oracle-{seed}.json"
            if target.is_file():
                continue
            sc = sampler.draw_seeded(seed)
            t = time.time()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                res = optimizer.solve(sc, search="fast")
            if res.plan is None:
                print(f"{seed}: {res.status}", flush=True)
                continue
            write_plan(target, res.plan)
            new = res.plan.evaluate().sum_rate
            ref = Path(args.compare) / f"oracle-{seed}.json"
            old = read_plan(ref).evaluate().sum_rate if ref.is_file() else None
            beside = f" (plain {old:.2f}, {100 * (new / old - 1):+.2f} %)" if old else ""
            print(f"{seed}: {new:.2f}{beside} in {time.time() - t:.0f} s", flush=True)
    finally:
        search._run = plain_run
        optimizer.SEARCH_START_SETS = start_sets
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
