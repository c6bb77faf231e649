"""A set policy on held-out random scenarios: ``python -m bench.set_heldout runs/set/model.zip``.

The held-out scenarios are :meth:`agents.set_policy.ScenarioSampler.draw_seeded` of seeds
``HELDOUT_SEED0 .. HELDOUT_SEED0 + count - 1`` (:data:`agents.set_policy.HELDOUT_SEED0`;
training only draws seeds below it) around the run's base scenario with the run's K, M and
budget ranges (its ``randomize`` option; the sampler's defaults, which ``bench.set_oracles``
uses, are K, M in {2, 3, 4} and 40-120 bits). Their oracle plans are read from ``--oracles DIR
[DIR ...]`` (``DIR/oracle-<seed>.json``, made once by ``python -m bench.set_oracles
1000000:1000020``; each must be a plan of exactly that scenario); with several folders the
shares are of the strongest plan of a seed over them (``oracle_dir`` says which). The model
is read by the safe loader (:func:`agents.model_file.load_model`: weights only, rebuilt from
the run's config.json, nothing unpickled). For every scenario it plays one deterministic episode of the model and of
the ``greedy`` heuristic (latest-safe MI shield), plans the ``ascent`` heuristic
(:class:`agents.ascent.AscentPolicy`), and prints sum rate, radar MI and budget, violations,
decision time per slot (after one untimed warm-up episode) and the shares of the oracle, of
greedy and of ascent; ``--portfolio``: the model flies the best of its prior's rule portfolio
(:data:`agents.set_policy.PORTFOLIO`, whatever its run recorded; without it, its rule alone;
decision times count every episode played, ``flown_cpu_ms_per_slot`` the flown one's alone);
``--fallback``: each rule is also played with the prior alone and the better kept (the option
``prior_fallback``; without it, off whatever the run recorded); ``--out FILE`` also writes the
rows as JSON (atomically), ``--markdown`` prints a table for docs/learning.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def heldout_rows(model_path: str | Path, count: int, oracles: str | Path | Sequence[str | Path],
                 portfolio: bool = False, fallback: bool = False) -> list[dict]:  # fmt: skip
    """One row per held-out scenario (see the module docstring); ``portfolio``: the model flies
    :data:`agents.set_policy.PORTFOLIO`; ``fallback``: and each rule with the prior alone (the run's
    prior must be ``ascent`` for either).

    Raises:
        InputError: an unreadable model, or an oracle file missing or for another scenario.
    """
    from agents.ascent import AscentPolicy
    from agents.heuristics import GreedyPolicy
    from agents.model_file import read_run_config
    from agents.registry import load_learned
    from agents.rollout import run_episode
    from agents.set_policy import HELDOUT_SEED0, ScenarioSampler, randomize_sampler
    from coisac_env.errors import InputError
    from coisac_env.physics.constraints import budget_met
    from coisac_env.plan import read_plan

    policy = load_learned("set", model_path)
    if policy.__class__.__name__ != "SetPolicy":
        raise InputError(f"{str(model_path)!r}: not a --arch set model")
    from agents.model_file import find_run_config

    cfg = read_run_config(find_run_config(model_path))
    base = cfg["scenario"]
    sampler = randomize_sampler(base, cfg["env_kwargs"].get("randomize")) or ScenarioSampler(base)
    seeds = [HELDOUT_SEED0 + i for i in range(count)]
    folders = [oracles] if isinstance(oracles, (str, Path)) else list(oracles)
    scenarios, refs, sources = [], [], []
    for seed in seeds:
        sc = sampler.draw_seeded(seed)
        best = (-np.inf, "")
        for folder in folders:
            path = Path(folder) / f"oracle-{seed}.json"
            if not path.is_file():
                raise InputError(f"--oracles: no {str(path)!r} (python -m bench.set_oracles {seed})")
            ref = read_plan(path)
            if ref.scenario != sc:
                raise InputError(f"--oracles: {str(path)!r} is a plan for another scenario than held-out seed {seed}")
            best = max(best, (ref.evaluate().sum_rate, str(folder)))
        scenarios.append(sc)
        refs.append(best[0])
        sources.append(best[1])
    env = {"mi_shield": True}
    ascent = policy.env_kwargs.get("prior") == "ascent"
    for flag, on in (("--portfolio", portfolio), ("--fallback", fallback)):
        if on and not ascent:
            raise InputError(f"{flag}: {str(model_path)!r} was not trained with prior=ascent")
    if ascent:  # each either way, whatever the run recorded
        env.update(prior_portfolio=portfolio, prior_fallback=fallback)
    # every set episode first: the heuristic's threaded loops would slow the timed decisions down;
    # one untimed episode before them loads the compiled kernels and warms torch up
    run_episode(policy, scenarios[0], 0, env)
    played, cpu = [], []
    for sc in scenarios:
        played.append(run_episode(policy, sc, 0, env))
        cpu.append((policy.last_cpu_s, policy.last_flown_cpu_s))
    rows = []
    for seed, sc, ref, src, (plan, spent), (c, flown) in zip(seeds, scenarios, refs, sources, played, cpu,
                                                            strict=True):  # fmt: skip
        ev = plan.evaluate()
        greedy = run_episode(GreedyPolicy(), sc, 0, env)[0].evaluate().sum_rate
        ascent = AscentPolicy().plan(sc).evaluate().sum_rate
        rows.append({
            "seed": seed, "K": sc.num_uavs, "M": sc.num_bs, "mi_min_bits": sc.mi_min_bits,
            "sum_rate": ev.sum_rate, "radar_mi": ev.radar_mi,
            "budget_met": budget_met(ev.radar_mi, sc.mi_min_bits),
            "violations": [v.constraint for v in ev.violations], "decision_ms_per_slot": 1e3 * spent / sc.num_slots,
            "decision_cpu_ms_per_slot": 1e3 * c / sc.num_slots, "flown_cpu_ms_per_slot": 1e3 * flown / sc.num_slots,
            "portfolio_flown": _flown(plan, "rule_index"), "residual_flown": _flown(plan, "residual"),
            "oracle": ref, "oracle_dir": src, "oracle_share": ev.sum_rate / ref, "greedy": greedy,
            "greedy_share": ev.sum_rate / greedy, "ascent": ascent,
        })  # fmt: skip
    return rows


def _flown(plan, key: str):
    """Of the flown episode: ``rule_index``, its rule's index in the portfolio (None: no
    portfolio), or ``residual``, whether the network was on (false: the prior alone, ``--fallback``)."""
    arms = plan.extra.get("portfolio")
    if arms is None:
        return None if key == "rule_index" else True
    return arms["rules"][arms["flown"]][key]


def markdown(rows: Sequence[dict]) -> str:
    """The rows as a markdown table (shares of the oracle's sum rate)."""
    lines = ["| seed | K | M | R_min (bits) | set | oracle | set / oracle | greedy / oracle | ascent / oracle | MI "
             "| violations | ms/slot (CPU) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['seed']} | {r['K']} | {r['M']} | {r['mi_min_bits']:.1f} | {r['sum_rate']:.2f} | "
                     f"{r['oracle']:.2f} | {100 * r['oracle_share']:.1f} % | {100 * r['greedy'] / r['oracle']:.1f} % | "
                     f"{100 * r['ascent'] / r['oracle']:.1f} % | "
                     f"{r['radar_mi']:.1f} | {len(r['violations'])} | "
                     f"{r['decision_ms_per_slot']:.2f} ({r['decision_cpu_ms_per_slot']:.2f}) |")  # fmt: skip
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", metavar="MODEL.zip")
    p.add_argument("--count", type=int, default=20)
    p.add_argument(
        "--oracles",
        nargs="+",
        default=["results/set-oracles"],
        metavar="DIR",
        help="folders of oracle-<seed>.json plans; the strongest plan of each seed is the reference",
    )
    p.add_argument(
        "--portfolio",
        action="store_true",
        help="the model flies the best of its prior's rule portfolio (agents.set_policy.PORTFOLIO)",
    )
    p.add_argument(
        "--fallback",
        action="store_true",
        help="each rule is also played with the prior alone, the better episode kept (prior_fallback)",
    )
    p.add_argument("--out", default=None, metavar="FILE.json")
    p.add_argument("--markdown", action="store_true")
    args = p.parse_args(argv)

    import torch

    from coisac_env.errors import InputError
    from coisac_env.plan import write_json_atomic

    torch.set_num_threads(1)
    try:
        rows = heldout_rows(args.model, args.count, args.oracles, args.portfolio, args.fallback)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for r in rows:
        print(f"{r['seed']} K={r['K']} M={r['M']} R={r['mi_min_bits']:.1f}: set {r['sum_rate']:.2f} "
              f"MI {r['radar_mi']:.2f} violations {r['violations']} {r['decision_ms_per_slot']:.2f} ms/slot "
              f"({r['decision_cpu_ms_per_slot']:.2f} CPU) | "
              f"oracle {r['oracle']:.2f} ({r['oracle_share']:.3f}) | greedy {r['greedy']:.2f} "
              f"({r['greedy_share']:.3f}) | ascent {r['ascent'] / r['oracle']:.3f} of the oracle")  # fmt: skip
    shares = np.array([r["oracle_share"] for r in rows])
    heur = {name: np.mean([r[name] / r["oracle"] for r in rows]) for name in ("greedy", "ascent")}
    print(f"share of the oracle: mean {shares.mean():.3f}, min {shares.min():.3f} over {len(rows)} scenarios; "
          f"{sum(r['budget_met'] for r in rows)} budgets met, {sum(len(r['violations']) for r in rows)} violations, "
          f"decision {max(r['decision_ms_per_slot'] for r in rows):.2f} ms/slot at most "
          f"({max(r['decision_cpu_ms_per_slot'] for r in rows):.2f} ms of CPU; the flown episode's decisions "
          f"{max(r['flown_cpu_ms_per_slot'] for r in rows):.2f} ms of CPU); greedy {heur['greedy']:.3f}, "
          f"ascent {heur['ascent']:.3f} of the oracle")  # fmt: skip
    if args.markdown:
        print(markdown(rows))
    if args.out:
        write_json_atomic(args.out, json.loads(json.dumps(rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
