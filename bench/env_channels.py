"""Cost per step of the environments under each random channel (prints a table; not a test).

    python bench/env_channels.py [--steps 1000] [--n-envs 64] [--vec-steps 40] [--repeat 3]
    python bench/env_channels.py --shield [--episodes 32]

For every channel setting of docs/channels.md ("In the environments") and both
``channel_redraw`` modes: one CoISAC-v0 env (env.step directly, optimized power, random
actions, auto-reset) in microseconds per step, and the batched VecEnv of ``--n-envs`` in
microseconds per env-step, each the best of ``--repeat`` runs in this process's CPU time (the
steadier figure on a shared machine), next to the paper model's. The kernels are warmed up
first.

``--shield`` instead prints how often the latest-safe MI shield misses the budget under the
random target and the 3GPP model (10-slot paper-1, uniform powers, random actions, seeded):
for budgets from 0.85 to 0.999 of the nominal V(q^I, 0), and for budget 0.7 V with the
shield's relative margin ``Simulator.MI_SHIELD_MARGIN`` raised (a pessimistic V).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import coisac_env
from coisac_env.gym_env import CoISACEnv
from coisac_env.scenario import get_scenario

CHANNELS = {
    "paper": None,
    "rician K=10 dB": {"model": "rician"},
    "rician K 0..15 dB": {"model": "rician", "k_factor_db": 0.0, "k_factor_90_db": 15.0},
    "3gpp-uma-av": {"model": "3gpp-uma-av"},
    "swerling 1": {"swerling": 1},
    "swerling 2": {"swerling": 2},
    "csi error 2 m": {"csi_error_m": 2.0},
}


def _cpu(run) -> float:
    c0 = time.process_time()
    run()
    return time.process_time() - c0


def single_us(scenario, redraw: str, steps: int, repeat: int) -> float:
    """Best CPU microseconds per step of one CoISAC-v0 env."""
    env = CoISACEnv(scenario=scenario, channel_redraw=redraw)
    env.reset(seed=0)
    acts = np.random.default_rng(0).uniform(-1, 1, size=(steps, env.action_space.shape[0])).astype(np.float32)

    def run():
        for a in acts:
            if env.step(a)[2]:
                env.reset()

    run()  # warm-up (compiles on first use)
    return 1e6 * min(_cpu(run) for _ in range(repeat)) / steps


def vec_us(scenario, redraw: str, n_envs: int, steps: int, repeat: int) -> float:
    """Best CPU microseconds per env-step of the batched VecEnv."""
    vec = coisac_env.make_vec(n_envs, scenario=scenario, channel_redraw=redraw)
    vec.seed(0)
    vec.reset()
    acts = np.random.default_rng(0).uniform(-1, 1, size=(steps, n_envs, vec.action_space.shape[0]))
    acts = acts.astype(np.float32)

    def run():
        for a in acts:
            vec.step(a)

    run()
    return 1e6 * min(_cpu(run) for _ in range(repeat)) / (steps * n_envs)


def shield_misses(channel: dict, budget_frac: float, margin: float, episodes: int) -> float:
    """Share of ``episodes`` seeded episodes whose MI misses budget_frac * V(q^I, 0)."""
    from coisac_env.sim import Simulator

    base = get_scenario("paper-1", mi_min_bits=30.0).with_overrides(num_slots=10, duration_s=40.0)
    v0 = float(Simulator(base, mi_shield="latest", power="uniform").mi_backup_bits()[0])
    sc = base.with_overrides(channel=channel)
    sim = Simulator(sc, n_envs=episodes, mi_shield="latest", mi_min_bits=budget_frac * v0, power="uniform")
    sim.MI_SHIELD_MARGIN = margin
    sim.reset(rngs=[np.random.default_rng(i) for i in range(episodes)])
    rng = np.random.default_rng(0)
    for _ in range(sc.num_slots):
        sim.step(rng.uniform(-30, 30, (episodes, sc.num_uavs, 2)), rng.uniform(0, 0.2, episodes))
    return float(np.mean(sim.mi_remaining() > 0))


def shield_table(episodes: int) -> None:
    channels = {"paper": {}, "swerling 1": {"swerling": 1}, "swerling 2": {"swerling": 2},
                "3gpp-uma-av": {"model": "3gpp-uma-av"}}  # fmt: skip
    fracs, margins = (0.85, 0.94, 0.999), (0.1, 0.2, 0.3)
    head = [f"budget {f} V" for f in fracs] + [f"0.7 V, margin {m}" for m in margins]
    print(f"share of {episodes} episodes missing the budget\n{'channel':<12s} " + " ".join(f"{h:>17s}" for h in head))
    for name, channel in channels.items():
        from coisac_env.sim import Simulator

        cells = [shield_misses(channel, f, Simulator.MI_SHIELD_MARGIN, episodes) for f in fracs]
        cells += [shield_misses(channel, 0.7, m, episodes) for m in margins]
        print(f"{name:<12s} " + " ".join(f"{c:17.2f}" for c in cells), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000, help="single-env steps per run (default: 1000)")
    parser.add_argument("--n-envs", type=int, default=64, help="VecEnv size (default: 64)")
    parser.add_argument("--vec-steps", type=int, default=40, help="VecEnv steps per run (default: 40)")
    parser.add_argument("--repeat", type=int, default=3, help="best of this many runs (default: 3)")
    parser.add_argument("--shield", action="store_true", help="the MI shield's misses instead of the cost")
    parser.add_argument("--episodes", type=int, default=32, help="episodes per --shield cell (default: 32)")
    args = parser.parse_args()
    if args.shield:
        shield_table(args.episodes)
        return
    base = get_scenario("paper-1")
    print(f"{'channel':<20s} {'redraw':<8s} {'1 env us/step':>14s} {f'vec {args.n_envs} us/env-step':>20s}")
    for name, channel in CHANNELS.items():
        sc = base if channel is None else base.with_overrides(channel=channel)
        for redraw in ("slot",) if channel is None else ("slot", "episode"):
            one = single_us(sc, redraw, args.steps, args.repeat)
            many = vec_us(sc, redraw, args.n_envs, args.vec_steps, args.repeat)
            print(f"{name:<20s} {redraw:<8s} {one:14.1f} {many:20.1f}", flush=True)


if __name__ == "__main__":
    main()
