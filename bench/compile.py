# ruff: noqa: E402  (the import-path fix below must run before the imports)
"""Compile time of the numba kernels on a fresh clone: first env step, first batched step, first solve.

    python bench/compile.py [--rounds 1] [--top 12] [--json]

Each round runs two child processes with the same new, empty ``NUMBA_CACHE_DIR`` (so nothing
cached in ``__pycache__`` or elsewhere is used): the first compiles every kernel it meets and
writes the cache, the second loads it. Both run the same groups in order, each a child's CPU
time (user + system, every thread):

* ``import``: importing the env, the vectorized env and the optimizer;
* ``env step``: ``CoISACEnv()`` (optimized power), ``reset(seed=0)`` and one ``step``;
* ``batched step``: ``make_vec(8)``, ``reset()`` and one ``step``;
* ``optimizer``: ``optimizer.solve(paper-1, R_min = 60, "proposed", search="none",
  max_iter=1, init=("straight",))``;
* ``bound``: ``upper_bound`` at ``coisac optimize``'s quick setting.

A group's compile time is its cold CPU time minus its warm CPU time (the work itself is the
same in both), so the figure is the first-use cost a fresh clone pays beyond the cache load.
``--top``: the kernels with the largest compile time (numba's ``numba:compile`` events, each
kernel's own time without the kernels it compiled inside, from the cold child).
Issue 12's target: import + env step + batched step + optimizer <= 15 s CPU (kernels with an
explicit signature compile when their module is imported, so the import group counts).
"""

from __future__ import annotations

import sys
from pathlib import Path

# this folder has files named like the packages (bench/optimizer.py): keep it off the import path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time

#: the groups in the order the child runs them; the first four are issue 12's "compile" figure
#: (the path to a first solve: kernels compiled at import, with an explicit signature, count too)
GROUPS = ("import", "env step", "batched step", "optimizer", "bound")
TARGET_GROUPS = ("import", "env step", "batched step", "optimizer")


def _cpu() -> float:
    t = os.times()
    return t.user + t.system


def _child() -> dict:
    """Run the groups once in this process; return their CPU and wall seconds and the compile events."""
    from numba.core import event

    compiles: list[tuple[str, float, float]] = []  # (kernel, start, end) perf_counter

    class _Listener(event.Listener):
        def __init__(self) -> None:
            self.open: list[tuple[str, float]] = []

        def on_start(self, ev) -> None:
            disp = ev.data["dispatcher"]
            name = f"{disp.py_func.__module__}.{disp.py_func.__qualname__}"
            self.open.append((name, time.perf_counter()))

        def on_end(self, ev) -> None:
            name, t0 = self.open.pop()
            compiles.append((name, t0, time.perf_counter()))

    event.register("numba:compile", _Listener())
    out: dict = {"cpu": {}, "wall": {}}

    def timed(group: str, run) -> None:
        c0, w0 = _cpu(), time.perf_counter()
        run()
        out["cpu"][group], out["wall"][group] = _cpu() - c0, time.perf_counter() - w0

    state: dict = {}

    def imports() -> None:
        import numpy as np

        import coisac_env
        import optimizer
        from coisac_env.gym_env import CoISACEnv
        from coisac_env.scenario import get_scenario

        state.update(np=np, coisac_env=coisac_env, optimizer=optimizer, env_cls=CoISACEnv, get=get_scenario)

    def env_step() -> None:
        env = state["env_cls"](power="optimized")
        env.reset(seed=0)
        env.step(state["np"].zeros(env.action_space.shape, dtype=state["np"].float32))

    def vec_step() -> None:
        vec = state["coisac_env"].make_vec(8, power="optimized")
        vec.reset()
        vec.step(state["np"].zeros((8, *vec.action_space.shape), dtype=state["np"].float32))

    def solve() -> None:
        sc = state["get"]("paper-1", mi_min_bits=60.0)
        state["optimizer"].solve(sc, "proposed", search="none", max_iter=1, init=("straight",))

    def bound() -> None:
        from optimizer.cli import QUICK_BOUND

        state["optimizer"].upper_bound(state["get"]("paper-1", mi_min_bits=60.0), **QUICK_BOUND)

    for group, run in zip(GROUPS, (imports, env_step, vec_step, solve, bound), strict=True):
        timed(group, run)
    # each kernel's own compile time: its span minus the spans of the compiles nested inside it
    own: dict[str, float] = {}
    for name, t0, t1 in compiles:
        inner = sum(b - a for n2, a, b in compiles if a > t0 and b < t1 and _outermost(compiles, a, b, t0, t1))
        own[name] = own.get(name, 0.0) + (t1 - t0) - inner
    out["kernels"] = own
    return out


def _outermost(compiles, a, b, t0, t1) -> bool:
    """True when the span (a, b) inside (t0, t1) is not itself nested in another span inside (t0, t1)."""
    return not any(t0 < c < a and b < d < t1 for _, c, d in compiles)


def _run_child(cache_dir: str) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--child"],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise SystemExit(f"bench/compile.py: the child process failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=1, help="cold/warm pairs (medians are printed)")
    ap.add_argument("--top", type=int, default=12, help="kernels listed by compile time (0: none)")
    ap.add_argument("--json", action="store_true", help="one JSON line instead of the table")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(_child()))
        return 0
    if args.rounds < 1:
        raise SystemExit("bench/compile.py: --rounds must be >= 1")
    rounds = []
    for _ in range(args.rounds):
        with tempfile.TemporaryDirectory(prefix="coisac-numba-") as cache:
            cold = _run_child(cache)
            warm = _run_child(cache)
        rounds.append((cold, warm))
    med = {
        g: {
            "cold": statistics.median(c["cpu"][g] for c, _ in rounds),
            "warm": statistics.median(w["cpu"][g] for _, w in rounds),
            "compile": statistics.median(c["cpu"][g] - w["cpu"][g] for c, w in rounds),
        }
        for g in GROUPS
    }
    total = statistics.median(sum(c["cpu"][g] - w["cpu"][g] for g in TARGET_GROUPS) for c, w in rounds)
    kernels = sorted(rounds[0][0]["kernels"].items(), key=lambda kv: -kv[1])
    if args.json:
        print(json.dumps({"groups": med, "compile_cpu_s": total, "kernels": dict(kernels), "rounds": args.rounds}))
        return 0
    print(f"compile time, CPU seconds (median of {args.rounds} cold/warm pair(s), empty NUMBA_CACHE_DIR)")
    print(f"  {'group':14s} {'cold':>7s} {'warm':>7s} {'compile':>8s}")
    for g in GROUPS:
        r = med[g]
        print(f"  {g:14s} {r['cold']:7.2f} {r['warm']:7.2f} {r['compile']:8.2f}")
    print(f"  compile, {' + '.join(TARGET_GROUPS)}: {total:.2f} s CPU (issue 12 target <= 15 s)")
    if args.top > 0:
        print(f"  kernels by own compile time (wall s, cold child of round 1; {len(kernels)} compiled):")
        for name, t in kernels[: args.top]:
            print(f"    {t:6.2f}  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
