"""The environment's share of ``coisac train --algo ppo``'s ``learn()`` time (prints figures; not a test).

    python bench/ppo_share.py [--timesteps 20000] [--n-envs 8] [--env-opt KEY=VALUE ...] [--json]

Runs :func:`train.main.main` as ``coisac train --algo ppo`` does (its defaults: the batched
VecEnv of :func:`coisac_env.make_vec` with the latest-safe MI shield, 8 envs, PPO's
hyperparameters of :mod:`agents.ppo`, torch on ``COISAC_TORCH_THREADS`` threads, default 1)
into a temporary run folder, with evaluations only at the end (outside ``learn()``) and no
checkpoints. Timers (wall clock and this process's CPU time) wrap

* ``learn()``: the whole of PPO's ``model.learn``;
* ``env``: every ``step_wait`` and ``reset`` of the training VecEnv (the batched simulator, its
  shields, rewards, observations and auto-resets) while ``learn()`` runs;
* ``env: Simulator.step``: the part of ``env`` spent in :meth:`coisac_env.sim.Simulator.step`,
  and within it ``env: MI shield``, the latest-safe shield's backup evaluations
  (:meth:`~coisac_env.sim.Simulator._latest_safe_need`).

The share is env / learn() of wall clock (the issue's figure) and of CPU time; the rest of
``learn()`` is SB3 and torch (policy forward passes during the rollout, GAE, the 10 epochs of
minibatch updates). ``--code DIR`` imports CoISAC (and train/agents) from another checkout for
a before/after pair on the same machine state.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


class _Timer:
    """Accumulated wall and CPU seconds of the calls it wraps, counted only while ``active``."""

    def __init__(self) -> None:
        self.wall = 0.0
        self.cpu = 0.0
        self.calls = 0
        self.active = True

    def wrap(self, fn):
        def timed(*args, **kwargs):
            if not self.active:
                return fn(*args, **kwargs)
            w0, c0 = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                self.wall += time.perf_counter() - w0
                self.cpu += time.process_time() - c0
                self.calls += 1

        return timed


def measure(timesteps: int, n_envs: int, env_opts: list[str], seed: int = 0) -> dict[str, Any]:
    """Run one short training and return the timers (seconds) and the shares."""
    from stable_baselines3 import PPO

    import train.main
    from coisac_env import sim as sim_module
    from coisac_env import vec as vec_module

    learn, env, sim_step, shield = _Timer(), _Timer(), _Timer(), _Timer()
    for t in (env, sim_step, shield):
        t.active = False
    cls = vec_module.CoISACVecEnv
    patches = [
        (cls, "step_wait", env),
        (cls, "reset", env),
        (sim_module.Simulator, "step", sim_step),
        (sim_module.Simulator, "_latest_safe_need", shield),
        (PPO, "learn", learn),
    ]
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in patches]
    for owner, name, timer in patches:
        setattr(owner, name, timer.wrap(getattr(owner, name)))
    inner = PPO.learn

    def learn_with_env_timers(self, *args, **kwargs):
        for t in (env, sim_step, shield):
            t.active = True
        try:
            return inner(self, *args, **kwargs)
        finally:
            for t in (env, sim_step, shield):
                t.active = False

    PPO.learn = learn_with_env_timers
    try:
        with tempfile.TemporaryDirectory(prefix="ppo_share_") as tmp:
            argv = ["--algo", "ppo", "--timesteps", str(timesteps), "--n-envs", str(n_envs), "--seed", str(seed),
                    "--out", str(Path(tmp) / "run"), "--eval-every", "0", "--checkpoint-every", "0"]  # fmt: skip
            for opt in env_opts:
                argv += ["--env-opt", opt]
            train.main.main(argv)
    finally:
        PPO.learn = inner
        for owner, name, fn in saved:
            setattr(owner, name, fn)
    out: dict[str, Any] = {
        "timesteps": timesteps,
        "n_envs": n_envs,
        "env_opts": env_opts,
        "torch_threads": int(os.environ.get("COISAC_TORCH_THREADS", "1")),
        "load_average": os.getloadavg()[0],
    }
    for name, t in (("learn", learn), ("env", env), ("sim_step", sim_step), ("mi_shield", shield)):
        out[name] = {"wall_s": t.wall, "cpu_s": t.cpu, "calls": t.calls}
    out["env_share_wall"] = env.wall / max(learn.wall, 1e-12)
    out["env_share_cpu"] = env.cpu / max(learn.cpu, 1e-12)
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=20_000, help="env steps (slots) of the training run")
    ap.add_argument("--n-envs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--env-opt", action="append", default=[], metavar="KEY=VALUE", help="as coisac train's")
    ap.add_argument("--code", default=None, help="import CoISAC, train and agents from this checkout")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = ap.parse_args(argv)
    if args.code:
        sys.path.insert(0, str(Path(args.code).resolve()))
    out = measure(args.timesteps, args.n_envs, args.env_opt, args.seed)
    if args.json:
        print(json.dumps(out))
        return out
    import coisac_env

    where = Path(coisac_env.__file__).resolve().parent.parent
    print(f"CoISAC from {where}; ppo, {args.timesteps} steps, {args.n_envs} envs, "
          f"torch threads {out['torch_threads']}, load average {out['load_average']:.2f}")  # fmt: skip
    print(f"  {'part':26s} {'wall s':>8s} {'CPU s':>8s} {'calls':>7s}")
    for name in ("learn", "env", "sim_step", "mi_shield"):
        t = out[name]
        print(f"  {name:26s} {t['wall_s']:8.2f} {t['cpu_s']:8.2f} {t['calls']:7d}")
    print(f"  env share of learn(): {100 * out['env_share_wall']:.1f} % of wall clock, "
          f"{100 * out['env_share_cpu']:.1f} % of CPU time")  # fmt: skip
    return out


if __name__ == "__main__":
    main()
