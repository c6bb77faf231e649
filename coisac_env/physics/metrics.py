"""One plan's figures of merit: the evaluator every part of CoISAC calls.

The optimizer's acceptance tests, the environments' rewards and ``coisac evaluate`` all go
through :func:`evaluate`, so a sum rate or an MI has exactly one definition.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from coisac_env.physics.comm import channel_gains, comm_sinr, uav_rates
from coisac_env.physics.constraints import Violation, check_constraints
from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi
from coisac_env.scenario import Scenario

__all__ = ["Evaluation", "evaluate", "flat_beams"]


def flat_beams(sensing_power: np.ndarray, scenario: Scenario) -> np.ndarray:
    """Sensing powers as (..., N, M, B) with b = q * L + l, from (..., N, M, Q, L) or (..., N, M, B)."""
    sp = np.asarray(sensing_power, dtype=float)
    if sp.shape[-2:] == (scenario.codebook.q, scenario.codebook.l) and sp.ndim >= 4:
        return sp.reshape(*sp.shape[:-2], scenario.num_beams)
    return sp


@dataclass(frozen=True)
class Evaluation:
    """Metrics of one plan (MODEL.md's ``coisac evaluate`` fields and a few more).

    Attributes:
        sum_rate: sum_n R[n], bits/s/Hz summed over slots.
        radar_mi: R^rad, bits.
        rate_per_slot: (N,) R[n].
        rate_per_uav: (N, K) (1 - delta[n]) log2(1 + gamma_k[n]).
        comm_sinr: (N, K) gamma^c, linear.
        mi_per_slot: (N,) radar MI collected in each slot, bits.
        violations: broken constraints of (P1).
    """

    sum_rate: float
    radar_mi: float
    rate_per_slot: np.ndarray
    rate_per_uav: np.ndarray
    comm_sinr: np.ndarray
    mi_per_slot: np.ndarray
    violations: list[Violation] = field(default_factory=list)

    @property
    def feasible(self) -> bool:
        return not self.violations

    def to_dict(self) -> dict:
        """JSON-ready metrics (MODEL.md's field names)."""
        return {
            "sum_rate": float(self.sum_rate),
            "radar_mi": float(self.radar_mi),
            "feasible": self.feasible,
            "rate_per_slot": self.rate_per_slot.tolist(),
            "rate_per_uav": self.rate_per_uav.tolist(),
            "sum_rate_per_uav": self.rate_per_uav.sum(axis=0).tolist(),
            "mi_per_slot": self.mi_per_slot.tolist(),
            "violations": [v.to_dict() for v in self.violations],
        }


def evaluate(
    scenario: Scenario,
    traj: np.ndarray,
    delta: np.ndarray,
    comm_power: np.ndarray,
    sensing_power: np.ndarray,
    check: bool = True,
) -> Evaluation:
    """Sum rate, radar MI and feasibility of a plan.

    Args:
        scenario: the system.
        traj: (N, K, 2) metres.
        delta: (N,) sensing fractions.
        comm_power: (N, M, K) W.
        sensing_power: (N, M, Q, L) or (N, M, B) W.
        check: also check every constraint of (P1) (else ``violations`` is empty).

    Returns:
        An :class:`Evaluation`.
    """
    traj = np.asarray(traj, dtype=float)
    delta = np.asarray(delta, dtype=float)
    comm_power = np.asarray(comm_power, dtype=float)
    sp = flat_beams(sensing_power, scenario)
    sinr = comm_sinr(channel_gains(traj, scenario), comm_power, scenario.noise_uav_w)
    per_uav = uav_rates(sinr, delta)
    mi_slots = slot_mi(sensing_sinr(sensing_coefficients(traj, scenario), sp), delta)
    mi = float(mi_slots.sum())
    violations = check_constraints(scenario, traj, delta, comm_power, sp, mi) if check else []
    return Evaluation(
        sum_rate=float(per_uav.sum()),
        radar_mi=mi,
        rate_per_slot=per_uav.sum(axis=-1),
        rate_per_uav=per_uav,
        comm_sinr=sinr,
        mi_per_slot=mi_slots,
        violations=violations,
    )
