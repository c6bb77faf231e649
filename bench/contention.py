"""The batched env and the optimizer with a busy competing process: default threads vs one thread.

    python bench/contention.py [--n-envs 16,256] [--steps 40000] [--rounds 3] [--optimizer]
        [--competitors 1] [--code DIR] [--quiet-too]

Every figure is measured in a fresh Python process (so that the thread settings take effect
at import), in interleaved rounds (every configuration once per round; the figure is the
median over the rounds), while ``--competitors`` processes (``python -c "while 1: pass"``,
started and stopped by this script, by their process ids) keep cores busy. Configurations:

* ``default``: the code's own thread choice (since issue 12: the per-call policy of
  ``coisac_env._kernel_calls``; before it: two threads from 16 environments);
* ``one thread``: ``NUMBA_NUM_THREADS=1`` (every compiled loop serial; the same variable
  works for the code before issue 12, whose own override did not exist yet).

Figures: ``make_vec(n)`` env-steps/s (wall clock; ``--steps`` env-steps per round, at least 5
vec steps, random actions, optimized power), and with ``--optimizer`` one AO-SCA iteration of
the proposed scheme on paper-1 (R_min = 60 bits, straight start, no search), its wall and CPU
seconds. ``--code DIR`` runs another checkout (e.g. ``git archive 2208570`` unpacked in a
folder) in the child processes: the figures of the code before and after a change from the
same script and the same machine state. ``--quiet-too`` also measures without competitors.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_VEC_CHILD = """
import json, sys, time
import numpy as np
import coisac_env
n, steps = int(sys.argv[1]), int(sys.argv[2])
vec = coisac_env.make_vec(n)
vec.reset()
rng = np.random.default_rng(0)
acts = rng.uniform(-1, 1, size=(max(5, steps // n), n, vec.action_space.shape[0])).astype(np.float32)
for a in acts[:3]:
    vec.step(a)  # compile or load the kernels, warm the buffers
time.sleep(0.3)  # one window of the thread policy's probe with this process idle
w0, c0 = time.perf_counter(), time.process_time()
for a in acts:
    vec.step(a)
wall, cpu = time.perf_counter() - w0, time.process_time() - c0
print(json.dumps({"rate": len(acts) * n / wall, "cpu_per_wall": cpu / wall}))
"""

_OPT_CHILD = """
import json, time
from coisac_env.scenario import get_scenario
from optimizer import solve
sc = get_scenario("paper-1", mi_min_bits=60.0)
w0, c0 = time.perf_counter(), time.process_time()
res = solve(sc, "proposed", search="none", max_iter=1, init=("straight",))
print(json.dumps({"wall": time.perf_counter() - w0, "cpu": time.process_time() - c0,
                  "sum_rate": res.plan.metrics["sum_rate"] if res.plan else None}))
"""

CONFIGS = {"default": {}, "one thread": {"NUMBA_NUM_THREADS": "1"}}


def _child(code: str, args: list[str], env_extra: dict[str, str], code_dir: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_NUM_THREADS", "COISAC_NUM_THREADS")}
    env.update(env_extra)
    env["PYTHONPATH"] = str(code_dir)
    out = subprocess.run(
        [sys.executable, "-c", code, *args], env=env, cwd=code_dir, capture_output=True, text=True, check=False
    )
    if out.returncode != 0:
        raise RuntimeError(f"child failed ({out.returncode}): {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _start_competitors(count: int) -> list[subprocess.Popen]:
    procs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(count)]
    time.sleep(0.5)
    return procs


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()
        p.wait()


def run(
    n_envs: list[int], steps: int, rounds: int, optimizer: bool, competitors: int, code_dir: Path, quiet_too: bool
) -> dict[str, float]:
    """Median figures, keyed ``"<load> | <config> | <figure>"``."""
    samples: dict[str, list[float]] = {}
    loads = ([("quiet", 0)] if quiet_too else []) + [(f"{competitors} busy", competitors)]
    for _ in range(rounds):
        for load, count in loads:
            procs = _start_competitors(count)
            try:
                for cfg, extra in CONFIGS.items():
                    for n in n_envs:
                        r = _child(_VEC_CHILD, [str(n), str(steps)], extra, code_dir)
                        samples.setdefault(f"{load} | {cfg} | make_vec {n} env-steps/s", []).append(r["rate"])
                    if optimizer:
                        r = _child(_OPT_CHILD, [], extra, code_dir)
                        samples.setdefault(f"{load} | {cfg} | one AO iteration wall s", []).append(r["wall"])
                        samples.setdefault(f"{load} | {cfg} | one AO iteration CPU s", []).append(r["cpu"])
            finally:
                _stop(procs)
    return {k: statistics.median(v) for k, v in samples.items()}


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-envs", default="16,256", help="comma-separated batch sizes")
    ap.add_argument(
        "--steps",
        type=int,
        default=40000,
        help="env-steps per measurement (shorter samples read the CPU before its clock ramps up)",
    )
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--optimizer", action="store_true", help="also time one AO-SCA iteration")
    ap.add_argument("--competitors", type=int, default=1, help="busy processes to start")
    ap.add_argument("--code", default=str(ROOT), help="checkout to measure (default: this one)")
    ap.add_argument("--quiet-too", action="store_true", help="also measure without competitors")
    args = ap.parse_args(argv)
    code_dir = Path(args.code).resolve()
    out = run(
        [int(x) for x in args.n_envs.split(",")],
        args.steps,
        args.rounds,
        args.optimizer,
        args.competitors,
        code_dir,
        args.quiet_too,
    )
    print(f"code: {code_dir}  load average before: {os.getloadavg()[0]:.2f}  rounds: {args.rounds} (medians)")
    for key, value in out.items():
        print(f"  {key:60s} {value:12.1f}")
    return out


if __name__ == "__main__":
    main()
