"""Feasibility checks for every constraint of (P1), returned as a list of violations.

Tolerances (MODEL.md): relative 1e-6 on powers, energies, speeds, separations and the MI
budget; 1e-6 m absolute on start and end positions; 1e-6 absolute on delta.

A non-finite value is never feasible (MODEL.md): every check is written as "not within the
bound", so a NaN or infinite position, power, delta or MI is reported under its own
constraint (its ``amount`` is then NaN or infinite, written as ``null`` in JSON). A
non-finite rate, which no constraint of (P1) covers, is reported as :data:`NON_FINITE`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from coisac_env.scenario import Scenario

__all__ = ["CONSTRAINTS", "NON_FINITE", "Violation", "budget_met", "check_constraints", "REL_TOL", "POS_TOL_M"]

REL_TOL = 1e-6
POS_TOL_M = 1e-6

#: The constraint names in (P1)'s order (MODEL.md).
CONSTRAINTS = ("start", "end", "speed", "separation", "comm_power", "sensing_energy", "delta", "radar_mi")
#: Not a constraint of (P1): a slot's rate for one UAV is NaN or infinite (reported after them).
NON_FINITE = "non_finite"


@dataclass(frozen=True)
class Violation:
    """One broken constraint.

    Attributes:
        constraint: one of :data:`CONSTRAINTS`, or :data:`NON_FINITE`.
        slot: slot index n (for ``speed``: the move from n to n+1); None for ``radar_mi``.
        uav: UAV index, or [i, j] for ``separation``; None where not applicable.
        bs: BS index for the power constraints; None elsewhere.
        amount: by how much it is broken, in the constraint's own unit (m, W, W, -, bits);
            NaN or infinite when the offending value is (``to_dict`` writes ``null``), and
            for ``non_finite`` the offending rate itself.
    """

    constraint: str
    slot: int | None
    uav: int | list[int] | None
    bs: int | None
    amount: float

    def to_dict(self) -> dict:
        """JSON-ready: a non-finite ``amount`` becomes ``None`` (strict JSON has no NaN)."""
        out = asdict(self)
        out["amount"] = out["amount"] if math.isfinite(out["amount"]) else None
        return out


def budget_met(mi_bits, mi_min_bits: float):
    """Whether radar MI ``mi_bits`` (a number or an array, bits) meets the budget ``mi_min_bits``
    within the checks' relative ``REL_TOL``: the one budget test of the physics, the optimizer,
    the policies and the evaluators. An infinite or NaN MI does not meet it (bool, or a bool array
    of ``mi_bits``' shape)."""
    mi = np.asarray(mi_bits, dtype=float)
    met = np.isfinite(mi) & (mi >= mi_min_bits * (1 - REL_TOL))
    return bool(met) if met.ndim == 0 else met


def check_constraints(
    scenario: Scenario,
    traj: np.ndarray,
    delta: np.ndarray,
    comm_power: np.ndarray,
    sensing_power: np.ndarray,
    mi_bits: float,
    rate_per_uav: np.ndarray | None = None,
) -> list[Violation]:
    """All violations of (P1) for one plan, in MODEL.md's constraint order.

    Args:
        scenario: the system.
        traj: (N, K, 2) metres.
        delta: (N,).
        comm_power: (N, M, K) W.
        sensing_power: (N, M, B) W.
        mi_bits: the plan's cumulative radar MI (from :func:`coisac_env.physics.sensing.radar_mi`).
        rate_per_uav: optional (N, K) per-UAV rates; a non-finite entry is a ``non_finite``
            violation.

    Returns:
        A list of :class:`Violation` (empty when feasible).
    """
    out: list[Violation] = []
    # Every test below is "not (within bound)": NaN compares false, so it is flagged.
    # start / end
    for name, idx, target in (("start", 0, scenario.start_xy), ("end", -1, scenario.end_xy)):
        err = np.linalg.norm(traj[idx] - target, axis=-1)
        slot = 0 if idx == 0 else scenario.num_slots - 1
        out += [Violation(name, slot, int(k), None, float(err[k])) for k in np.flatnonzero(~(err <= POS_TOL_M))]
    # speed
    step = np.linalg.norm(np.diff(traj, axis=0), axis=-1)  # (N-1, K)
    cap = scenario.max_step_m
    for n, k in zip(*np.nonzero(~(step <= cap * (1 + REL_TOL) + POS_TOL_M)), strict=True):
        out.append(Violation("speed", int(n), int(k), None, float(step[n, k] - cap)))
    # separation (3-D, altitudes included)
    k_count = scenario.num_uavs
    if k_count > 1:
        i, j = np.triu_indices(k_count, 1)
        alt = scenario.altitudes
        dist = np.sqrt(np.sum((traj[:, i] - traj[:, j]) ** 2, axis=-1) + (alt[i] - alt[j]) ** 2)  # (N, P)
        for n, p in zip(*np.nonzero(~(dist >= scenario.d_min_m * (1 - REL_TOL) - POS_TOL_M)), strict=True):
            out.append(
                Violation("separation", int(n), [int(i[p]), int(j[p])], None, float(scenario.d_min_m - dist[n, p]))
            )
    # communication power per BS and slot
    load = comm_power.sum(axis=-1)  # (N, M)
    cap = scenario.p_comm_max_w
    for n, m in zip(*np.nonzero(~(load <= cap * (1 + REL_TOL))), strict=True):
        out.append(Violation("comm_power", int(n), None, int(m), float(load[n, m] - cap)))
    # sensing energy: delta[n] * sum_b eta_mb <= Q L P^s_max (energies in units of tau / (Q L))
    energy = np.clip(delta, 0.0, None)[:, None] * sensing_power.sum(axis=-1)  # (N, M); NaN stays NaN
    cap = scenario.num_beams * scenario.p_sense_max_w
    for n, m in zip(*np.nonzero(~(energy <= cap * (1 + REL_TOL))), strict=True):
        excess_w = (energy[n, m] - cap) / scenario.num_beams  # in W of average sensing power
        out.append(Violation("sensing_energy", int(n), None, int(m), float(excess_w)))
    # delta in [0, 1]
    for n in np.flatnonzero(~((delta >= -REL_TOL) & (delta <= 1 + REL_TOL))):
        amount = -delta[n] if delta[n] < 0 else delta[n] - 1.0
        out.append(Violation("delta", int(n), None, None, float(amount)))
    # radar MI budget (an infinite or NaN MI is no proof the budget is met)
    if not budget_met(mi_bits, scenario.mi_min_bits):
        out.append(Violation("radar_mi", None, None, None, float(scenario.mi_min_bits - mi_bits)))
    # rates that are not numbers
    if rate_per_uav is not None:
        rates = np.asarray(rate_per_uav, dtype=float)
        for n, k in zip(*np.nonzero(~np.isfinite(rates)), strict=True):
            out.append(Violation(NON_FINITE, int(n), int(k), None, float(rates[n, k])))
    return out
