"""Oracle plans of seeded random scenarios, cached: ``python -m bench.set_oracles 1000000:1000020``.

Scenario ``s`` is :meth:`agents.set_policy.ScenarioSampler.draw_seeded` of the base scenario
(``--base``, default paper-1) with the sampler's default K, M and budget ranges. For every seed
of the ranges (``A:B`` = A..B-1, or single seeds) it writes ``DIR/s<seed>.json`` (the scenario)
and ``DIR/oracle-<seed>.json`` (:func:`optimizer.solve` with ``search="fast"``, or ``--search``, the plan), one
at a time, skipping seeds whose plan exists (so a killed run resumes). Held-out scenarios use
seeds >= :data:`agents.set_policy.HELDOUT_SEED0`, training pools seeds below it.
``--teacher ascent`` writes ``DIR/ascent-<seed>.json`` instead: the plan of
:class:`agents.ascent.AscentPolicy` (well under a second each), a cloning pool for a set policy
whose prior is the same rule.
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Sequence
from pathlib import Path


def parse_seeds(items: Sequence[str]) -> list[int]:
    """Seeds from ``A:B`` ranges and single integers, in order, without repeats."""
    out: list[int] = []
    for item in items:
        if ":" in item:
            a, b = item.split(":")
            out += range(int(a), int(b))
        else:
            out.append(int(item))
    return list(dict.fromkeys(out))


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("seeds", nargs="+", help="A:B ranges or single seeds")
    p.add_argument("--base", default="paper-1")
    p.add_argument("--out", default="results/set-oracles", metavar="DIR")
    p.add_argument("--search", default="fast", choices=("none", "fast", "full"),
                   help="optimizer.solve's search (fast: the oracle of the held-out shares; none: AO-SCA alone, "
                   "cheaper plans for a cloning pool)")  # fmt: skip
    p.add_argument("--teacher", default="aosca", choices=("aosca", "ascent"),
                   help="aosca: optimizer.solve (oracle-<seed>.json); ascent: the ascent heuristic's plan "
                   "(ascent-<seed>.json)")  # fmt: skip
    args = p.parse_args(argv)

    import optimizer
    from agents.ascent import AscentPolicy
    from agents.set_policy import ScenarioSampler
    from coisac_env.plan import write_json_atomic
    from coisac_env.scenario import get_scenario

    sampler = ScenarioSampler(get_scenario(args.base))
    folder = Path(args.out)
    folder.mkdir(parents=True, exist_ok=True)
    for seed in parse_seeds(args.seeds):
        target = folder / f"{'oracle' if args.teacher == 'aosca' else 'ascent'}-{seed}.json"
        if target.is_file():
            continue
        sc = sampler.draw_seeded(seed)
        write_json_atomic(folder / f"s{seed}.json", sc.to_dict())
        t = time.time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            res = None if args.teacher == "ascent" else optimizer.solve(sc, search=args.search)
            plan = AscentPolicy().plan(sc) if res is None else res.plan  # the heuristic always has a plan
        if plan is None:
            print(f"{seed}: K={sc.num_uavs} M={sc.num_bs}: {res.status}", flush=True)
            continue
        write_json_atomic(target, plan.to_dict())
        print(f"{seed}: K={sc.num_uavs} M={sc.num_bs} R={sc.mi_min_bits:.1f}: {plan.evaluate().sum_rate:.2f} "
              f"in {time.time() - t:.0f} s", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
