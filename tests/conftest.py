"""Shared fixtures: seeded generators and factories of random small scenarios and plans.

The factories are session-scoped fixtures that return plain functions, so that Hypothesis tests
(which must not use function-scoped fixtures) can call them too. Every random draw goes through
a ``numpy.random.Generator`` handed in by the caller.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from coisac_env.scenario import Scenario


def make_random_scenario(
    rng: np.random.Generator,
    *,
    num_uavs: int | None = None,
    num_bs: int | None = None,
    num_slots: int | None = None,
    alt_spread_m: float = 60.0,
    **overrides: Any,
) -> Scenario:
    """A small random scenario with unequal altitudes, valid by construction.

    UAVs fly in lanes (start and end y ordered by k, 2 D_min + 5 m or more apart, so that
    straight lines keep their separation); V_max leaves at least 20 % headroom on the longest
    straight line. Array sizes 1..5, element spacing 0.25..1.0 wavelengths (grating lobes
    included), Q, L in 1..4 over random zenith and azimuth ranges.

    Args:
        rng: the generator.
        num_uavs, num_bs, num_slots: fix K, M or N (else K in 1..4, M in 1..3, N in 2..6).
        alt_spread_m: altitudes are drawn in [50, 50 + alt_spread_m] m.
        **overrides: scenario fields (MODEL.md JSON names) replacing the drawn ones.
    """
    k = int(num_uavs if num_uavs is not None else rng.integers(1, 5))
    m = int(num_bs if num_bs is not None else rng.integers(1, 4))
    n = int(num_slots if num_slots is not None else rng.integers(2, 7))
    d_min = float(rng.uniform(5.0, 20.0))
    lane0, lane1 = (2 * d_min + 5.0 + rng.uniform(0.0, 30.0, size=2)).tolist()
    y0, y1 = rng.uniform(-100.0, 100.0, size=2).tolist()
    length = float(rng.uniform(100.0, 400.0))
    start = [[float(rng.uniform(-20.0, 20.0)), y0 + i * lane0] for i in range(k)]
    end = [[length + float(rng.uniform(-20.0, 20.0)), y1 + i * lane1] for i in range(k)]
    duration = float(rng.uniform(10.0, 60.0))
    gap = max(np.hypot(e[0] - s[0], e[1] - s[1]) for s, e in zip(start, end, strict=True))
    v_max = gap / (duration / n * (n - 1)) * float(rng.uniform(1.2, 1.6))
    ylo, yhi = min(y0, y1) - 150.0, max(y0, y1) + k * max(lane0, lane1) + 150.0
    bs = np.column_stack([rng.uniform(-50.0, length + 50.0, size=m), rng.uniform(ylo, yhi, size=m)]).tolist()
    wavelength = float(rng.uniform(0.05, 0.2))
    zen_lo = float(rng.uniform(0.0, 40.0))
    az_lo = float(rng.uniform(-180.0, 0.0))
    data = {
        "num_slots": n,
        "duration_s": duration,
        "altitude_m": rng.uniform(50.0, 50.0 + alt_spread_m, size=k).tolist(),
        "bs_positions_m": bs,
        "start_m": start,
        "end_m": end,
        "v_max_mps": v_max,
        "d_min_m": d_min,
        "array": {
            "nx": int(rng.integers(1, 6)),
            "ny": int(rng.integers(1, 6)),
            "wavelength_m": wavelength,
            "spacing_m": wavelength * float(rng.uniform(0.25, 1.0)),
        },
        "codebook": {
            "q": int(rng.integers(1, 5)),
            "l": int(rng.integers(1, 5)),
            "zenith_deg": [zen_lo, float(rng.uniform(zen_lo + 10.0, 90.0))],
            "azimuth_deg": [az_lo, float(rng.uniform(az_lo + 30.0, 180.0))],
        },
        "beta0": float(rng.uniform(0.5, 2.0)),
        "radar_ref_gain": float(10.0 ** rng.uniform(2.0, 4.0)),
        "p_comm_max_w": float(rng.uniform(1.0, 20.0)),
        "p_sense_max_w": float(rng.uniform(1.0, 20.0)),
        "noise_uav_dbm": float(rng.uniform(-40.0, -20.0)),
        "noise_bs_dbm": float(rng.uniform(-40.0, -20.0)),
        "mi_min_bits": float(rng.uniform(0.0, 5.0)),
    }
    data.update(overrides)
    return Scenario.from_dict(data)


def make_random_plan(
    rng: np.random.Generator, scenario: Scenario, *, jitter_m: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A random plan (traj (N,K,2), delta (N,), comm (N,M,K), sensing (N,M,Q,L)) that may break anything.

    Trajectories are straight lines plus noise (start and end points sometimes moved),
    delta is mostly in [0, 1] with the odd slot outside, powers scatter around the budgets.
    """
    sc = scenario
    n, k, m = sc.num_slots, sc.num_uavs, sc.num_bs
    frac = np.linspace(0.0, 1.0, n)[:, None, None]
    traj = sc.start_xy[None] + frac * (sc.end_xy - sc.start_xy)[None]
    jitter = float(rng.uniform(0.0, 15.0)) if jitter_m is None else jitter_m
    noise = rng.normal(0.0, jitter, size=traj.shape)
    if rng.random() < 0.6:
        noise[0] = 0.0
    if rng.random() < 0.6:
        noise[-1] = 0.0
    traj = traj + noise
    delta = rng.uniform(0.0, 1.0, size=n)
    odd = rng.random(n) < 0.15
    delta[odd] = rng.choice([-1.0, 1.0], size=odd.sum()) * rng.uniform(1.01, 1.3, size=odd.sum())
    comm = rng.uniform(0.0, 1.5, size=(n, m, k)) * sc.p_comm_max_w / k
    sense = rng.uniform(0.0, 2.0, size=(n, m, sc.codebook.q, sc.codebook.l)) * sc.p_sense_max_w
    if rng.random() < 0.3:  # some exact zeros (silent beams and links)
        sense[rng.random(sense.shape) < 0.3] = 0.0
        comm[rng.random(comm.shape) < 0.3] = 0.0
    return traj, delta, comm, sense


@pytest.fixture
def rng() -> np.random.Generator:
    """A generator with a fixed seed (each test gets a fresh one)."""
    return np.random.default_rng(20240611)


@pytest.fixture(scope="session")
def random_scenario() -> Callable[..., Scenario]:
    """Factory ``random_scenario(rng, **kw)``; see :func:`make_random_scenario`."""
    return make_random_scenario


@pytest.fixture(scope="session")
def random_plan() -> Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Factory ``random_plan(rng, scenario)``; see :func:`make_random_plan`."""
    return make_random_plan


def pytest_terminal_summary(terminalreporter):
    """The fuzz suite's case counter (tests/fuzz/fuzz_common.py) in the summary, when it ran.

    Here rather than in tests/fuzz/conftest.py: a second module named ``conftest`` on the path
    would shadow this one for ``from conftest import ...``.
    """
    import sys

    fuzz_common = sys.modules.get("fuzz_common")
    if fuzz_common is not None and fuzz_common.CASES:
        by_kind = ", ".join(f"{k} {v}" for k, v in sorted(fuzz_common.CASES.items()))
        total = sum(fuzz_common.CASES.values())
        terminalreporter.write_line(f"fuzz: {total} generated cases ({by_kind})")
        ok = ", ".join(f"{k} {v}" for k, v in sorted(fuzz_common.ACCEPTED.items()))
        terminalreporter.write_line(f"fuzz: accepted as valid (and checked): {ok}")
