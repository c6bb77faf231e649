"""Stable-Baselines3 VecEnvs over the batched simulator (no SuperSuit: its SB3 path is broken).

* :class:`CoISACVecEnv` (``coisac_env.make_vec(n_envs, ...)`` once ``stable_baselines3`` is
  imported): ``n_envs`` CoISAC-v0 envs stepped by one :class:`~coisac_env.sim.Simulator`.
* :class:`SharedUAVVecEnv`: parameter sharing over the UAV agents of the PettingZoo view.

Each is the class of :mod:`coisac_env.batched` (which documents the envs and the contract they
keep) with SB3's ``VecEnv`` added as a base class, so that SB3 takes it as a VecEnv
(``isinstance``) instead of wrapping it; the code and the transitions are the same. This
module imports SB3 (and so torch); :mod:`coisac_env.batched` does not.
"""

from __future__ import annotations

from stable_baselines3.common.vec_env import VecEnv

from coisac_env.batched import CoISACBatchedEnv, SharedUAVBatchedEnv

__all__ = ["CoISACVecEnv", "SharedUAVVecEnv"]


class CoISACVecEnv(CoISACBatchedEnv, VecEnv):
    __doc__ = (CoISACBatchedEnv.__doc__ or "").replace("without SB3", "an SB3 VecEnv")


class SharedUAVVecEnv(SharedUAVBatchedEnv, VecEnv):
    __doc__ = SharedUAVBatchedEnv.__doc__
