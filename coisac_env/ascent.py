"""One-step rate ascent: a motion rule that looks at the rate of the next slot before it moves.

:class:`~agents.heuristics.GreedyPolicy` flies straight at "its" BS and hovers above it. On
the paper's scenarios that loses 12-18 % of the oracle, mostly in transit: the straight lines
pass where a UAV sits in another UAV's beams, and the rate per UAV drops from 13-15 to 7-10
bits/s/Hz (oracle plans detour around those places, docs/search.md). The ascent rule keeps
greedy's targets (a distinct BS per UAV, :func:`coisac_env.trajectories._assign_bs`; for a UAV
without one, where K > M, its end point or, with ``spare="nearest"``, the BS nearest its straight
path, shared) and a full step toward them as the first guess (the step to the
end point where that would leave the end out of reach), then, ``passes`` times over, moves
each UAV to the candidate of highest

    r(q[n+1]) - attraction * max(0, ||q_k[n+1] - target_k|| / (V_max tau) - slack)

with r the next slot's sum_k log2(1 + gamma_k) (the physics' SINR at comm powers from the
allocator's ascent, warm-started at the first guess's allocation) and the other UAVs at their
current choices, UAV after UAV. (A first sweep of all UAVs at once against the first guesses,
one batched evaluation, was 7 % faster and 0.3 points of the oracle worse on the 50
training-side scenarios of :data:`agents.set_policy.PACE`.)

Candidates: ``directions`` headings x ``scales`` of a full step, hovering, the first guess and
the straight step to the end point; only those that keep the end point reachable in the moves
left and keep D_min from the others' choices, now and along every UAV's straight-to-end backup
over the next ``lookahead`` moves (the invariant of the env's separation shield; 8 and 40 moves
gave the same plans on those 50 scenarios); if none does, the UAV takes the one that comes
least close.

The sweeps run as one compiled call (:mod:`coisac_env._ascent_kernels`) over the physics' own
kernels; the channel is the paper's nominal one (no planning-channel scope). The rule needs
only the current positions, the slot and the scenario, so it is a
state-feedback policy: it serves as a heuristic of its own (:class:`agents.ascent.AscentPolicy`,
which also re-allocates delta and the powers for the trajectory it flew), as the prior a learned
set policy corrects (:mod:`agents.set_policy`, ``prior="ascent"``), and as a start of the
optimizer's global search (:mod:`optimizer.search`). It lives here, beside greedy's
:mod:`coisac_env.trajectories`, because the optimizer uses it and must not import ``agents``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from coisac_env._ascent_kernels import ascent_sweeps, first_guesses
from coisac_env.allocation import optimize_comm_power
from coisac_env.physics.comm import channel_gains
from coisac_env.scenario import Scenario
from coisac_env.trajectories import _assign_bs, _detours

__all__ = ["AscentRule", "PLAIN_RULE", "SPARE_TARGETS", "ascent_next", "ascent_velocities", "ascent_trajectory"]

#: moves are capped at (1 - margin) V_max tau, as greedy's (the shields' tolerance)
_MARGIN = 1e-6
#: what a UAV without a BS of its own aims at (:attr:`AscentRule.spare`)
SPARE_TARGETS = ("end", "nearest")


@dataclass(frozen=True)
class AscentRule:
    """Settings of the one-step rate ascent (see the module docstring).

    The defaults are the strongest settings known (chosen on the 50 training-side scenarios of
    :data:`agents.set_policy.PACE`, the set policy's prior alone, mean share of their AO-SCA
    plans; never on the held-out ones): the settings before them (:data:`PLAIN_RULE`) 99.3 %
    (3 below 90 %); ``refine`` 100.5 % (1); ``screen=12`` with it 100.6 % (1); ``spare="nearest"``
    on top 101.7 % (0); ``slack=1`` on top 103.2 % (0). The ``ascent`` heuristic with re-allocated
    delta and powers: 100.3 % (3 below 90 %) with :data:`PLAIN_RULE`, 104.2 % (0) with these.

    Attributes:
        attraction: bits/s/Hz the score loses per V_max tau of distance to the UAV's target
            (beyond ``slack``). Picked on the 10 moved-BS layouts of the benchmark's
            ``random-bs`` (K = M = 3): mean share of the oracle 91.8 % at 1, 92.8 % at 4 with
            full allocations; with the other defaults, on the 50 training-side scenarios,
            2 / 3 / 4 / 5 / 6: 101.1 (at slack 0) / 102.6 / 103.2 / 102.6 / 102.7 %.
        slack: full steps around the target in which the distance costs nothing, so that the
            rate alone chooses where in that disc a UAV hovers (0: the pull is everywhere). Oracle
            plans often hover between two BSs rather than above one (held-out seed 1000010: 47 m
            short of the assigned BS, 58 m from the next one). Slack 0 / 0.5 / 1 / 1.5 / 2:
            101.7 / 102.7 / 103.2 / 103.2 / 102.9 %.
        directions: headings of the candidate moves.
        scales: lengths of the candidate moves, in full steps (V_max tau).
        passes: sweeps over the UAVs.
        iterations: comm-power ascent iterations per candidate.
        lookahead: moves of the straight-to-end backups checked for D_min: the conflicts the
            check avoids come in the last slots, when the end points pin the UAVs to those
            paths (the env's separation shield keeps D_min in any case; the check only keeps
            the rule from proposing what the shield would undo).
        refine: after the best candidate, try the two headings halfway to its neighbours (at its
            length and half of it). The rule's CPU per decision at K = 4 (compiled sweeps, 20
            held-out scenarios, one run, no screen): off 0.52 ms, on 0.57 ms.
        screen: if > 0, rank a UAV's candidates by their score at the start powers (the first
            guess's allocation, no ascent) and run the power ascent on the best ``screen`` only
            (0: on all, about 33 per UAV and sweep). The compiled sweeps spend about 60 % of
            their time in those ascents; ``screen=12, refine=True`` takes 0.81x the CPU of
            neither at K = 4 (three interleaved runs).
        spare: the target of a UAV left without a BS of its own (K > M): ``"end"``, its end point
            (greedy's), or ``"nearest"``, the BS of least detour start -> BS -> end, shared with
            the UAV assigned to it. Oracle plans keep such a UAV near the BSs rather than at its
            end point (held-out seed 1000004: it hovers about 200 m from a BS while the rule
            with ``"end"`` parks it at its end point, 340 m away, from slot 24 on).
    """

    attraction: float = 4.0
    slack: float = 1.0
    directions: int = 16
    scales: tuple[float, ...] = (1.0, 0.5)
    passes: int = 2
    iterations: int = 4
    lookahead: int = 8
    refine: bool = True
    screen: int = 12
    spare: str = "nearest"

    def __post_init__(self) -> None:
        """Every field checked (ValueError naming the field and the value)."""

        def number(v: Any) -> bool:
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        def count(v: Any, low: int) -> bool:
            return isinstance(v, int) and not isinstance(v, bool) and v >= low

        for name in ("attraction", "slack"):
            if not (number(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {getattr(self, name)!r}")
        for name, low in (("directions", 1), ("passes", 1), ("iterations", 0), ("lookahead", 0), ("screen", 0)):
            if not count(getattr(self, name), low):
                raise ValueError(f"{name}: expected an integer >= {low}, got {getattr(self, name)!r}")
        s = self.scales
        if not (isinstance(s, tuple) and s and all(number(x) and 0 < x <= 1 for x in s)):
            raise ValueError(f"scales: expected a non-empty tuple of step fractions in (0, 1], got {s!r}")
        if not isinstance(self.refine, bool):
            raise ValueError(f"refine: expected true or false, got {self.refine!r}")
        if self.spare not in SPARE_TARGETS:
            raise ValueError(f"spare: expected one of {', '.join(SPARE_TARGETS)}, got {self.spare!r}")

    def moves(self, step: float) -> np.ndarray:
        """(C, 2) candidate displacements, metres (hovering last)."""
        ang = np.linspace(0.0, 2.0 * np.pi, int(self.directions), endpoint=False)
        units = np.stack([np.cos(ang), np.sin(ang)], -1)
        return np.concatenate([units * s for s in self.scales] + [np.zeros((1, 2))]) * step


#: The settings before the current defaults (no slack, refine or screen; a spare UAV aims at its
#: end point): the held-out ``ascent`` column and the set models of docs/learning.md up to
#: 2026-12-24 night, and ``results/set-oracles-ascent`` (``bench.oracle_starts --rule plain``).
PLAIN_RULE = AscentRule(slack=0.0, refine=False, screen=0, spare="end")


@lru_cache(maxsize=64)
def _moves(rule: AscentRule, step: float) -> np.ndarray:
    """:meth:`AscentRule.moves` of ``step``, read-only (cached: asked at every decision)."""
    out = np.ascontiguousarray(rule.moves(step))
    out.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _sweep_inputs(sc: Scenario) -> tuple[Any, ...]:
    """The scenario's fixed inputs of the compiled sweeps, read-only: altitudes (K,), BS positions
    (1, M, 2), end points (K, 2), the channel's ``geo`` tuple, P^c_max, the UAV noise (W) and the
    step (cached: asked at every decision)."""
    arrays = [np.array(sc.altitudes, dtype=float), np.array(sc.bs_xy, dtype=float)[None],
              np.array(sc.end_xy, dtype=float)]  # fmt: skip
    for a in arrays:
        a.setflags(write=False)
    arr = sc.array
    geo = (float(sc.beta0), int(arr.nx), int(arr.ny), float(np.pi * arr.spacing_wavelengths), 1.0 / arr.num_elements)
    return (*arrays, geo, float(sc.p_comm_max_w), float(sc.noise_uav_w), sc.max_step_m * (1 - _MARGIN))


@lru_cache(maxsize=64)
def _targets(sc: Scenario, spare: str = "end") -> np.ndarray:
    """(K, 2) each UAV's target, read-only: its BS of :func:`_assign_bs`; if it has none, its end
    point (``spare="end"``) or the BS of least detour start -> BS -> end (``"nearest"``) (cached:
    a policy asks at every decision, the assignment tries every permutation)."""
    assign = _assign_bs(sc)
    end, bs = sc.end_xy, sc.bs_xy
    spare_of = end if spare == "end" else bs[np.argmin(_detours(sc), axis=1)]
    out = np.array([spare_of[i] if a is None else bs[a] for i, a in enumerate(assign)])
    out.setflags(write=False)
    return out


def ascent_next(sc: Scenario, pos: np.ndarray, slot: int, rule: AscentRule = AscentRule()) -> np.ndarray:
    """The rule's next positions (K, 2) metres from ``pos`` (K, 2) at slot ``slot`` (0-based).

    On the second-to-last slot the UAVs go to their end points; on the last they stay.
    """
    n_slots = sc.num_slots
    pos = np.array(pos, dtype=float)  # a writable copy: one compiled specialization
    if slot >= n_slots - 1:
        return pos
    if slot == n_slots - 2:
        return np.array(sc.end_xy, dtype=float)
    alt, bs, end, geo, p_max, noise, step = _sweep_inputs(sc)
    left = n_slots - 2 - slot  # moves after this one
    reach = left * step  # what they can still cover
    tgt = _targets(sc, rule.spare)
    # the step to the end point (always keeps it reachable), and greedy's move toward the target
    # where that keeps the end reachable (else the step to the end point)
    straight, nxt = np.empty_like(pos), np.empty_like(pos)
    first_guesses(pos, tgt, end, step, reach, straight, nxt)
    ahead = min(left, int(rule.lookahead))
    eta0 = optimize_comm_power(channel_gains(nxt[None, None], sc)[:, 0], p_max, noise)[0][0]  # (M, K)
    ascent_sweeps(
        pos, nxt, straight, tgt, end, _moves(rule, step), alt, bs, np.ascontiguousarray(eta0),
        step, reach, ahead, sc.d_min_m**2 * (1 + _MARGIN), float(rule.attraction), float(rule.slack),
        int(rule.passes),
        int(rule.iterations), int(rule.screen), bool(rule.refine), int(rule.directions), geo, p_max, noise,
    )  # fmt: skip
    return nxt


def ascent_velocities(sim, rule: AscentRule = AscentRule()) -> np.ndarray:
    """The rule's velocities (E, K, 2) m/s for every environment of a :class:`~coisac_env.sim.Simulator`
    (environments whose episode is over get zeros)."""
    sc = sim.scenario
    out = np.zeros_like(sim.pos)
    for e in range(sim.n_envs):
        n = int(sim.slot[e])
        if n < sim.num_slots - 1:
            out[e] = (ascent_next(sc, sim.pos[e], n, rule) - sim.pos[e]) / sc.slot_s
    return out


def ascent_trajectory(sc: Scenario, rule: AscentRule = AscentRule()) -> np.ndarray:
    """(N, K, 2) metres: the rule flown from the start points (end points reached, speed kept)."""
    traj = np.empty((sc.num_slots, sc.num_uavs, 2))
    traj[0] = sc.start_xy
    for n in range(sc.num_slots - 1):
        traj[n + 1] = ascent_next(sc, traj[n], n, rule)
    return traj
