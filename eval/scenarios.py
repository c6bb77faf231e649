"""Held-out random scenarios for ``coisac compare --randomize --seeds 100-119``.

A random scenario moves the base scenario's BSs and the UAVs' start and end points by up to
``spread_m`` in x and y (one ``numpy`` generator seeded by the scenario's seed), redrawing
until the result is valid (separations at start and end, end points reachable). Every other
field is the base scenario's.
"""

from __future__ import annotations

import numpy as np

from coisac_env.errors import InputError
from coisac_env.scenario import Scenario

__all__ = ["random_scenario", "parse_seeds"]


def random_scenario(base: Scenario, seed: int, spread_m: float = 50.0, tries: int = 100) -> Scenario:
    """``base`` with BSs, starts and ends jittered uniformly in [-spread_m, spread_m]^2."""
    rng = np.random.default_rng(seed)
    for _ in range(tries):

        def jitter(points: np.ndarray) -> list[list[float]]:
            return (points + rng.uniform(-spread_m, spread_m, size=points.shape)).tolist()

        try:
            return base.with_overrides(
                bs_positions_m=jitter(base.bs_xy), start_m=jitter(base.start_xy), end_m=jitter(base.end_xy)
            )
        except InputError:
            continue
    raise InputError(f"random scenario {seed}: no valid draw in {tries} tries (spread {spread_m} m)")


def parse_seeds(text: str) -> list[int]:
    """``100-119`` or ``1,5,9`` or a mix (``1,3,10-12``) -> the seeds, in order."""
    seeds: list[int] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        lo, sep, hi = part.partition("-")
        try:
            if sep:
                a, b = int(lo), int(hi)
                if b < a:
                    raise ValueError
                seeds.extend(range(a, b + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise InputError(f"--seeds: expected A-B or a comma list of integers, got {text!r}") from None
    if not seeds:
        raise InputError("--seeds: empty")
    return seeds
