"""Communication (Phase II): path gains, MRT gains, noncoherent cooperative SINR, rates.

MODEL.md, "Communication": beta_mk = beta0 / D_mk^2; MRT beamformer w^c_mk = a_mk / sqrt(Np)
toward the UAV's true position; gains G_mki = |h_mk^H w^c_mi|^2 = beta_mk |a_mk^H a_mi|^2 / Np,
so that the desired gain G_mkk = beta_mk Np. The SINR is

    gamma_k = sum_m eta_mk G_mkk / (sum_m sum_{i != k} eta_mi G_mki + sigma_k^2),

and the slot rate R[n] = (1 - delta[n]) sum_k log2(1 + gamma_k[n]).
"""

from __future__ import annotations

import functools

import numpy as np

from coisac_env._kernel_calls import as_rows
from coisac_env.physics import _kernels
from coisac_env.physics.channels.expected import scoped_factor
from coisac_env.physics.geometry import (
    SlotGeometry,
    direction_cosines,
    direction_phases,
    fejer_from_phases,
    slot_geometry,
)
from coisac_env.scenario import Scenario

__all__ = [
    "path_gain",
    "channel_gains",
    "signal_interference",
    "comm_sinr",
    "uav_rates",
    "slot_rates",
    "best_server_mask",
]


def path_gain(dist: np.ndarray, beta0: float) -> np.ndarray:
    """beta = beta0 / D^2 (linear); ``dist`` any shape, metres."""
    return beta0 / dist**2


def channel_gains(
    traj: np.ndarray,
    scenario: Scenario,
    geometry: SlotGeometry | None = None,
    link_gain: np.ndarray | None = None,
    beam_traj: np.ndarray | None = None,
    bs_xy: np.ndarray | None = None,
) -> np.ndarray:
    """All BS-to-UAV gains under MRT beamforming.

    Args:
        traj: (..., N, K, 2) UAV positions, metres.
        scenario: the system.
        geometry: optional :func:`~coisac_env.physics.geometry.slot_geometry` of ``traj``
            (computed here if omitted; pass it to share it with the sensing gains).
        link_gain: optional (..., N, M, K) power factor on each beta_mk (a channel model's
            draw, :mod:`coisac_env.physics.channels`); None: the paper's model (or, inside
            :func:`~coisac_env.physics.channels.expected.planning_channel`, its expected factors).
        beam_traj: optional (..., N, M, K, 2) positions BS m's beams toward each UAV point at
            (imperfect CSI); None: at the true positions (MODEL.md).
        bs_xy: with ``beam_traj``, the BS positions of ``geometry`` when they are not the
            scenario's: (M, 2) or (..., N, M, 2) (the batched simulator's layouts).

    Returns:
        gains: (..., N, M, K, K) linear; gains[..., n, m, k, i] = |h_mk^H w^c_mi|^2 is the gain
        at UAV k of the beam BS m points at UAV i. The diagonal i = k is the desired gain
        beta_mk * Np (with perfect CSI).
    """
    geo = slot_geometry(traj, scenario) if geometry is None else geometry
    beta = path_gain(geo.dist, scenario.beta0)  # (..., N, M, K)
    if link_gain is None:  # inside an optimizer's planning_channel scope: the average model's factors
        link_gain = scoped_factor(geo.dist, scenario)
    if link_gain is not None:
        beta = beta * link_gain
    if beam_traj is not None:
        return _mismatched_gains(geo, beta, np.asarray(beam_traj, dtype=float), scenario, bs_xy)
    arr = scenario.array
    m, k = beta.shape[-2:]
    out = np.empty((*beta.shape, k))
    # |a_mk^H a_mi|^2 = F_Nx F_Ny of every UAV pair, from the phases (compiled loop)
    _kernels.pair_gain_table(
        as_rows(geo.phases, geo.phases.shape, (8, -1)),
        as_rows(beta, beta.shape, (-1, m, k)),
        arr.nx,
        arr.ny,
        1.0 / arr.num_elements,
        out.reshape(-1, m, k, k),
    )
    return out


