"""``coisac benchmark``: the fixed suite x learned policies x seeds (:mod:`eval.benchmark`)."""

from __future__ import annotations

import argparse
import os
import sys

__all__ = ["register"]


def cmd_benchmark(args: argparse.Namespace) -> int:
    from coisac_env.scenario import parse_pairs
    from eval.benchmark import BenchmarkConfig, BenchmarkError, format_table, run_benchmark
    from eval.main import check_out_dir

    check_out_dir(args.out)
    cfg = BenchmarkConfig(
        suite=args.suite, cases=tuple(filter(None, args.cases.split(","))),
        policies=tuple(filter(None, args.policies.split(","))), seeds=args.seeds, timesteps=args.timesteps,
        max_minutes=args.max_minutes, n_envs=args.n_envs, search=args.search,
        env_kwargs={"mi_shield": True, **parse_pairs(args.env_opt, "--env-opt")},
        hyperparameters=parse_pairs(args.hp, "--hp"),
    )  # fmt: skip
    if args.quiet:  # the training runs' bars too (worker processes inherit the environment)
        os.environ["COISAC_NO_PROGRESS"] = "1"
    try:
        summary, _ = run_benchmark(cfg, args.out, backend=args.backend, workers=args.workers, address=args.address,
                                   progress=not args.quiet)  # fmt: skip
    except BenchmarkError as exc:
        for line in exc.messages:
            print(f"coisac: task failed: {line}", file=sys.stderr)
        print(f"coisac: {len(exc.messages)} task(s) failed; the others are in {args.out} (rerun to retry)",
              file=sys.stderr)  # fmt: skip
        return 1
    print(format_table(summary))
    print(f"oracle = optimizer.solve(proposed, search={cfg.search}); of bound: share of the quick upper bound; "
          f"+- : 95 % confidence interval over seeds")  # fmt: skip
    print(f"wrote {args.out}/summary.csv, runs.csv, benchmark.json, benchmark.md, benchmark.png, plans/, runs/")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``benchmark`` to the ``coisac`` command line."""
    p = sub.add_parser("benchmark", help="the fixed suite x learned policies x seeds, with 95 %% confidence intervals")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder (reruns resume from its cache)")
    p.add_argument("--suite", default="paper",
                   help="paper (the issue's suite), quick (paper-1 R60 only), tight (paper-2 R150 only) or "
                   "transfer (20 held-out random missions of K, M in {2, 3, 4}: set policies only)")  # fmt: skip
    p.add_argument("--cases", default="", metavar="A,B", help="keep only these cases of the suite (default: all)")
    p.add_argument(
        "--policies",
        default="ppo,mappo",
        metavar="ALGO,...",
        help="learned algorithms to train (coisac train --algo names, each also as NAME+bc; set: the "
        "transferable set policy over the ascent prior; set+portfolio: the same model, flying the best of its "
        "rule portfolio per mission; set+fallback: and each rule with the prior alone too; the set policies "
        "share one training per seed)",
    )
    p.add_argument("--seeds", type=int, default=5,
                   help="training seeds per case and policy (the set policies share one run per seed)")  # fmt: skip
    p.add_argument("--timesteps", type=int, default=150_000, help="env steps per training run")
    p.add_argument("--max-minutes", type=float, default=0.0, help="wall-time cap per training run (0: none)")
    p.add_argument("--n-envs", type=int, default=8, help="parallel envs per training run")
    p.add_argument("--search", choices=["none", "fast", "full"], default="fast", help="the oracle's search level")
    p.add_argument(
        "--env-opt", action="append", default=[], metavar="KEY=VALUE",
        help="env option of every training run (JSON value; mi_shield true unless set); repeatable",
    )  # fmt: skip
    p.add_argument("--hp", action="append", default=[], metavar="KEY=VALUE", help="PPO hyperparameter; repeatable")
    p.add_argument("--backend", choices=["local", "ray"], default="local", help="where tasks run")
    p.add_argument("--address", default=None, help="Ray cluster address (with --backend ray)")
    p.add_argument("--workers", type=int, default=1, help="parallel tasks (processes or Ray CPUs)")
    p.add_argument("--quiet", action="store_true", help="no progress bars (the benchmark's and its training runs')")
    p.set_defaults(func=cmd_benchmark)
