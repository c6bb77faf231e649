"""PPO-Lagrangian on the MI budget: a constrained-RL alternative to the MI shield.

The mission problem is max E[sum_n R[n]] subject to E[MI] >= R^MI_min. Its Lagrangian,
L(pi, lambda) = E[sum_n R[n]] + lambda (E[MI] - R^MI_min) with lambda >= 0, is maximized over
the policy by PPO on the shaped reward

    r'_n = r_n + lambda * mi_n / R^MI_min,

a dense form of the constraint term (mi_n the slot's radar MI in bits, r_n the env's reward
with ``mi_penalty = 0``; the constant -lambda of every episode does not change the policy
gradient and is left out), and minimized over lambda by projected dual ascent on the episode
MI shortfall

    lambda <- clip(lambda + lr * mean_e (R^MI_min (1 + margin) - MI_e) / R^MI_min, 0, lambda_max)

after every ``update_episodes`` finished episodes (the mean over those episodes; ``margin``
aims slightly above the budget, since the deterministic policy evaluated later is not the
stochastic one trained). Nothing here guarantees the budget: the multiplier only prices it.
Use ``coisac train --algo ppo-lag`` (the saved model is a plain PPO, ``algo: ppo`` in
``config.json``, with the settings under ``lagrangian``), usually without the MI shield.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from coisac_env.errors import InputError
from coisac_env.plan import write_text_atomic

__all__ = ["LagrangianConfig", "LagrangianVecEnv", "LAMBDA_FIELDS"]

#: Columns of ``lagrangian.csv``.
LAMBDA_FIELDS = ("episodes", "lambda", "mean_mi_bits", "mean_gap")


@dataclass(frozen=True)
class LagrangianConfig:
    """Settings of the dual variable (saved in the run's ``config.json`` under ``lagrangian``).

    Attributes:
        lambda_init: the multiplier at the start (reward units per R^MI_min bits).
        lr: dual step size per unit of the normalized mean gap.
        update_episodes: finished episodes per dual update.
        margin: relative target above the budget (0.01: aim for 1.01 R^MI_min).
        lambda_max: upper clip of the multiplier.
    """

    lambda_init: float = 5.0
    lr: float = 10.0
    update_episodes: int = 8
    margin: float = 0.01
    lambda_max: float = 500.0

    def __post_init__(self) -> None:
        for name in ("lambda_init", "lr", "margin", "lambda_max"):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
            if not ok:
                raise InputError(f"lagrangian.{name}: expected a finite number >= 0, got {v!r}")
        u = self.update_episodes
        if isinstance(u, bool) or not isinstance(u, int) or u < 1:
            raise InputError(f"lagrangian.update_episodes: expected an integer >= 1, got {u!r}")
        if self.lambda_init > self.lambda_max:
            raise InputError(f"lagrangian.lambda_init: {self.lambda_init!r} is above lambda_max {self.lambda_max!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LagrangianConfig:
        """From a dict of some of the fields (unknown keys are an error naming them)."""
        if not isinstance(data, dict):
            raise InputError(f"lagrangian: expected an object, got {data!r}")
        known = set(cls.__dataclass_fields__)
        for key in data:
            if key not in known:
                raise InputError(f"lagrangian.{key}: unknown (known: {', '.join(sorted(known))})")
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class LagrangianVecEnv(VecEnvWrapper):
    """An SB3 VecEnv whose rewards carry the Lagrangian MI term, with the dual update.

    Args:
        venv: a VecEnv of CoISAC envs whose infos carry ``mi_slot_bits`` and ``mi_bits``
            (:func:`coisac_env.make_vec`, or CoISAC-v0 envs in a DummyVecEnv), built with
            ``mi_penalty=0`` (the multiplier replaces the fixed penalty).
        mi_min_bits: R^MI_min, bits (> 0).
        config: the dual settings.
        log_path: optional ``lagrangian.csv`` written (atomically) after every dual update.

    Attributes:
        lam: the current multiplier.
        history: one dict per dual update (:data:`LAMBDA_FIELDS`).
    """

    def __init__(self, venv: VecEnv, mi_min_bits: float, config: LagrangianConfig | None = None,
                 log_path: str | Path | None = None) -> None:  # fmt: skip
        super().__init__(venv)
        if not (isinstance(mi_min_bits, (int, float)) and math.isfinite(mi_min_bits) and mi_min_bits > 0):
            raise InputError(f"mi_min_bits: PPO-Lagrangian needs a budget > 0, got {mi_min_bits!r}")
        self.mi_min_bits = float(mi_min_bits)
        self.config = config or LagrangianConfig()
        self.lam = float(self.config.lambda_init)
        self.log_path = None if log_path is None else Path(log_path)
        self.history: list[dict[str, float]] = []
        self._pending: list[float] = []
        self.episodes = 0

    def reset(self) -> np.ndarray:
        return self.venv.reset()

    def step_wait(self):
        obs, reward, done, infos = self.venv.step_wait()
        mi = np.array([info["mi_slot_bits"] for info in infos], dtype=float)
        reward = np.asarray(reward, dtype=np.float32) + np.float32(self.lam) * (mi / self.mi_min_bits).astype(
            np.float32
        )
        for i in np.flatnonzero(done):
            self._pending.append(float(infos[i]["mi_bits"]))
            self.episodes += 1
            if len(self._pending) >= self.config.update_episodes:
                self._dual_update()
        return obs, reward, done, infos

    def _dual_update(self) -> None:
        c = self.config
        mean_mi = float(np.mean(self._pending))
        gap = (self.mi_min_bits * (1.0 + c.margin) - mean_mi) / self.mi_min_bits
        self.lam = float(min(max(self.lam + c.lr * gap, 0.0), c.lambda_max))
        self._pending.clear()
        self.history.append({"episodes": self.episodes, "lambda": self.lam, "mean_mi_bits": mean_mi, "mean_gap": gap})
        if self.log_path is not None:
            buf = io.StringIO()
            writer = csv.DictWriter(buf, fieldnames=list(LAMBDA_FIELDS), lineterminator="\n")
            writer.writeheader()
            writer.writerows(self.history)
            write_text_atomic(self.log_path, buf.getvalue())
