"""Steps per second of the CoISAC environments (prints figures; not a test).

    python bench/env.py [--steps 2000] [--n-envs 256]

One CoISAC-v0 env (env.step directly, optimized and uniform power) and the batched VecEnv
(env-steps/s = n_envs * vec steps/s), random actions, auto-reset included.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import coisac_env
from coisac_env.gym_env import CoISACEnv


def bench_single(power: str, steps: int) -> float:
    env = CoISACEnv(power=power)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, size=(steps, env.action_space.shape[0])).astype(np.float32)
    t0 = time.perf_counter()
    for a in acts:
        _, _, term, _, _ = env.step(a)
        if term:
            env.reset()
    return steps / (time.perf_counter() - t0)


def bench_vec(n_envs: int, power: str, steps: int) -> float:
    vec = coisac_env.make_vec(n_envs, power=power)
    vec.reset()
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, size=(steps, n_envs, vec.action_space.shape[0])).astype(np.float32)
    t0 = time.perf_counter()
    for a in acts:
        vec.step(a)
    return steps * n_envs / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="single-env steps")
    parser.add_argument("--n-envs", type=int, default=256)
    parser.add_argument("--vec-steps", type=int, default=40)
    args = parser.parse_args(argv)
    out = {}
    for power in ("optimized", "uniform"):
        out[f"single_{power}"] = bench_single(power, args.steps)
        print(f"one env, power={power:9s}: {out[f'single_{power}']:9.0f} steps/s")
    for power in ("optimized", "uniform"):
        out[f"vec_{power}"] = bench_vec(args.n_envs, power, args.vec_steps)
        print(f"batched VecEnv, {args.n_envs} envs, power={power:9s}: {out[f'vec_{power}']:9.0f} env-steps/s")
    return out


if __name__ == "__main__":
    main()
