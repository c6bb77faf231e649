"""Steps per second of the CoISAC environments (prints figures; not a test).

    python bench/env.py [--steps 2000] [--n-envs 256] [--vec-steps 40] [--repeat 1] [--breakdown]
    python bench/env.py --shield [--delta-max 1.0]

One CoISAC-v0 env (env.step directly, optimized and uniform power) and the batched VecEnv
(env-steps/s = n_envs * vec steps/s), random actions, auto-reset included. Each figure is
the best of ``--repeat`` runs, in wall-clock time and in this process's CPU time (on a shared
machine the CPU-time figure is the steadier one for one env; it counts every thread, and the
batched figures use numba's threads, so there wall clock is the figure to read).
``--breakdown`` also times the parts of one step in CPU time on one thread (the compiled
kernels are warmed up first): the slot physics and the rates-and-MI tail (both inside the
one-call step, timed alone), the whole ``Simulator.step`` and the env's action mapping,
reward and observation. ``--shield`` only times ``Simulator.step`` of 8 environments with
each MI shield mode (:func:`bench_shield`).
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


def breakdown(n_envs: int, repeat: int = 3) -> dict[str, float]:
    """Microseconds per call of each part of a step for ``n_envs`` environments mid-episode
    (the serial one-call slot: timed with one thread)."""
    from coisac_env import _kernel_calls
    from coisac_env import _step_kernels as kernels
    from coisac_env.gym_env import action_to_controls, step_rewards

    vec = coisac_env.make_vec(n_envs)
    vec.reset()
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, size=(n_envs, vec.action_space.shape[0]))
    for _ in range(10):
        vec.step(acts.astype(np.float32))
    sim, sc = vec.sim, vec.sim.scenario
    delta = np.full(n_envs, 0.3)
    slot = sim.slot.copy()
    gains, coef, comm, sense, sinr_s = sim._fast_slot(delta)
    vel, _ = action_to_controls(acts, sc)
    res = sim.step(vel, delta)

    def whole_step():
        sim.slot[:] = slot
        sim.step(vel, delta)

    k = sc.num_uavs
    tail_out = (np.empty((n_envs, k)), np.empty((n_envs, k)), np.empty(n_envs), np.empty(n_envs))
    parts = {
        "slot physics (compiled, in the step)": lambda: sim._fast_slot(delta),
        "rates and MI (compiled, in the step)": lambda: kernels.slot_tail(
            gains, comm, float(sc.noise_uav_w), sinr_s, delta, *tail_out
        ),
        "Simulator.step (all of it)": whole_step,
        "action mapping": lambda: action_to_controls(acts, sc),
        "reward": lambda: step_rewards(res, sim, vec.rate_scale, vec.separation_penalty, vec.mi_penalty),
        "observation": lambda: vec.layout.build(sim),
    }
    number = max(1, 2000 // n_envs)
    out = {}
    with _kernel_calls.serial():
        for name, run in parts.items():
            run()
            best = min(_timed(lambda run=run: [run() for _ in range(number)])[1] for _ in range(repeat))
            out[name] = best / number * 1e6
    return out


def bench_shield(n_envs: int = 8, episodes: int = 4, delta_max: float = 1.0) -> dict[str, float]:
    """CPU milliseconds per batched ``Simulator.step`` of ``n_envs`` environments with each MI
    shield mode (``off``, ``paced``, ``latest``), random velocities (uniform in +-V_max per axis)
    and deltas (uniform in [0, delta_max]), fresh actions every episode (the latest-safe
    shield's memo is warm from the first, untimed, episode only)."""
    from coisac_env.scenario import get_scenario
    from coisac_env.sim import Simulator

    sc = get_scenario("paper-1")
    out = {}
    for mode in ("off", "paced", "latest"):
        sim = Simulator(sc, n_envs, mi_shield=mode)
        rng = np.random.default_rng(0)
        total = 0.0
        for ep in range(episodes + 1):
            acts = [
                (rng.uniform(-sc.v_max_mps, sc.v_max_mps, (n_envs, sc.num_uavs, 2)), rng.uniform(0, delta_max, n_envs))
                for _ in range(sc.num_slots)
            ]
            sim.reset()
            c0 = time.process_time()
            for vel, delta in acts:
                sim.step(vel, delta)
            if ep > 0:
                total += time.process_time() - c0
        out[mode] = total / (episodes * sc.num_slots) * 1e3
    return out


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="single-env steps")
    parser.add_argument("--n-envs", type=int, default=256)
    parser.add_argument("--vec-steps", type=int, default=40)
    parser.add_argument("--repeat", type=int, default=1, help="report the best of this many runs")
    parser.add_argument("--breakdown", action="store_true", help="also time the parts of a step")
    parser.add_argument("--shield", action="store_true", help="only the MI shield modes' cost (8 envs)")
    parser.add_argument("--delta-max", type=float, default=1.0, help="random deltas in [0, this] (--shield)")
    args = parser.parse_args(argv)
    out = {}
    if args.shield:
        coisac_env.make_vec(2, mi_shield=True).reset()
        for mode, ms in bench_shield(8, max(args.repeat, 4), args.delta_max).items():
            out[f"shield_{mode}_ms"] = ms
            print(f"MI shield {mode:7s}: {ms:6.3f} ms of CPU per batched step of 8 envs")
        return out
    coisac_env.make_vec(2).reset()  # compile (or load) the kernels outside the timings
    CoISACEnv().reset(seed=0)
    for power in ("optimized", "uniform"):
        wall, cpu = bench_single(power, args.steps, args.repeat)
        out[f"single_{power}"], out[f"single_{power}_cpu"] = wall, cpu
        print(f"one env, power={power:9s}: {wall:9.0f} steps/s      (CPU time: {cpu:9.0f})")
    for power in ("optimized", "uniform"):
        wall, cpu = bench_vec(args.n_envs, power, args.vec_steps, args.repeat)
        out[f"vec_{power}"], out[f"vec_{power}_cpu"] = wall, cpu
        print(f"batched VecEnv, {args.n_envs} envs, power={power:9s}: {wall:9.0f} env-steps/s  (CPU time: {cpu:9.0f})")
    if args.breakdown:
        one, many = breakdown(1), breakdown(args.n_envs)
        print(f"\nparts of a step, CPU us per call, one thread: {'1 env':>10s} {f'{args.n_envs} envs':>12s}")
        for name in one:
            print(f"  {name:38s} {one[name]:10.1f} {many[name]:12.1f}")
        out.update({f"part_1_{k}": v for k, v in one.items()})
        out.update({f"part_{args.n_envs}_{k}": v for k, v in many.items()})
    return out


if __name__ == "__main__":
    main()
