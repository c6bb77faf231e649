"""Held-out random scenarios for ``coisac compare --randomize --seeds 100-119``.

A random scenario is one draw of the env's own randomization
(:class:`coisac_env.sim.Randomizer`, what ``randomize=True`` trains on): every start and end
point moved uniformly within +-``spread_m`` in x and y, redrawn until separated and
reachable; with ``bs=True`` the BSs are moved too. The draw comes from
``numpy.random.default_rng(seed)``; every other field is the base scenario's.
"""

from __future__ import annotations

import numpy as np

from coisac_env.errors import InputError
from coisac_env.scenario import Scenario
from coisac_env.sim import Randomizer

__all__ = ["random_scenario", "parse_seeds"]


def random_scenario(base: Scenario, seed: int, spread_m: float = 50.0, bs: bool = False) -> Scenario:
    """``base`` with starts and ends (and BSs with ``bs``) jittered by the env's :class:`Randomizer`."""
    start, end, bs_xy = Randomizer(jitter_m=spread_m, bs=bs, bs_jitter_m=spread_m).draw(
        base, np.random.default_rng(seed)
    )
    overrides = {"start_m": start.tolist(), "end_m": end.tolist()}
    if bs_xy is not None:
        overrides["bs_positions_m"] = bs_xy.tolist()
    return base.with_overrides(**overrides)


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
