"""Channel and sensing models: one draw turns the geometry (and an rng) into the factors the
physics applies (``docs/channels.md``).

A scenario names its model in ``scenario.channel`` (:class:`coisac_env.scenario.ChannelConfig`):

* ``paper`` (default): MODEL.md's line-of-sight model, deterministic; nothing is drawn.
* ``rician``: the paper's path gain times small-scale Rician power fading (:mod:`.fading`).
* ``3gpp-uma-av``: 3GPP TR 36.777 UMa aerial-UE LoS probability, path loss and shadowing, as
  an excess loss over free space on the comm links and on both radar legs (:mod:`.tgpp_uma_av`).

and, with any model, imperfect CSI (``csi_error_m``, :mod:`.csi`) and a fluctuating radar
target (``swerling`` 1 or 2, :mod:`.target`).

:func:`draw_channel` makes one realization as a :class:`ChannelDraw`; the physics takes its
fields as optional arguments (``channel_gains(link_gain=, beam_traj=)``,
``sensing_coefficients(leg_gain=, target_gain=)``), so a draw of the ``paper`` model with no
CSI error and no fluctuation gives exactly the deterministic numbers.

A draw is made in two steps, so that the environments can draw the random numbers at reset
and apply them at each slot's geometry as the UAVs fly (``docs/channels.md``, "In the
environments"): :func:`draw_variates` takes every random number of the realization from the
rng (their shapes depend only on N, M, K and B), :func:`apply_variates` turns them into the
factors at a geometry. ``draw_channel`` is the two in a row.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from coisac_env.physics.channels import csi, fading, target, tgpp_uma_av
from coisac_env.physics.geometry import SlotGeometry, slot_geometry
from coisac_env.scenario import Scenario

__all__ = [
    "ChannelDraw",
    "ChannelVariates",
    "apply_variates",
    "carrier_ghz",
    "csi",
    "draw_channel",
    "draw_variates",
    "fading",
    "target",
    "tgpp_uma_av",
]


class ChannelDraw(NamedTuple):
    """One realization of the channel, as factors on the paper's model (None: the paper's).

    Attributes:
        link_gain: (..., N, M, K) power factor on beta_mk of each comm link.
        leg_gain: (..., N, M, K) power factor on each radar leg BS m <-> UAV k (1 / D_mk^2).
        target_gain: RCS factor of each UAV: (..., N, K) (Swerling I) or (..., N, K, B) (II).
        beam_traj: (..., N, M, K, 2) where BS m's comm beam toward UAV k points, metres.
    """

    link_gain: np.ndarray | None = None
    leg_gain: np.ndarray | None = None
    target_gain: np.ndarray | None = None
    beam_traj: np.ndarray | None = None


def carrier_ghz(scenario: Scenario) -> float:
    """The carrier frequency c / lambda of the scenario's array, GHz."""
    return tgpp_uma_av.SPEED_OF_LIGHT / scenario.array.wavelength_m / 1e9


class ChannelVariates(NamedTuple):
    """The random numbers of one realization, before the geometry enters (None: not drawn).

    Leading axes (..., N) as the trajectory's (N may be 1: one set of numbers for every slot,
    broadcast by :func:`apply_variates`).

    Attributes:
        fading_re, fading_im: (..., N, M, K) standard normals of the Rician fading (``rician``).
        los_uniform: (..., N, M, K) uniforms in [0, 1); LoS where below P_LOS (``3gpp-uma-av``).
        shadow_normal: (..., N, M, K) standard normals of the shadowing (``3gpp-uma-av``).
        csi_normal: (..., N, M, K, 2) standard normals of the position estimates (``csi_error_m`` > 0).
        rcs: (..., N, K) (Swerling I) or (..., N, K, B) (II) exponential RCS factors, mean 1.
    """

    fading_re: np.ndarray | None = None
    fading_im: np.ndarray | None = None
    los_uniform: np.ndarray | None = None
    shadow_normal: np.ndarray | None = None
    csi_normal: np.ndarray | None = None
    rcs: np.ndarray | None = None


def draw_variates(lead: tuple[int, ...], scenario: Scenario, rng: np.random.Generator) -> ChannelVariates:
    """Every random number of one realization of ``scenario.channel`` for leading axes
    ``lead`` = (..., N), in a fixed order (large scale / fading, then CSI errors, then the
    target), so a seed fixes the realization.

    Raises:
        InputError: for ``3gpp-uma-av`` with an altitude outside the model's range.
    """
    cfg = scenario.channel
    nmk = (*lead, scenario.num_bs, scenario.num_uavs)
    re = im = uniform = normal = beams = None
    if cfg.model == "rician":
        re, im = fading.rician_normals(nmk, rng)
    elif cfg.model == "3gpp-uma-av":
        tgpp_uma_av.check_heights(scenario.altitudes)
        uniform, normal = tgpp_uma_av.large_scale_variates(nmk, rng, cfg.shadowing)
    if cfg.csi_error_m > 0:
        beams = rng.standard_normal((*nmk, 2))
    rcs = target.rcs_factors(cfg.swerling, (*lead, scenario.num_uavs), scenario.num_beams, rng)
    return ChannelVariates(re, im, uniform, normal, beams, rcs)


def apply_variates(
    variates: ChannelVariates, traj: np.ndarray, scenario: Scenario, geometry: SlotGeometry | None = None
) -> ChannelDraw:
    """The realization of ``variates`` at trajectory (..., N, K, 2) (its geometry: pass it when the
    BS layout is not the scenario's): the models' own formulas (:mod:`.fading`,
    :mod:`.tgpp_uma_av`, :mod:`.csi`), elementwise, so slot n of a draw depends only on slot
    n's variates and geometry."""
    cfg = scenario.channel
    v = variates
    link = leg = beams = None
    if cfg.model == "rician" or cfg.model == "3gpp-uma-av":
        geo = slot_geometry(traj, scenario) if geometry is None else geometry
        alt = scenario.altitudes  # (K,)
        if cfg.model == "rician":
            elevation = np.arcsin(np.clip(alt / geo.dist, 0.0, 1.0))
            k_lin = fading.k_factor_linear(elevation, cfg.k_factor_db, cfg.k_factor_90_db)
            link = fading.rician_power_from(k_lin, v.fading_re, v.fading_im)
        else:
            loss_db, _ = tgpp_uma_av.excess_loss_from(geo.dist, alt, carrier_ghz(scenario), v.los_uniform,
                                                      v.shadow_normal)  # fmt: skip
            link = leg = 10.0 ** (-loss_db / 10.0)  # the same realization on the comm link and the radar leg
    if v.csi_normal is not None:
        beams = csi.estimated_positions_from(traj, cfg.csi_error_m, v.csi_normal)
    rcs = v.rcs
    if rcs is not None:
        lead = np.shape(traj)[:-2]
        rcs = np.broadcast_to(rcs, (*lead, *rcs.shape[len(lead) :]))
    return ChannelDraw(link, leg, rcs, beams)


def draw_channel(
    traj: np.ndarray, scenario: Scenario, rng: np.random.Generator, geometry: SlotGeometry | None = None
) -> ChannelDraw:
    """One realization of ``scenario.channel`` for trajectory (..., N, K, 2):
    :func:`apply_variates` of :func:`draw_variates` (so a seed fixes the realization)."""
    lead = np.shape(traj)[:-2]
    return apply_variates(draw_variates(lead, scenario, rng), traj, scenario, geometry)
