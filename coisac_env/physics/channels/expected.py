"""The average ("mean") model of a random channel, for planning: expected factors and expected MI.

A plan made on the paper's (nominal) model is evaluated under a random one by
:func:`coisac_env.physics.stochastic.evaluate_draws`. Planning on the **average model** replaces
each random power factor of :func:`~coisac_env.physics.channels.draw_channel` by its
expectation given the geometry:

* ``rician``: E|h|^2 = 1, the paper's model exactly (no factor).
* ``3gpp-uma-av``: per link (and radar leg, the same realization) the expected power factor of
  the excess loss L = PL - FSPL + X, X ~ N(0, sigma^2) dB:

      E[10^(-L/10)] = P_LOS 10^(-(PL_LoS - FSPL)/10) exp((sigma_LoS ln10 / 10)^2 / 2)
                    + (1 - P_LOS) 10^(-(PL_NLoS - FSPL)/10) exp((sigma_NLoS ln10 / 10)^2 / 2)

  (the mean of a log-normal is its median times exp(s^2/2), s = sigma ln10 / 10 nepers); without
  shadowing the exponentials are 1. It is a function of D_mk and H_k: :func:`mean_factors`.
  The radar legs take the expected factor on each leg, so the monostatic echo
  beta^s_mmk = g leg_mk^2 / D_mk^4 becomes g E[leg_mk]^2 / D_mk^4, the mean channel's echo; the
  mean echo power E[leg_mk^2] is larger (the legs of one realization are the same draw).
* imperfect CSI: no factor (the mean model points the beams at the true positions: the average
  plan ignores the pointing error).
* Swerling I/II: E[rho] = 1, so the mean channel's echo is the paper's; but the MI is concave in
  rho and its expectation is lower (Jensen). :func:`expected_radar_mi` gives E[MI] in closed form
  (exponential integral E1), which the optimizer's average planning uses as its MI constraint
  (:func:`optimizer.solve`, ``plan_model="average"``).

The optimizer applies the factors through :func:`planning_channel`: a scope inside which the
physics' own optional arguments default to the scope's expected factors,
``channel_gains(link_gain=)`` and ``sensing_coefficients(leg_gain=)`` (and the trajectory
block's gradients, :func:`coisac_env.physics.gradients.radar_terms_and_grad`). Each call
computes the factors at its own geometry; outside a scope (the default everywhere) nothing
changes, bit for bit.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from contextvars import ContextVar

import numpy as np

from coisac_env.physics.channels import tgpp_uma_av
from coisac_env.scenario import ChannelConfig, Scenario

__all__ = [
    "mean_link_factor_3gpp",
    "mean_factors",
    "has_mean_factors",
    "planning_channel",
    "scoped_factor",
    "expected_log2_1p_exponential",
    "expected_slot_mi",
    "expected_radar_mi",
]

#: the channel the physics plans on inside :func:`planning_channel` (None: the paper's)
_PLANNING: ContextVar[ChannelConfig | None] = ContextVar("coisac_planning_channel", default=None)

#: past this argument e^x E1(x) is summed from its asymptotic series (relative error < 1e-9)
_ASYMPTOTIC_FROM = 100.0
_LN10_10 = math.log(10.0) / 10.0


def mean_link_factor_3gpp(d_3d: np.ndarray, h_ut: np.ndarray, fc_ghz: float, shadowing: bool = True) -> np.ndarray:
    """E[10^(-L/10)] of the 3GPP UMa-AV excess loss L over free space (module docstring).

    Args:
        d_3d: (...) BS-to-UAV distances, metres.
        h_ut: heights broadcastable against ``d_3d``, metres, in (22.5, 300].
        fc_ghz: carrier frequency, GHz.
        shadowing: include the log-normal shadowing's mean (exp(s^2 / 2)).

    Returns:
        (...) expected linear power factor on beta0 / D^2 (dimensionless).
    """
    d = np.asarray(d_3d, dtype=float)
    h = np.broadcast_to(np.asarray(h_ut, dtype=float), d.shape)
    tgpp_uma_av.check_heights(h)
    d_2d = np.sqrt(np.maximum(d * d - h * h, 0.0))
    p_los = tgpp_uma_av.los_probability(d_2d, h)
    fspl = tgpp_uma_av.free_space_loss_db(d, fc_ghz)
    los = 10.0 ** (-(tgpp_uma_av.path_loss_los_db(d, fc_ghz) - fspl) / 10.0)
    nlos = 10.0 ** (-(tgpp_uma_av.path_loss_nlos_db(d, h, fc_ghz) - fspl) / 10.0)
    if shadowing:
        los = los * np.exp(0.5 * (_LN10_10 * tgpp_uma_av.shadowing_std_db(h, True)) ** 2)
        nlos = nlos * np.exp(0.5 * (_LN10_10 * tgpp_uma_av.shadowing_std_db(h, False)) ** 2)
    return p_los * los + (1.0 - p_los) * nlos


def has_mean_factors(channel: ChannelConfig) -> bool:
    """True when the average model's power factors differ from the paper's (``3gpp-uma-av``)."""
    return channel.model == "3gpp-uma-av"


def mean_factors(dist: np.ndarray, scenario: Scenario, channel: ChannelConfig | None = None) -> np.ndarray | None:
    """The expected power factor of every comm link and radar leg, or None (the paper's: 1).

    Args:
        dist: (..., N, M, K) BS-to-UAV distances of a trajectory, metres
            (:func:`~coisac_env.physics.geometry.slot_geometry`'s ``dist``).
        scenario: the system (altitudes, carrier).
        channel: the model (default ``scenario.channel``).

    Returns:
        (..., N, M, K) E[link_gain] = E[leg_gain] (the same realization on both, as
        :func:`~coisac_env.physics.channels.draw_channel` draws them), or None when the model's
        mean is the paper's (``paper``, ``rician``; CSI error and Swerling add no power factor).
    """
    cfg = scenario.channel if channel is None else channel
    if not has_mean_factors(cfg):
        return None
    from coisac_env.physics.channels import carrier_ghz

    return mean_link_factor_3gpp(dist, scenario.altitudes, carrier_ghz(scenario), cfg.shadowing)


@contextlib.contextmanager
def planning_channel(channel: ChannelConfig | None) -> Iterator[None]:
    """Within this scope the physics computes on ``channel``'s average model.

    ``channel_gains`` and ``sensing_coefficients`` called without ``link_gain`` / ``leg_gain``
    take :func:`mean_factors` at their own geometry (so every candidate the optimizer evaluates
    is judged on its own expected channel); ``radar_terms_and_grad`` scales its terms and
    gradients by the factors at its point (the factors' own derivative is left out: frozen at
    the SCA point). None, or a model without mean factors: the paper's model, unchanged. The
    scope is a :class:`contextvars.ContextVar`, so it is per thread and undone on exit.
    """
    token = _PLANNING.set(channel if channel is not None and has_mean_factors(channel) else None)
    try:
        yield
    finally:
        _PLANNING.reset(token)


def scoped_factor(dist: np.ndarray, scenario: Scenario) -> np.ndarray | None:
    """The active :func:`planning_channel`'s factors at ``dist`` (..., N, M, K), or None outside one."""
    channel = _PLANNING.get()
    if channel is None:
        return None
    return mean_factors(dist, scenario, channel)


def _scaled_e1(x: np.ndarray) -> np.ndarray:
    """e^x E1(x) for x > 0 (E1 the exponential integral), without overflow for large x."""
    from scipy.special import exp1

    x = np.asarray(x, dtype=float)
    out = np.empty_like(x)
    small = x < _ASYMPTOTIC_FROM
    out[small] = np.exp(x[small]) * exp1(x[small])
    xs = x[~small]
    # e^x E1(x) ~ sum_n (-1)^n n! / x^(n+1); at x >= 100 the 7th term is below 1e-9 of the first
    term, acc = 1.0 / xs, np.zeros_like(xs)
    for n in range(7):
        acc += term
        term = -term * (n + 1) / xs
    out[~small] = acc
    return out


def expected_log2_1p_exponential(snr: np.ndarray) -> np.ndarray:
    """E[log2(1 + rho x)] for rho ~ Exp(1) (a Swerling I/II echo), elementwise in x = ``snr`` >= 0.

    E[ln(1 + rho x)] = int_0^inf e^-r ln(1 + r x) dr = e^(1/x) E1(1/x); 0 at x = 0.
    """
    x = np.asarray(snr, dtype=float)
    out = np.zeros_like(x)
    pos = x > 0
    out[pos] = _scaled_e1(1.0 / x[pos]) / math.log(2.0)
    return out


def expected_slot_mi(coef, sensing_power: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """E[MI] of each slot under a Swerling I or II target, (..., N) bits.

    Each beam's echo (signal and the cross terms it causes) is taken to fluctuate with one
    exponential factor rho, gamma(rho) = rho A / (rho C + sigma^2) with A = signal_mb eta_mb,
    C = sum_j cross_mjb eta_jb; then

        E[log2(1 + gamma)] = E[log2(1 + rho (A + C) / sigma^2)] - E[log2(1 + rho C / sigma^2)],

    both in closed form (:func:`expected_log2_1p_exponential`). This is exact when one UAV
    contributes to a beam bin (the narrow beams of the paper's arrays: the usual case), and the
    same for Swerling I and II (the marginal law of each dwell's rho is the same; they differ
    in the MI's spread, not its mean). With several UAVs in one bin their independent factors
    average out and the true E[MI] is higher (a common factor is the most spread of the sums
    in the convex order), so the formula errs on the safe side when interference is small.

    Args:
        coef: :class:`~coisac_env.physics.sensing.SensingCoefficients` (..., N, M, B) of the
            paper's (or the mean) channel.
        sensing_power: (..., N, M, B) W.
        delta: (..., N).
    """
    eta = np.asarray(sensing_power, dtype=float)
    signal = coef.signal * eta
    cross = np.einsum("...mjb,...jb->...mb", coef.cross, eta)
    noise = float(coef.noise_w)
    bits = expected_log2_1p_exponential((signal + cross) / noise) - expected_log2_1p_exponential(cross / noise)
    return np.asarray(delta) / bits.shape[-1] * bits.sum(axis=(-2, -1))


def expected_radar_mi(scenario: Scenario, traj: np.ndarray, delta: np.ndarray, sensing_power: np.ndarray) -> float:
    """E[R^rad] of a plan under ``scenario.channel``'s Swerling target (:func:`expected_slot_mi`), bits.

    The channel is the average model (the 3GPP legs at their expected factors); without target
    fluctuation (``swerling = 0``) this is the mean model's MI, log2(1 + gamma) per beam.

    Args:
        traj: (N, K, 2) metres; delta: (N,); sensing_power: (N, M, Q, L) or (N, M, B) W.
    """
    from coisac_env.physics.geometry import slot_geometry
    from coisac_env.physics.metrics import flat_beams
    from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi

    traj = np.asarray(traj, dtype=float)
    geo = slot_geometry(traj, scenario)
    coef = sensing_coefficients(traj, scenario, geometry=geo, leg_gain=mean_factors(geo.dist, scenario))
    eta = flat_beams(sensing_power, scenario)
    if scenario.channel.swerling == 0:
        return float(slot_mi(sensing_sinr(coef, eta), delta).sum())
    return float(expected_slot_mi(coef, eta, delta).sum())
