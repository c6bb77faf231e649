"""Steps per second of the CoISAC environments (prints figures; not a test).

    python bench/env.py [--steps 2000] [--n-envs 256] [--vec-steps 40] [--repeat 1]

One CoISAC-v0 env (env.step directly, optimized and uniform power) and the batched VecEnv
(env-steps/s = n_envs * vec steps/s), random actions, auto-reset included. Each figure is
the best of ``--repeat`` runs, in wall-clock time and in this process's CPU time (on a shared
machine the CPU-time figure is the steadier one; it counts BLAS threads too).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import coisac_env
from coisac_env.gym_env import CoISACEnv


def _timed(run) -> tuple[float, float]:
    """(wall, CPU) seconds of run()."""
    w0, c0 = time.perf_counter(), time.process_time()
    run()
    return time.perf_counter() - w0, time.process_time() - c0


def bench_single(power: str, steps: int, repeat: int = 1) -> tuple[float, float]:
    """Best (wall, CPU) steps/s of one CoISAC-v0 env over ``repeat`` runs."""
    env = CoISACEnv(power=power)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, size=(steps, env.action_space.shape[0])).astype(np.float32)

    def run():
        for a in acts:
            _, _, term, _, _ = env.step(a)
            if term:
                env.reset()

    times = [_timed(run) for _ in range(repeat)]
    return steps / min(t[0] for t in times), steps / min(t[1] for t in times)


def bench_vec(n_envs: int, power: str, steps: int, repeat: int = 1) -> tuple[float, float]:
    """Best (wall, CPU) env-steps/s of the batched VecEnv over ``repeat`` runs."""
    vec = coisac_env.make_vec(n_envs, power=power)
    vec.reset()
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, size=(steps, n_envs, vec.action_space.shape[0])).astype(np.float32)

    def run():
        for a in acts:
            vec.step(a)

    times = [_timed(run) for _ in range(repeat)]
    return steps * n_envs / min(t[0] for t in times), steps * n_envs / min(t[1] for t in times)


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="single-env steps")
    parser.add_argument("--n-envs", type=int, default=256)
    parser.add_argument("--vec-steps", type=int, default=40)
    parser.add_argument("--repeat", type=int, default=1, help="report the best of this many runs")
    args = parser.parse_args(argv)
    out = {}
    for power in ("optimized", "uniform"):
        wall, cpu = bench_single(power, args.steps, args.repeat)
        out[f"single_{power}"], out[f"single_{power}_cpu"] = wall, cpu
        print(f"one env, power={power:9s}: {wall:9.0f} steps/s      (CPU time: {cpu:9.0f})")
    for power in ("optimized", "uniform"):
        wall, cpu = bench_vec(args.n_envs, power, args.vec_steps, args.repeat)
        out[f"vec_{power}"], out[f"vec_{power}_cpu"] = wall, cpu
        print(f"batched VecEnv, {args.n_envs} envs, power={power:9s}: {wall:9.0f} env-steps/s  (CPU time: {cpu:9.0f})")
    return out


if __name__ == "__main__":
    main()
