"""A plan's figures of merit under a random channel: many draws, their mean and spread.

:func:`evaluate_draws` holds the plan fixed (trajectory, delta, powers: what the optimizer or
a policy decided on the paper's model) and evaluates it under ``draws`` realizations of
``scenario.channel`` (:mod:`coisac_env.physics.channels`), with the same rate and MI functions
as :func:`coisac_env.physics.metrics.evaluate`. Draw d uses the d-th child of
``numpy.random.SeedSequence(seed)``, so a seed fixes every draw and more draws extend the
same sequence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coisac_env.physics.channels import ChannelDraw, draw_channel
from coisac_env.physics.comm import channel_gains, comm_sinr, uav_rates
from coisac_env.physics.constraints import budget_met
from coisac_env.physics.geometry import SlotGeometry, slot_geometry
from coisac_env.physics.metrics import flat_beams
from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi
from coisac_env.scenario import Scenario

__all__ = ["StochasticEvaluation", "draw_metrics", "evaluate_draws", "mean_interval"]


def mean_interval(values: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """(mean, half-width of the Student-t confidence interval of the mean); 0 width for one value."""
    vals = np.asarray(values, dtype=float)
    mean = float(vals.mean())
    if vals.size < 2:
        return mean, 0.0
    from scipy.stats import t

    return mean, float(t.ppf(0.5 + level / 2, vals.size - 1) * vals.std(ddof=1) / math.sqrt(vals.size))


@dataclass(frozen=True)
class StochasticEvaluation:
    """A plan under ``draws`` channel realizations.

    Attributes:
        model: the scenario's channel settings (``ChannelConfig`` as a dict).
        seed: the seed of the draws.
        sum_rate: (D,) sum rate of each draw, bits/s/Hz summed over slots.
        radar_mi: (D,) radar MI of each draw, bits.
        mi_min_bits: the budget.
    """

    model: dict
    seed: int
    sum_rate: np.ndarray
    radar_mi: np.ndarray
    mi_min_bits: float

    @property
    def draws(self) -> int:
        return int(self.sum_rate.size)

    @property
    def budget_met_probability(self) -> float:
        """Share of draws whose MI meets the budget (:func:`~coisac_env.physics.constraints.budget_met`:
        within the checks' relative tolerance; an infinite or NaN draw does not)."""
        return float(np.mean(budget_met(self.radar_mi, self.mi_min_bits)))

    def to_dict(self) -> dict:
        rate, rate_ci = mean_interval(self.sum_rate)
        mi, mi_ci = mean_interval(self.radar_mi)
        return {
            "channel": dict(self.model), "seed": self.seed, "draws": self.draws,
            "sum_rate_mean": rate, "sum_rate_ci95": rate_ci, "sum_rate_std": float(self.sum_rate.std(ddof=0)),
            "radar_mi_mean": mi, "radar_mi_ci95": mi_ci, "radar_mi_std": float(self.radar_mi.std(ddof=0)),
            "budget_met_probability": self.budget_met_probability, "mi_min_bits": self.mi_min_bits,
        }  # fmt: skip


def draw_metrics(
    scenario: Scenario,
    traj: np.ndarray,
    delta: np.ndarray,
    comm_power: np.ndarray,
    sensing_power: np.ndarray,
    draw: ChannelDraw,
    geometry: SlotGeometry | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-slot figures of a fixed plan under one realization ``draw``.

    Args:
        traj: (N, K, 2) metres; delta: (N,); comm_power: (N, M, K) W; sensing_power: (N, M, B) W.
        draw: a :class:`~coisac_env.physics.channels.ChannelDraw` of the trajectory.
        geometry: optional :func:`~coisac_env.physics.geometry.slot_geometry` of ``traj``.

    Returns:
        (rate (N, K) bits/s/Hz, (1 - delta) log2(1 + gamma_k); radar MI (N,) bits): the
        physics' own functions with the draw's factors.
    """
    geo = slot_geometry(traj, scenario) if geometry is None else geometry
    gains = channel_gains(traj, scenario, geo, link_gain=draw.link_gain, beam_traj=draw.beam_traj)
    rate = uav_rates(comm_sinr(gains, comm_power, scenario.noise_uav_w), delta)
    coef = sensing_coefficients(traj, scenario, geometry=geo, leg_gain=draw.leg_gain, target_gain=draw.target_gain)
    return rate, slot_mi(sensing_sinr(coef, sensing_power), delta)


def evaluate_draws(
    scenario: Scenario,
    traj: np.ndarray,
    delta: np.ndarray,
    comm_power: np.ndarray,
    sensing_power: np.ndarray,
    draws: int,
    seed: int = 0,
) -> StochasticEvaluation:
    """Sum rate and radar MI of a fixed plan under ``draws`` realizations of ``scenario.channel``.

    Args:
        scenario: the system; ``scenario.channel`` names the random model.
        traj: (N, K, 2) metres; delta: (N,); comm_power: (N, M, K) W;
        sensing_power: (N, M, Q, L) or (N, M, B) W.
        draws: number of realizations (>= 1).
        seed: seeds the realizations.

    Returns:
        A :class:`StochasticEvaluation`; with the ``paper`` model, no CSI error and no target
        fluctuation every draw equals :func:`~coisac_env.physics.metrics.evaluate`'s numbers.
    """
    traj = np.asarray(traj, dtype=float)
    delta = np.asarray(delta, dtype=float)
    comm_power = np.asarray(comm_power, dtype=float)
    sp = flat_beams(sensing_power, scenario)
    geo = slot_geometry(traj, scenario)
    rates, mis = np.empty(draws), np.empty(draws)
    children = np.random.SeedSequence(seed).spawn(draws)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        for d, child in enumerate(children):
            draw = draw_channel(traj, scenario, np.random.default_rng(child), geo)
            rate, mi = draw_metrics(scenario, traj, delta, comm_power, sp, draw, geo)
            rates[d], mis[d] = rate.sum(), mi.sum()
    from dataclasses import asdict

    return StochasticEvaluation(asdict(scenario.channel), int(seed), rates, mis, scenario.mi_min_bits)
