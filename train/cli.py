"""``coisac train`` (registered by :mod:`coisac_env.cli`)."""

from __future__ import annotations

import argparse

__all__ = ["register"]


def cmd_train(args: argparse.Namespace) -> int:
    from train.main import main

    main(args)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from train.main import add_train_args, parser_kwargs

    p = sub.add_parser("train", help="train PPO, IPPO or MAPPO on a scenario (runs/NAME)", **parser_kwargs())
    add_train_args(p)
    p.set_defaults(func=cmd_train)
