"""CoISAC: cooperative ISAC for low-altitude UAV networks.

The physics (:mod:`coisac_env.physics`), scenarios (:mod:`coisac_env.scenario`) and plan files
(:mod:`coisac_env.plan`) are the single source of truth that the optimizer, the environments
and the evaluator all call.
"""

import importlib

from coisac_env.errors import InputError

# The names below load their modules on first use (PEP 562), so that ``import coisac_env``
# (and so ``coisac scenario list``) does not import numba, the physics or the envs.
_LAZY = {
    "CoISACParallelEnv": "coisac_env.parallel_env",
    "Plan": "coisac_env.plan",
    "read_plan": "coisac_env.plan",
    "straight_plan": "coisac_env.plan",
    "write_plan": "coisac_env.plan",
    "PRESETS": "coisac_env.scenario",
    "Scenario": "coisac_env.scenario",
    "get_scenario": "coisac_env.scenario",
    "load_scenario": "coisac_env.scenario",
    "Randomizer": "coisac_env.sim",
    "Simulator": "coisac_env.sim",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'coisac_env' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


def parallel_env(**kwargs):
    """The PettingZoo ParallelEnv (:class:`coisac_env.parallel_env.CoISACParallelEnv`).

    Once the submodule is imported, the name ``coisac_env.parallel_env`` is the module, which
    is callable with the same effect (:mod:`coisac_env.parallel_env`).
    """
    from coisac_env.parallel_env import CoISACParallelEnv

    return CoISACParallelEnv(**kwargs)


def make_vec(n_envs: int, sb3: bool | None = None, **kwargs):
    """``n_envs`` CoISAC-v0 envs in one batched simulator, with SB3's VecEnv contract.

    Args:
        n_envs: the number of environments.
        sb3: True: an SB3 ``VecEnv`` (:class:`coisac_env.vec.CoISACVecEnv`; imports SB3 and
            torch); False: the same env without SB3's base class
            (:class:`coisac_env.batched.CoISACBatchedEnv`; imports neither); None (default):
            the SB3 one when ``stable_baselines3`` is already imported (training code imports
            it first), else the other. Both give the same transitions.
        **kwargs: CoISAC-v0's keyword arguments.
    """
    import sys

    if sb3 is None:
        sb3 = "stable_baselines3" in sys.modules
    if sb3:
        from coisac_env.vec import CoISACVecEnv

        return CoISACVecEnv(n_envs, **kwargs)
    from coisac_env.batched import CoISACBatchedEnv

    return CoISACBatchedEnv(n_envs, **kwargs)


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

from coisac_env._version import __version__  # noqa: E402

__all__ = [
    "__version__",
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
