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
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from coisac_env.physics.channels import csi, fading, target, tgpp_uma_av
from coisac_env.physics.geometry import SlotGeometry, slot_geometry
from coisac_env.scenario import Scenario

__all__ = ["ChannelDraw", "draw_channel", "carrier_ghz", "csi", "fading", "target", "tgpp_uma_av"]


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


def draw_channel(
    traj: np.ndarray, scenario: Scenario, rng: np.random.Generator, geometry: SlotGeometry | None = None
) -> ChannelDraw:
    """One realization of ``scenario.channel`` for trajectory (..., N, K, 2).

    The rng is used in a fixed order (large scale / fading, then CSI errors, then the target),
    so a seed fixes the realization.
    """
    cfg = scenario.channel
    geo = slot_geometry(traj, scenario) if geometry is None else geometry
    alt = scenario.altitudes  # (K,)
    link = leg = None
    if cfg.model == "rician":
        elevation = np.arcsin(np.clip(alt / geo.dist, 0.0, 1.0))
        link = fading.rician_power(fading.k_factor_linear(elevation, cfg.k_factor_db, cfg.k_factor_90_db), rng)
    elif cfg.model == "3gpp-uma-av":
        loss_db, _ = tgpp_uma_av.excess_loss_db(geo.dist, alt, carrier_ghz(scenario), rng, cfg.shadowing)
        link = leg = 10.0 ** (-loss_db / 10.0)  # the same realization on the comm link and the radar leg
    beams = None
    if cfg.csi_error_m > 0:
        beams = csi.estimated_positions(traj, scenario.num_bs, cfg.csi_error_m, rng)
    rcs = target.rcs_factors(cfg.swerling, (*geo.dist.shape[:-2], scenario.num_uavs), scenario.num_beams, rng)
    return ChannelDraw(link, leg, rcs, beams)
