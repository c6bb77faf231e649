"""Imperfect CSI: each BS points its communication beams at its estimate of each UAV's position.

BS m's estimate of UAV k's horizontal position in slot n is q_k[n] + e_mk[n], e ~ N(0, s^2 I_2)
(``channel.csi_error_m`` = s, metres; altitudes known), drawn independently per BS, UAV and
slot. The beamformer w^c_mi = a(estimate_mi) / sqrt(Np) then misses the true direction: the gains
are |h_mk^H w^c_mi|^2 = beta_mk |a_mk^H a(estimate_mi)|^2 / Np
(:func:`coisac_env.physics.comm.channel_gains` with ``beam_traj``); the rates are those of the
true channel. Angle errors follow from the position errors through the geometry.

In the environments (``docs/channels.md``, "In the environments") the BSs also *allocate* on
their estimates: BS m's model of the channel is the paper's at its estimated positions,
:func:`estimated_gains`, and the rates are evaluated on the true (mispointed) gains.
"""

from __future__ import annotations

import numpy as np

from coisac_env._kernel_calls import as_rows
from coisac_env.physics import _kernels
from coisac_env.physics.geometry import direction_cosines, direction_phases
from coisac_env.scenario import Scenario

__all__ = ["estimated_gains", "estimated_positions", "estimated_positions_from"]


def estimated_positions_from(traj: np.ndarray, std_m: float, normals: np.ndarray) -> np.ndarray:
    """(..., N, M, K, 2) estimates traj[..., None, :, :] + std_m * normals, from traj (..., N, K, 2)
    and standard normals broadcastable to (..., N, M, K, 2)."""
    return np.asarray(traj, dtype=float)[..., None, :, :] + std_m * normals


def estimated_positions(traj: np.ndarray, num_bs: int, std_m: float, rng: np.random.Generator) -> np.ndarray:
    """(..., N, M, K, 2) each BS's estimate of every UAV's position, metres, from traj (..., N, K, 2)."""
    traj = np.asarray(traj, dtype=float)
    shape = (*traj.shape[:-2], num_bs, *traj.shape[-2:])
    return estimated_positions_from(traj, std_m, rng.standard_normal(shape))


def estimated_gains(
    estimates: np.ndarray, scenario: Scenario, bs_xy: np.ndarray | None = None, link_gain: np.ndarray | None = None
) -> np.ndarray:
    """The gains each BS believes from its own position estimates (what its allocator sees).

    G^est_mki = beta0 / D(v_m, e_mk)^2 * link_mk * |a(e_mk)^H a(e_mi)|^2 / Np, with e_mk BS m's
    estimate of UAV k: :func:`coisac_env.physics.comm.channel_gains` of the positions e_m. as
    seen from BS m alone (the same compiled loops, so estimates equal to the true positions
    give exactly the perfect-CSI gains). The link factor (fading, 3GPP excess loss) is taken
    as known: the BS measures the received power, only the directions are estimated.

    Args:
        estimates: (..., M, K, 2) metres.
        scenario: the system (array, altitudes, beta0).
        bs_xy: (M, 2) or (..., M, 2) BS positions, metres (default: the scenario's).
        link_gain: optional (..., M, K) power factor on each link.

    Returns:
        (..., M, K, K) linear, as channel_gains' (..., M, K, K).
    """
    est = np.asarray(estimates, dtype=float)
    lead, m, k = est.shape[:-3], est.shape[-3], est.shape[-2]
    bs = np.broadcast_to(scenario.bs_xy if bs_xy is None else np.asarray(bs_xy, dtype=float), (*lead, m, 2))
    # BS m as the only BS of leading row (..., m), seeing its own estimates of the K UAVs
    phi, omega, dist = direction_cosines(est, bs[..., None, :], scenario.altitudes)  # (..., M, 1, K)
    beta = scenario.beta0 / dist**2
    if link_gain is not None:
        beta = beta * np.asarray(link_gain)[..., None, :]
    arr = scenario.array
    phases = direction_phases(phi, omega, arr)  # (8, ..., M, 1, K)
    out = np.empty((*lead, m, k, k))
    _kernels.pair_gain_table(
        as_rows(phases, phases.shape, (8, -1)),
        as_rows(beta, beta.shape, (-1, 1, k)),
        arr.nx,
        arr.ny,
        1.0 / arr.num_elements,
        out.reshape(-1, 1, k, k),
    )
    return out
