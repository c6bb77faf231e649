"""One plan's figures of merit: the evaluator every part of CoISAC calls.

The optimizer's acceptance tests, the environments' rewards and ``coisac evaluate`` all go
through :func:`evaluate`, so a sum rate or an MI has exactly one definition.
"""

from __future__ import annotations

import math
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
        violations: broken constraints of (P1), and ``non_finite`` for NaN or infinite rates.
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
        """No violation, and finite sum rate and MI (a NaN is never feasible, even unchecked)."""
        return not self.violations and math.isfinite(self.sum_rate) and math.isfinite(self.radar_mi)

    def to_dict(self) -> dict:
        """Strict-JSON-ready metrics (MODEL.md's field names); a non-finite number becomes ``None``.

        A non-finite value is always accompanied by a violation (:func:`evaluate` checks), so
        ``feasible`` is then False.
        """
        return {
            "sum_rate": _finite_or_none(self.sum_rate),
            "radar_mi": _finite_or_none(self.radar_mi),
            "feasible": self.feasible,
            "rate_per_slot": _json_list(self.rate_per_slot),
            "rate_per_uav": _json_list(self.rate_per_uav),
            "sum_rate_per_uav": _json_list(self.rate_per_uav.sum(axis=0)),
            "mi_per_slot": _json_list(self.mi_per_slot),
            "violations": [v.to_dict() for v in self.violations],
        }


def _finite_or_none(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _json_list(arr: np.ndarray) -> list:
    """``arr.tolist()`` with NaN and infinities as ``None``."""
    arr = np.asarray(arr, dtype=float)
    if np.all(np.isfinite(arr)):
        return arr.tolist()
    return np.where(np.isfinite(arr), arr, None).tolist()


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
    # Extreme (but finite) inputs may overflow: the result is then non-finite and reported as
    # a violation, so numpy's warnings would only repeat it on stderr.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        sinr = comm_sinr(channel_gains(traj, scenario), comm_power, scenario.noise_uav_w)
        per_uav = uav_rates(sinr, delta)
        mi_slots = slot_mi(sensing_sinr(sensing_coefficients(traj, scenario), sp), delta)
        mi = float(mi_slots.sum())
        violations = check_constraints(scenario, traj, delta, comm_power, sp, mi, per_uav) if check else []
        return Evaluation(
            sum_rate=float(per_uav.sum()),
            radar_mi=mi,
            rate_per_slot=per_uav.sum(axis=-1),
            rate_per_uav=per_uav,
            comm_sinr=sinr,
            mi_per_slot=mi_slots,
            violations=violations,
        )
