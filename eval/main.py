"""``coisac compare`` and ``coisac demo``: importable ``main(args)`` functions.

``compare`` runs each policy of ``--policies`` on the scenario (or on held-out random
scenarios with ``--randomize --seeds A-B``), scores every episode plan with
:meth:`Plan.evaluate`, prints the table and writes ``summary.csv``, ``episodes.csv``,
``results.json``, the plans and the figures to ``--out`` (see :mod:`eval.compare`).

``demo`` is the main job in one command: solve AO-SCA (cached), train PPO for a few minutes
with the AO-SCA plan as the learning curve's reference, and compare PPO, AO-SCA and the
heuristics on the scenario.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from coisac_env.errors import InputError
from coisac_env.scenario import parse_pairs
from train.defaults import TRAIN_ENV_DEFAULTS

__all__ = ["add_compare_args", "add_demo_args", "compare_main", "demo_main"]


def _add_common(p: argparse.ArgumentParser) -> None:
    from coisac_env.cli import add_scenario_args

    add_scenario_args(p)
    p.add_argument("--aosca-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="option of optimizer.solve for the AO-SCA policies (JSON value); repeatable")  # fmt: skip
    p.add_argument("--cache", default=None, metavar="DIR", help="AO-SCA plan cache (default results/cache/aosca)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--no-bound", action="store_true", help="skip the upper bound (the /bound column)")


def add_compare_args(p: argparse.ArgumentParser) -> None:
    _add_common(p)
    p.add_argument("--policies", required=True, metavar="SPEC,SPEC,...",
                   help="e.g. ppo=runs/a/model.zip,mappo=runs/b/model.zip,aosca,static,greedy")  # fmt: skip
    p.add_argument("--episodes", type=int, default=10, help="episodes per policy and scenario")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder")
    p.add_argument("--randomize", action="store_true", help="compare on random scenarios around --scenario")
    p.add_argument("--seeds", default="100-119", help="the random scenarios' seeds (with --randomize)")
    p.add_argument("--spread", type=float, default=50.0, metavar="M", help="jitter of starts and ends (metres)")
    p.add_argument("--randomize-bs", action="store_true", help="with --randomize, move the BSs too")
    p.add_argument("--trust-model", action="store_true",
                   help="DANGEROUS: load NAME=MODEL.zip with SB3's unpickling loader, which runs any code in "
                        "the file (only files you made; default: weights only, rebuilt from config.json)")  # fmt: skip


def compare_main(args: argparse.Namespace | Sequence[str]) -> tuple[list[dict], list[dict]]:
    """Run the comparison; prints the table and returns (summary rows, episode rows)."""
    from agents.registry import parse_policies
    from agents.rollout import run_episode
    from coisac_env.cli import scenario_from_args
    from eval.compare import format_table, run_comparison
    from eval.scenarios import parse_seeds, random_scenario

    if not isinstance(args, argparse.Namespace):
        p = argparse.ArgumentParser(prog="coisac compare")
        add_compare_args(p)
        args = p.parse_args(args)
    if args.episodes < 1:
        raise InputError(f"--episodes: must be >= 1, got {args.episodes}")
    check_out_dir(args.out)
    import torch

    torch.set_num_threads(1)  # decision times of one core, as in training; the machine is shared
    base = scenario_from_args(args)
    if args.randomize:
        seeds = parse_seeds(args.seeds)
        scenarios = {f"seed-{s}": random_scenario(base, s, spread_m=args.spread, bs=args.randomize_bs)
                     for s in seeds}  # fmt: skip
    else:
        scenarios = {scenario_label(args.scenario): base}
    policies = parse_policies(args.policies, parse_pairs(args.aosca_opt, "--aosca-opt"), args.cache,
                              trust_model=getattr(args, "trust_model", False))  # fmt: skip
    for policy in policies.values():  # a model for other K, M fails here, before any episode
        if hasattr(policy, "check_scenario"):
            for sc in scenarios.values():
                policy.check_scenario(sc)
    reference = "aosca" if "aosca" in policies else None
    from agents.aosca import AOSCAPolicy, optimizer_fingerprint

    fingerprint = optimizer_fingerprint() if any(isinstance(p, AOSCAPolicy) for p in policies.values()) else None
    config = {
        "optimizer_fingerprint": fingerprint,
        "scenario": args.scenario, "mi_min_bits": base.mi_min_bits, "policies": args.policies,
        "episodes": args.episodes, "randomize": bool(args.randomize),
        "seeds": args.seeds if args.randomize else None, "aosca_options": parse_pairs(args.aosca_opt, "--aosca-opt"),
        "base_scenario": base.to_dict(),
    }  # fmt: skip
    aosca_search = None
    if reference is not None:
        aosca_search = parse_pairs(args.aosca_opt, "--aosca-opt").get("search", "fast")
        config["aosca_search"] = aosca_search
    start = time.time()
    summary, rows = run_comparison(
        scenarios, policies, args.episodes, args.out, run_episode, reference=reference, config=config,
        figures=not args.no_figures, bound=None if getattr(args, "no_bound", False) else quick_bound,
        progress=_progress,
    )  # fmt: skip
    label = f"{len(scenarios)} random scenarios (seeds {args.seeds})" if args.randomize else args.scenario
    print(f"comparison on {label}, R_min = {base.mi_min_bits:g} bits, {args.episodes} episode(s) per policy "
          f"({time.time() - start:.0f} s)")  # fmt: skip
    print(format_table(summary, reference=reference))
    if aosca_search is not None:
        print(f"reference: aosca = optimizer.solve(scheme=proposed, search={aosca_search}); /bound: share of "
              "optimizer.upper_bound (no feasible plan exceeds 100 %)")  # fmt: skip
    print(
        f"wrote {args.out}/summary.csv, episodes.csv, results.json, plans/"
        + ("" if args.no_figures else ", compare_*.png")
    )
    return summary, rows


def _progress(message: str) -> None:
    """Progress of a comparison, on stderr (the table goes to stdout)."""
    print(f"  {message}", file=sys.stderr, flush=True)


def quick_bound(scenario) -> float | None:
    """The scenario's upper bound on the sum rate (the quick setting of ``coisac optimize``)."""
    from optimizer import upper_bound
    from optimizer.cli import QUICK_BOUND

    try:
        return float(upper_bound(scenario, **QUICK_BOUND).value)
    except InputError:  # a model the bound does not cover
        return None


