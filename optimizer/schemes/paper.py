"""The proposed scheme and the four benchmarks of the paper's Section IV-B.

========================  ==========  ===========  =============  ===========  ============
scheme                    trajectory  comm power   sensing power  delta        association
========================  ==========  ===========  =============  ===========  ============
``proposed``              optimized   optimized    optimized      per slot     cooperative
``static``                straight    optimized    optimized      per slot     cooperative
``uniform-power``         optimized   P^c/K        P^s/delta[n]   per slot     cooperative
``uniform-time``          optimized   optimized    optimized      one value    cooperative
``best-server``           optimized   optimized    optimized      per slot     strongest BS
========================  ==========  ===========  =============  ===========  ============

Every scheme that optimizes the sensing powers also runs the joint time-division +
sensing-power block (:mod:`optimizer.blocks.sensing_time`, ``AOOptions.sensing_time``): per
slot for ``proposed``, ``static`` and ``best-server``, one common delta for ``uniform-time``.
``uniform-power`` keeps its uniform powers, so its delta block stays the LP alone.
"""

from __future__ import annotations

from optimizer.schemes.base import SchemeConfig, register_scheme

PROPOSED = register_scheme(SchemeConfig("proposed", description="every block optimized (the paper's AO-SCA)"))
STATIC = register_scheme(
    SchemeConfig("static", optimize_trajectory=False, description="straight constant-speed paths, the rest optimized")
)
UNIFORM_POWER = register_scheme(
    SchemeConfig(
        "uniform-power", optimize_comm=False, optimize_sensing=False,
        description="uniform comm and sensing powers; trajectory and delta optimized",
    )
)  # fmt: skip
UNIFORM_TIME = register_scheme(
    SchemeConfig("uniform-time", uniform_delta=True, description="one sensing fraction for every slot")
)
BEST_SERVER = register_scheme(
    SchemeConfig("best-server", best_server=True, description="each UAV served by its strongest BS only")
)
