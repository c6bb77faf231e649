"""Imperfect CSI: each BS points its communication beams at its estimate of each UAV's position.

BS m's estimate of UAV k's horizontal position in slot n is q_k[n] + e_mk[n], e ~ N(0, s^2 I_2)
(``channel.csi_error_m`` = s, metres; altitudes known), drawn independently per BS, UAV and
slot. The beamformer w^c_mi = a(estimate_mi) / sqrt(Np) then misses the true direction: the gains
are |h_mk^H w^c_mi|^2 = beta_mk |a_mk^H a(estimate_mi)|^2 / Np
(:func:`coisac_env.physics.comm.channel_gains` with ``beam_traj``); the rates are those of the
true channel. Angle errors follow from the position errors through the geometry.
"""

from __future__ import annotations

import numpy as np

__all__ = ["estimated_positions"]


def estimated_positions(traj: np.ndarray, num_bs: int, std_m: float, rng: np.random.Generator) -> np.ndarray:
    """(..., N, M, K, 2) each BS's estimate of every UAV's position, metres, from traj (..., N, K, 2)."""
    traj = np.asarray(traj, dtype=float)
    shape = (*traj.shape[:-2], num_bs, *traj.shape[-2:])
    return traj[..., None, :, :] + std_m * rng.standard_normal(shape)
