"""CoISAC: cooperative ISAC for low-altitude UAV networks.

The physics (:mod:`coisac_env.physics`), scenarios (:mod:`coisac_env.scenario`) and plan files
(:mod:`coisac_env.plan`) are the single source of truth that the optimizer, the environments
and the evaluator all call.
"""

from coisac_env.errors import InputError
from coisac_env.plan import Plan, read_plan, straight_plan, write_plan
from coisac_env.scenario import PRESETS, Scenario, get_scenario, load_scenario

__version__ = "0.1.0"

__all__ = [
    "InputError",
    "PRESETS",
    "Plan",
    "Scenario",
    "get_scenario",
    "load_scenario",
    "read_plan",
    "straight_plan",
    "write_plan",
]
