"""Time the vectorized evaluator against the brute-force reference on a paper-size plan.

    python bench/physics.py [--scenario paper-1] [--repeats 300] [--ref-repeats 3]

Prints median and minimum microseconds per ``evaluate()`` (sum rate, radar MI and every
constraint of (P1)) on the scenario's straight plan (paper-1: N = 40, K = M = 3, 112 beams),
the same for the naive loop reference of ``tests/reference_model.py`` and their ratio. The
target is under 5 ms per evaluation; nothing is asserted.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1] / "tests"

TARGET_US = 5000.0


def time_calls(func: Callable[[], object], repeats: int, warmup: int = 1) -> list[float]:
    """Wall-clock seconds of ``repeats`` calls (after ``warmup`` untimed ones)."""
    for _ in range(warmup):
        func()
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        func()
        out.append(time.perf_counter() - start)
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="paper-1", help="preset name or scenario file (default paper-1)")
    parser.add_argument("--repeats", type=int, default=300, help="timed evaluate() calls (default 300)")
    parser.add_argument("--ref-repeats", type=int, default=3, help="timed reference calls (default 3)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.repeats < 1 or args.ref_repeats < 1:
        print("physics.py: error: --repeats and --ref-repeats must be >= 1", file=sys.stderr)
        return 2
    if str(TESTS) not in sys.path:
        sys.path.insert(0, str(TESTS))
    from reference_model import reference_evaluate

    from coisac_env.physics import evaluate
    from coisac_env.plan import straight_plan
    from coisac_env.scenario import load_scenario

    sc = load_scenario(args.scenario)
    plan = straight_plan(sc)
    inputs = (sc, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power)
    ev = evaluate(*inputs)
    ref = reference_evaluate(*inputs)
    rel = max(
        abs(ev.sum_rate - ref["sum_rate"]) / abs(ref["sum_rate"]),
        abs(ev.radar_mi - ref["radar_mi"]) / abs(ref["radar_mi"]),
    )

    fast = time_calls(lambda: evaluate(*inputs), args.repeats, warmup=3)
    slow = time_calls(lambda: reference_evaluate(*inputs), args.ref_repeats)
    fast_med, fast_min = statistics.median(fast) * 1e6, min(fast) * 1e6
    slow_med, slow_min = statistics.median(slow) * 1e6, min(slow) * 1e6

    print(
        f"scenario {args.scenario}: N={sc.num_slots} K={sc.num_uavs} M={sc.num_bs} beams={sc.num_beams} "
        f"array={sc.array.nx}x{sc.array.ny} (straight plan: sum rate {ev.sum_rate:.4f}, radar MI {ev.radar_mi:.4f}, "
        f"feasible {ev.feasible})"
    )
    print(f"evaluate()           median {fast_med:12.1f} us   min {fast_min:12.1f} us   ({args.repeats} calls)")
    print(f"reference (loops)    median {slow_med:12.1f} us   min {slow_min:12.1f} us   ({args.ref_repeats} calls)")
    print(f"speed-up             median {slow_med / fast_med:12.1f} x    min {slow_min / fast_min:12.1f} x")
    verdict = "meets" if fast_med < TARGET_US else "MISSES"
    print(f"target               {TARGET_US:.0f} us per evaluation: {verdict} (median)")
    print(f"agreement            max relative difference of sum rate and MI: {rel:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
