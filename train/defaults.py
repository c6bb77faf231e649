"""Defaults shared by ``coisac train`` and ``coisac demo`` (no heavy imports: ``coisac compare
--help`` and the like read them without loading numba or torch)."""

from __future__ import annotations

from typing import Any

__all__ = ["TRAIN_ENV_DEFAULTS"]

#: Env options every ``coisac train`` and ``coisac demo`` run gets unless ``--env-opt`` says
#: otherwise: the MI shield (latest-safe, ``coisac_env.sim.Simulator.step``) keeps the budget
#: met while the policy learns.
TRAIN_ENV_DEFAULTS: dict[str, Any] = {"mi_shield": True}
