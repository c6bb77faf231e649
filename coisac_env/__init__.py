"""CoISAC: cooperative ISAC for low-altitude UAV networks.

The physics (:mod:`coisac_env.physics`), scenarios (:mod:`coisac_env.scenario`) and plan files
(:mod:`coisac_env.plan`) are the single source of truth that the optimizer, the environments
and the evaluator all call.
"""

from coisac_env.errors import InputError

# The submodule is loaded here, before the name ``coisac_env.parallel_env`` is bound to the
# factory function below (a later ``import coisac_env.parallel_env`` finds the module in
# sys.modules and does not rebind it).
from coisac_env.parallel_env import CoISACParallelEnv
from coisac_env.plan import Plan, read_plan, straight_plan, write_plan
from coisac_env.scenario import PRESETS, Scenario, get_scenario, load_scenario
from coisac_env.sim import Randomizer, Simulator


def parallel_env(**kwargs) -> CoISACParallelEnv:
    """The PettingZoo ParallelEnv (:class:`coisac_env.parallel_env.CoISACParallelEnv`)."""
    return CoISACParallelEnv(**kwargs)


def make_vec(n_envs: int, **kwargs):
    """A batched SB3 VecEnv of ``n_envs`` CoISAC-v0 envs (:class:`coisac_env.vec.CoISACVecEnv`)."""
    from coisac_env.vec import CoISACVecEnv

    return CoISACVecEnv(n_envs, **kwargs)


def _register() -> None:
    import gymnasium
    import pettingzoo

    if "CoISAC-v0" not in gymnasium.registry:
        # The horizon is the env's own termination after N steps: no TimeLimit.
        # gym.make_vec(..., vectorization_mode="vector_entry_point"): the batched simulator
        gymnasium.register(id="CoISAC-v0", entry_point="coisac_env.gym_env:CoISACEnv",
                           vector_entry_point="coisac_env.vector:CoISACVectorEnv")  # fmt: skip
    if "CoISAC-v0" not in pettingzoo.parallel_registry:  # pettingzoo.make("parallel", "CoISAC-v0")
        pettingzoo.register("parallel", "CoISAC-v0", entry_point="coisac_env.parallel_env:CoISACParallelEnv")


_register()

__version__ = "0.1.0"

__all__ = [
    "CoISACParallelEnv",
    "InputError",
    "PRESETS",
    "Plan",
    "Randomizer",
    "Scenario",
    "Simulator",
    "get_scenario",
    "load_scenario",
    "make_vec",
    "parallel_env",
    "read_plan",
    "straight_plan",
    "write_plan",
]