def check_out_dir(out: str | Path, flag: str = "--out") -> Path:
    """``out`` as a folder to write into: refused (InputError) when it exists and is not a folder."""
    path = Path(out)
    if "\0" in str(out):
        raise InputError(f"{flag}: {str(out)!r} holds a NUL byte")
    if path.exists() and not path.is_dir():
        raise InputError(f"{flag}: {str(out)!r} exists and is not a folder")
    return path


def scenario_label(scenario: str) -> str:
    """The results' name for ``--scenario``: its file stem, characters other than letters, digits,
    ``_ - + .`` replaced by ``_`` (it names files, see :func:`agents.registry.check_label`)."""
    label = re.sub(r"[^A-Za-z0-9_+.\-]", "_", Path(scenario).stem)[:64].replace("..", "__")
    return "_" + label[1:] if label.startswith(".") else (label or "scenario")


def add_demo_args(p: argparse.ArgumentParser) -> None:
    _add_common(p)
    p.set_defaults(mi_min=60.0)
    p.add_argument("--timesteps", type=int, default=150_000, help="PPO training steps (about two minutes)")
    p.add_argument("--seed", type=int, default=0, help="seeds PPO, its envs and the evaluations")
    p.add_argument("--n-envs", type=int, default=8, help="parallel envs of the PPO run")
    p.add_argument("--out", default="results/demo", metavar="DIR", help="results folder")
    p.add_argument("--run", default="runs/demo", metavar="DIR", help="the PPO run folder")
    p.add_argument("--episodes", type=int, default=1, help="evaluation episodes per policy")


#: Env options of the demo's PPO: those of every ``coisac train`` run (the MI shield on).
DEMO_ENV_OPTIONS: dict[str, Any] = dict(TRAIN_ENV_DEFAULTS)
#: AO-SCA options of the demo: a modest iteration cap keeps the solve to about a minute.
DEMO_AOSCA_OPTIONS: dict[str, Any] = {"max_iter": 10}


def demo_main(args: argparse.Namespace | Sequence[str] | None = None) -> tuple[list[dict], list[dict]]:
    """AO-SCA solve, a short PPO run, then the comparison table and figure."""
    from agents.aosca import DEFAULT_CACHE, AOSCAPolicy
    from coisac_env.cli import scenario_from_args
    from coisac_env.plan import write_plan
    from train.main import TrainConfig, train

    if not isinstance(args, argparse.Namespace):
        p = argparse.ArgumentParser(prog="coisac demo")
        add_demo_args(p)
        args = p.parse_args(args or [])
    sc = scenario_from_args(args)
    options = {**DEMO_AOSCA_OPTIONS, **parse_pairs(args.aosca_opt, "--aosca-opt")}
    out = Path(args.out)
    print(f"[1/3] AO-SCA on {args.scenario} (R_min = {sc.mi_min_bits:g} bits, options {options}) ...", flush=True)
    oracle = AOSCAPolicy(options=options, cache_dir=DEFAULT_CACHE if args.cache is None else args.cache)
    plan = oracle.plan(sc)
    ev = plan.evaluate()
    ref_path = write_plan(out / "aosca.json", plan)
    print(f"      sum rate {ev.sum_rate:.2f}, radar MI {ev.radar_mi:.2f}, feasible {ev.feasible}, "
          f"solve {oracle.last_solve_time_s:.1f} s (status {oracle.last_status or 'cached'})")  # fmt: skip
    print(f"[2/3] PPO, {args.timesteps} steps -> {args.run} ...", flush=True)
    from agents.ppo import hyperparameters

    cfg = TrainConfig(
        scenario=sc.to_dict(), scenario_name=args.scenario, algo="ppo", timesteps=args.timesteps, seed=args.seed,
        out=args.run, n_envs=args.n_envs, eval_every=max(args.timesteps // 10, 1), eval_episodes=1,
        checkpoint_every=0, hyperparameters=hyperparameters(), env_kwargs=dict(DEMO_ENV_OPTIONS),
        reference_plan=str(ref_path),
    )  # fmt: skip
    result = train(cfg)
    print(
        f"      {result['timesteps']} steps in {result['wall_s']:.0f} s; learning curve {args.run}/learning_curve.png"
    )
    print("[3/3] comparison", flush=True)
    cache = args.cache
    ns = argparse.Namespace(
        scenario=args.scenario, set=args.set, mi_min=args.mi_min, aosca_opt=[f"{k}={json.dumps(v)}" for k, v in
        options.items()], cache=cache, no_figures=args.no_figures, no_bound=args.no_bound,
        policies=f"ppo={args.run}/model.zip,aosca,ascent,greedy,straight", episodes=args.episodes, out=str(out),
        randomize=False, seeds="", spread=50.0, randomize_bs=False,
    )  # fmt: skip
    return compare_main(ns)
