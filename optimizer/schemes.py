"""The proposed scheme and the four benchmarks of the paper's Section IV-B, as configurations.

Every scheme runs the same alternating loop (:func:`optimizer.ao.run_ao`); a benchmark only
switches blocks off or constrains them:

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

from dataclasses import dataclass

__all__ = ["SchemeConfig", "SCHEMES"]


@dataclass(frozen=True)
class SchemeConfig:
    """Which blocks a scheme optimizes and how.

    Attributes:
        name: the scheme's name (written into the plan).
        optimize_trajectory: run the trajectory block (else: straight line, constant speed).
        optimize_comm: run the comm-power block (else: eta^c = P^c_max / K).
        optimize_sensing: run the sensing-power block (else: uniform eta^s = P^s_max / delta[n]
            over the beams, capped at Q L P^s_max, i.e. delta[n] >= 1/(Q L) worth of energy).
        uniform_delta: one delta for all slots (itself optimized).
        best_server: each UAV served only by its strongest BS in each slot.
    """

    name: str
    optimize_trajectory: bool = True
    optimize_comm: bool = True
    optimize_sensing: bool = True
    uniform_delta: bool = False
    best_server: bool = False


SCHEMES: dict[str, SchemeConfig] = {
    "proposed": SchemeConfig("proposed"),
    "static": SchemeConfig("static", optimize_trajectory=False),
    "uniform-power": SchemeConfig("uniform-power", optimize_comm=False, optimize_sensing=False),
    "uniform-time": SchemeConfig("uniform-time", uniform_delta=True),
    "best-server": SchemeConfig("best-server", best_server=True),
}
