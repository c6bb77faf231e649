"""CoISAC's environments against MPE2 simple_spread and CartPole, in one interleaved run (ratios).

    python bench/peers.py [--steps 3000] [--rounds 5] [--n-envs 256] [--code DIR] [--json]

Needs the ``bench`` extra (``pip install -e .[bench]``: mpe2). Every round steps each
environment ``--steps`` times with random actions drawn beforehand (episodes reset when they
end, the resets included), one after the other in this process, so that all of them see the
same machine; the figure of each is the median over the rounds of steps per second of this
process's CPU time (all of these run on one thread, so on a shared machine CPU time is the
steady measure; wall clock is printed too) and the ratios are taken of those medians.

* ``CoISAC-v0``: :class:`coisac_env.gym_env.CoISACEnv` stepped directly, optimized power
  (the default), and ``CoISAC-v0 uniform``, uniform power;
* ``CoISAC parallel``: the PettingZoo env (:class:`coisac_env.parallel_env.CoISACParallelEnv`),
  one step = every agent's action;
* ``MPE2 simple_spread``: ``mpe2.simple_spread_v4`` (``v3`` on mpe2 1.1) as a PettingZoo
  parallel env, 3 agents, continuous actions, 25 cycles, stepped directly;
* ``CartPole``: gymnasium's ``CartPoleEnv`` stepped directly (no ``gym.make`` wrappers);
* ``make_vec N``: the batched VecEnv, env-steps/s (N per step; wall clock, since it may use
  threads).

``--code DIR`` imports CoISAC from another checkout (e.g. the code before a change), the
anchors stay the same: run it right before or after the current code for before/after
figures from the same machine state.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np


def _simple_spread():
    try:
        from mpe2 import simple_spread_v4 as spread
    except ImportError:
        from mpe2 import simple_spread_v3 as spread
    return spread.parallel_env(N=3, continuous_actions=True, max_cycles=25)


def _parallel_runner(env, steps: int, seed: int) -> Callable[[], None]:
    """Steps a PettingZoo parallel env ``steps`` times (resets included)."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    agents = list(env.possible_agents)
    spaces = {a: env.action_space(a) for a in agents}
    acts = [{a: rng.uniform(spaces[a].low, spaces[a].high).astype(np.float32) for a in agents} for _ in range(steps)]

    def run():
        for act in acts:
            env.step(act)
            if not env.agents:
                env.reset()

    return run


def _gym_runner(env, steps: int, seed: int) -> Callable[[], None]:
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    space = env.action_space
    if hasattr(space, "n"):
        acts = rng.integers(0, space.n, size=steps).tolist()
    else:
        acts = list(rng.uniform(space.low, space.high, size=(steps, *space.shape)).astype(np.float32))

    def run():
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()

    return run


def _vec_runner(n_envs: int, steps: int, seed: int) -> Callable[[], None]:
    import coisac_env

    vec = coisac_env.make_vec(n_envs)
    vec.seed(seed)
    vec.reset()
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-1, 1, size=(max(5, steps // n_envs), n_envs, vec.action_space.shape[0])).astype(np.float32)
    for a in acts[:2]:
        vec.step(a)

    def run():
        for a in acts:
            vec.step(a)

    run.env_steps = len(acts) * n_envs  # type: ignore[attr-defined]
    return run


def build(steps: int, n_envs: int) -> dict[str, Callable[[], None]]:
    """The runners, warmed up (kernels compiled or loaded, first episodes played)."""
    from gymnasium.envs.classic_control import CartPoleEnv

    from coisac_env.gym_env import CoISACEnv
    from coisac_env.parallel_env import CoISACParallelEnv

    runners = {
        "CoISAC-v0": _gym_runner(CoISACEnv(), steps, 0),
        "CoISAC-v0 uniform": _gym_runner(CoISACEnv(power="uniform"), steps, 0),
        "CoISAC parallel": _parallel_runner(CoISACParallelEnv(), steps, 0),
        "MPE2 simple_spread": _parallel_runner(_simple_spread(), steps, 0),
        "CartPole": _gym_runner(CartPoleEnv(), steps, 0),
    }
    if n_envs > 0:
        runners[f"make_vec {n_envs}"] = _vec_runner(n_envs, steps, 0)
    for run in runners.values():
        run()  # warm-up round (compiles or loads the kernels)
    return runners


def measure(runners: dict[str, Callable[[], None]], steps: int, rounds: int) -> dict[str, dict[str, float]]:
    """Median steps/s (CPU and wall) of each runner over interleaved rounds."""
    cpu: dict[str, list[float]] = {k: [] for k in runners}
    wall: dict[str, list[float]] = {k: [] for k in runners}
    for _ in range(rounds):
        for name, run in runners.items():
            n = getattr(run, "env_steps", steps)
            w0, c0 = time.perf_counter(), time.process_time()
            run()
            w, c = time.perf_counter() - w0, time.process_time() - c0
            cpu[name].append(n / max(c, 1e-9))
            wall[name].append(n / max(w, 1e-9))
    return {k: {"cpu": statistics.median(cpu[k]), "wall": statistics.median(wall[k])} for k in runners}


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="steps per env per round")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--n-envs", type=int, default=256, help="batch of the make_vec figure (0: none)")
    ap.add_argument("--code", default=None, help="import CoISAC from this checkout")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = ap.parse_args(argv)
    if args.code:
        sys.path.insert(0, str(Path(args.code).resolve()))
    import coisac_env

    runners = build(args.steps, args.n_envs)
    out = measure(runners, args.steps, args.rounds)
    anchor = out["MPE2 simple_spread"]["cpu"]
    out["ratios"] = {
        "CoISAC-v0 / MPE2": out["CoISAC-v0"]["cpu"] / anchor,
        "CoISAC parallel / MPE2": out["CoISAC parallel"]["cpu"] / anchor,
        "CoISAC-v0 / CartPole": out["CoISAC-v0"]["cpu"] / out["CartPole"]["cpu"],
    }
    if args.json:
        print(json.dumps(out))
        return out
    import os

    print(f"CoISAC from {Path(coisac_env.__file__).resolve().parent.parent}; {args.rounds} interleaved rounds "
          f"of {args.steps} steps, medians; load average {os.getloadavg()[0]:.2f}")  # fmt: skip
    print(f"  {'env':22s} {'steps/s (CPU)':>14s} {'steps/s (wall)':>15s}")
    for name, fig in out.items():
        if name != "ratios":
            print(f"  {name:22s} {fig['cpu']:14.0f} {fig['wall']:15.0f}")
    for name, r in out["ratios"].items():
        print(f"  {name:26s} {r:6.2f}x")
    return out


if __name__ == "__main__":
    main()
