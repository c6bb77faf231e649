"""``bs-hover``: a benchmark beyond the paper, one file as every new scheme should be.

Each UAV flies the ``bs-visit`` path (:func:`coisac_env.trajectories.greedy_trajectory`: toward
a distinct nearby BS, hover over it, leave just in time for its end point); the powers and the
time division are optimized on that fixed path. Against ``proposed`` it measures what the
trajectory block and the global search add beyond the obvious "go and hover" path, and against
``static`` what the detour itself is worth.
"""

from __future__ import annotations

from optimizer.schemes.base import SchemeConfig, register_scheme

BS_HOVER = register_scheme(
    SchemeConfig(
        "bs-hover", optimize_trajectory=False, fixed_trajectory="bs-visit",
        description="fixed bs-visit path (fly to a BS, hover, leave in time), the rest optimized",
    )
)  # fmt: skip
