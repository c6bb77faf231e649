"""The oracle with the ascent flight as one more search start: ``python -m bench.oracle_starts 1000000:1000020``.

An experiment, not the default oracle: :func:`optimizer.solve` (``search="fast"``) with the
global search (:mod:`optimizer.search`) offered :func:`agents.ascent.ascent_trajectory` beside
its own starts (bs-visit, straight), by wrapping ``optimizer.search._run`` for the run; AO-SCA's
own starts are unchanged. It writes ``DIR/oracle-<seed>.json`` for the scenarios of
:meth:`agents.set_policy.ScenarioSampler.draw_seeded` (as ``bench.set_oracles``), skipping
seeds already solved, and prints each sum rate beside the plain solve's when ``--compare DIR``
holds it. On the 20 held-out scenarios of docs/learning.md it changed the oracle by -1.7 % to
+4.5 % (14 higher, mean +1.0 %): the search keeps the best start as its incumbent, and another
start can lead it into a worse basin, so the held-out shares take the strongest plan of the
folders. The flight is of :class:`agents.ascent.AscentRule`'s defaults (the set policy's prior,
:data:`agents.set_policy.PRIOR_RULE`), or with ``--rule plain`` of :data:`agents.ascent.PLAIN_RULE`,
the settings ``results/set-oracles-ascent`` was made with.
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
    p.add_argument("--out", default="results/set-oracles-ascent", metavar="DIR")
    p.add_argument("--compare", default="results/set-oracles", metavar="DIR", help="plain solves to print beside")
    p.add_argument("--rule", default="default", choices=("default", "plain"),
                   help="the extra start's ascent rule: its defaults, or PLAIN_RULE (the earlier ones)")  # fmt: skip
    args = p.parse_args(argv)

    import optimizer
    import optimizer.search as search
    from agents.set_policy import ScenarioSampler
    from bench.set_oracles import parse_seeds
    from coisac_env.ascent import PLAIN_RULE, AscentRule, ascent_trajectory
    from coisac_env.plan import read_plan, write_plan
    from coisac_env.scenario import get_scenario

    plain_run = search._run
    rule = PLAIN_RULE if args.rule == "plain" else AscentRule()

    def with_ascent(s, starts, seed):
        return plain_run(s, (*starts, ascent_trajectory(s.sc, rule)), seed)

    sampler = ScenarioSampler(get_scenario(args.base))
    folder = Path(args.out)
    folder.mkdir(parents=True, exist_ok=True)
    search._run = with_ascent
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
