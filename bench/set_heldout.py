"""A set policy on held-out random scenarios: ``python bench/set_heldout.py runs/set-rand --count 9``.

Draws ``--count`` scenarios with :class:`agents.set_policy.ScenarioSampler` (seed ``--seed``,
the run's K and M choices; written to ``--scenarios DIR`` as JSON, so that ``coisac optimize
--scenario DIR/s<i>.json --search fast --out DIR/oracle-s<i>.json`` can solve them), plays one
episode of the run's final model and of the ``greedy`` heuristic on each with the latest-safe MI
shield, and prints sum rates, MI, violations, decision time, and the shares of greedy and of the
oracle where ``DIR/oracle-s<i>.json`` exists. The model is read with SB3's loader (it unpickles:
only for runs you made yourself).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", metavar="RUN_DIR")
    p.add_argument("--count", type=int, default=9)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--scenarios", default="results/set-heldout", metavar="DIR")
    args = p.parse_args(argv)

    import torch
    from stable_baselines3 import PPO

    from agents.heuristics import GreedyPolicy
    from agents.rollout import run_episode
    from agents.set_policy import ScenarioSampler, SetPolicy
    from coisac_env.plan import read_plan, write_json_atomic
    from coisac_env.scenario import Scenario

    torch.set_num_threads(1)
    run = Path(args.run)
    cfg = json.loads((run / "config.json").read_text())
    base = Scenario.from_dict(cfg["scenario"])
    rnd = cfg["env_kwargs"].get("randomize") or {"k": [base.num_uavs], "m": [base.num_bs], "mi": [40.0, 120.0]}
    sampler = ScenarioSampler(base, k=tuple(rnd["k"]), m=tuple(rnd["m"]), mi_range=tuple(rnd["mi"]))
    model = PPO.load(str(run / "model.zip"), device="cpu")
    policy = SetPolicy(model.policy.mlp_extractor.net, env_kwargs={"mi_shield": True})
    folder = Path(args.scenarios)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    shares = []
    scenarios = [sampler.draw(rng) for _ in range(args.count)]
    # every set episode first: the heuristic's threaded loops would slow the timed forward passes down
    played = [policy.run_episode(sc) for sc in scenarios]
    for i, (sc, (plan, spent)) in enumerate(zip(scenarios, played, strict=True)):
        write_json_atomic(folder / f"s{i}.json", sc.to_dict())
        ev = plan.evaluate()
        greedy = run_episode(GreedyPolicy(), sc, 0, {"mi_shield": True})[0].evaluate()
        line = (f"s{i} K={sc.num_uavs} M={sc.num_bs} R={sc.mi_min_bits:.1f}: set {ev.sum_rate:.2f} "
                f"MI {ev.radar_mi:.2f} violations {[v.constraint for v in ev.violations]} "
                f"{1e3 * spent / sc.num_slots:.2f} ms/slot | greedy {greedy.sum_rate:.2f} "
                f"({ev.sum_rate / greedy.sum_rate:.3f})")  # fmt: skip
        oracle = folder / f"oracle-s{i}.json"
        if oracle.is_file():
            ref = read_plan(oracle).evaluate().sum_rate
            line += f" | oracle {ref:.2f} ({ev.sum_rate / ref:.3f})"
            shares.append(ev.sum_rate / ref)
        print(line)
    if shares:
        print(f"share of the oracle: mean {np.mean(shares):.3f} over {len(shares)} scenarios")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