def _mismatched_gains(
    geo: SlotGeometry, beta: np.ndarray, beam_traj: np.ndarray, scenario: Scenario, bs_xy: np.ndarray | None = None
) -> np.ndarray:
    """beta_mk |a_mk^H a(beam_mi)|^2 / Np with beams at other positions than the UAVs (imperfect CSI).

    ``beam_traj``: (..., N, M, K, 2); BS m's beam toward UAV i points at beam_traj[..., m, i].
    ``bs_xy``: (M, 2) or (..., N, M, 2) BS positions (default: the scenario's).
    """
    arr = scenario.array
    m = beta.shape[-2]
    # direction cosines of each BS's own estimates: BS m as the only BS of leading row m
    per_bs = np.moveaxis(beam_traj, -3, 0)  # (M, ..., N, K, 2)
    if bs_xy is None or np.ndim(bs_xy) == 2:
        xy = scenario.bs_xy if bs_xy is None else np.asarray(bs_xy, dtype=float)
        bs = xy.reshape(m, *([1] * (per_bs.ndim - 3)), 1, 2)  # (M, 1.., 1, 2)
    else:  # a layout per leading row: (..., N, M, 2) -> (M, ..., N, 1, 2)
        bs = np.moveaxis(np.broadcast_to(bs_xy, (*per_bs.shape[1:-2], m, 2)), -2, 0)[..., None, :]
    phi, omega, _ = direction_cosines(per_bs, bs, scenario.altitudes)  # (M, ..., N, 1, K)
    phi, omega = np.moveaxis(phi[..., 0, :], 0, -2), np.moveaxis(omega[..., 0, :], 0, -2)  # (..., N, M, K)
    beams = direction_phases(phi, omega, arr)  # (8, ..., N, M, K)
    true = geo.phases[..., :, None]  # UAV k on axis -2
    aim = beams[..., None, :]  # beam i on axis -1
    pair = fejer_from_phases(true[:4], aim[:4], arr.nx) * fejer_from_phases(true[4:], aim[4:], arr.ny)
    return beta[..., None] * pair / arr.num_elements


@functools.lru_cache(maxsize=16)
def _off_diagonal(k: int) -> np.ndarray:
    """(K, K) 1 - I."""
    return 1.0 - np.eye(k)


def signal_interference(gains: np.ndarray, comm_power: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Desired and interference powers at each UAV.

    Args:
        gains: (..., N, M, K, K) from :func:`channel_gains`.
        comm_power: (..., N, M, K) eta^c_mk, W.

    Returns:
        signal, interference: each (..., N, K), W;
        signal_k = sum_m eta_mk G_mkk, interference_k = sum_m sum_{i != k} eta_mi G_mki.
    """
    k = gains.shape[-1]
    signal = np.einsum("...mkk,...mk->...k", gains, comm_power)
    # summed over i != k directly, not as total - signal: that difference loses the
    # interference to rounding when the signal is many orders above it
    interference = np.einsum("...mki,...mi->...k", gains * _off_diagonal(k), comm_power)
    return signal, interference


def comm_sinr(gains: np.ndarray, comm_power: np.ndarray, noise_w: float) -> np.ndarray:
    """Noncoherent cooperative SINR gamma^c (..., N, K) from gains (..., N, M, K, K), powers (..., N, M, K)."""
    signal, interference = signal_interference(gains, comm_power)
    return signal / (np.maximum(interference, 0.0) + noise_w)


def uav_rates(sinr: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Per-UAV slot rates (1 - delta[n]) log2(1 + gamma_k[n]), bits/s/Hz.

    Args:
        sinr: (..., N, K).
        delta: (..., N) sensing fractions.

    Returns:
        (..., N, K).
    """
    return (1.0 - np.asarray(delta))[..., None] * np.log2(1.0 + sinr)


def slot_rates(sinr: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """R[n] = (1 - delta[n]) sum_k log2(1 + gamma_k[n]): (..., N) bits/s/Hz."""
    return uav_rates(sinr, delta).sum(axis=-1)


def best_server_mask(gains: np.ndarray) -> np.ndarray:
    """Association of the best-server benchmark: each UAV served by its strongest BS only.

    Args:
        gains: (..., N, M, K, K).

    Returns:
        (..., N, M, K) boolean; True where BS m is UAV k's strongest (largest desired gain) BS.
    """
    desired = np.diagonal(gains, axis1=-2, axis2=-1)  # (..., N, M, K)
    best = np.argmax(desired, axis=-2)  # (..., N, K)
    m = np.arange(desired.shape[-2])
    return m[:, None] == best[..., None, :]
