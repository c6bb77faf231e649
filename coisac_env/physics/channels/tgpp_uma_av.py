"""3GPP TR 36.777 (Release 15, "Enhanced LTE support for aerial vehicles"), Annex B, UMa-AV.

The aerial-UE urban-macro model for UE heights 22.5 m < h_UT <= 300 m (Tables B-1 to B-3):

* LoS probability (Table B-1)::

      22.5 m < h_UT <= 100 m:  P_LOS = 1                                      if d_2D <= d1
                               P_LOS = d1 / d_2D + exp(-d_2D / p1) (1 - d1 / d_2D)  otherwise
                               p1 = 4300 log10(h_UT) - 3800,  d1 = max(460 log10(h_UT) - 700, 18)
      100 m < h_UT <= 300 m:   P_LOS = 1

* path loss, dB, f_c in GHz, distances in metres (Table B-2)::

      LoS:   PL = 28.0 + 22 log10(d_3D) + 20 log10(f_c)
      NLoS:  PL = -17.5 + (46 - 7 log10(h_UT)) log10(d_3D) + 20 log10(40 pi f_c / 3)

* shadow fading, log-normal, dB (Table B-3): sigma_LoS = 4.64 exp(-0.0066 h_UT), sigma_NLoS = 6.

CoISAC's system is normalized (beta0 = 1, MODEL.md), so the model enters as an *excess loss
over free space* at the same carrier and distance, PL - FSPL with
FSPL = 20 log10(4 pi d_3D f / c): the link's power gain is beta0 / D^2 times
10^(-(PL - FSPL + X_sigma) / 10). The BSs of the paper sit at ground level; only h_UT and the
distances enter the formulas above in this height range.
"""

from __future__ import annotations

import numpy as np

from coisac_env.errors import InputError

__all__ = [
    "HEIGHT_RANGE_M",
    "los_probability",
    "path_loss_los_db",
    "path_loss_nlos_db",
    "shadowing_std_db",
    "free_space_loss_db",
    "excess_loss_db",
    "excess_loss_from",
    "large_scale_variates",
]

#: h_UT range of the aerial UMa model, metres (lower bound open).
HEIGHT_RANGE_M = (22.5, 300.0)
SPEED_OF_LIGHT = 299_792_458.0


def check_heights(h_ut: np.ndarray) -> None:
    """InputError unless every height is in (22.5, 300] m, the model's range."""
    h = np.asarray(h_ut, dtype=float)
    lo, hi = HEIGHT_RANGE_M
    bad = h[~((h > lo) & (h <= hi))]
    if bad.size:
        raise InputError(
            f"channel.model: 3gpp-uma-av covers UAV altitudes in ({lo:g}, {hi:g}] m, got altitude_m = {bad[0]:g}"
        )


def los_probability(d_2d: np.ndarray, h_ut: np.ndarray) -> np.ndarray:
    """P_LOS of Table B-1 (any broadcastable shapes), heights in (22.5, 300] m."""
    d = np.maximum(np.asarray(d_2d, dtype=float), 1e-9)
    h = np.asarray(h_ut, dtype=float)
    lg = np.log10(h)
    p1 = 4300.0 * lg - 3800.0
    d1 = np.maximum(460.0 * lg - 700.0, 18.0)
    far = d1 / d + np.exp(-d / p1) * (1.0 - d1 / d)
    p = np.where(d <= d1, 1.0, far)
    return np.where(h > 100.0, 1.0, p)


def path_loss_los_db(d_3d: np.ndarray, fc_ghz: float) -> np.ndarray:
    """LoS path loss of Table B-2, dB."""
    return 28.0 + 22.0 * np.log10(d_3d) + 20.0 * np.log10(fc_ghz)


def path_loss_nlos_db(d_3d: np.ndarray, h_ut: np.ndarray, fc_ghz: float) -> np.ndarray:
    """NLoS path loss of Table B-2, dB."""
    return -17.5 + (46.0 - 7.0 * np.log10(h_ut)) * np.log10(d_3d) + 20.0 * np.log10(40.0 * np.pi * fc_ghz / 3.0)


def shadowing_std_db(h_ut: np.ndarray, los: np.ndarray) -> np.ndarray:
    """Shadow-fading standard deviation of Table B-3, dB."""
    return np.where(los, 4.64 * np.exp(-0.0066 * np.asarray(h_ut, dtype=float)), 6.0)


def free_space_loss_db(d_3d: np.ndarray, fc_ghz: float) -> np.ndarray:
    """FSPL = 20 log10(4 pi d f / c), dB (d in metres, f in GHz)."""
    return 20.0 * np.log10(4.0 * np.pi * np.asarray(d_3d, dtype=float) * fc_ghz * 1e9 / SPEED_OF_LIGHT)


def large_scale_variates(
    shape: tuple[int, ...], rng: np.random.Generator, shadowing: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """The random numbers of one draw of ``shape`` links: uniforms in [0, 1) that decide the
    LoS states, then (with ``shadowing``) standard normals of the shadowing, else None."""
    uniform = rng.random(shape)
    return uniform, (rng.standard_normal(shape) if shadowing else None)


def excess_loss_from(
    d_3d: np.ndarray, h_ut: np.ndarray, fc_ghz: float, uniform: np.ndarray, normal: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """The excess loss over free space (dB) and the LoS state of every link from the variates
    of :func:`large_scale_variates` (broadcastable against ``d_3d``): LoS where
    uniform < P_LOS(d_2D, h_UT), shadowing sigma(h_UT, LoS) * normal dB (none if normal is None)."""
    d = np.asarray(d_3d, dtype=float)
    h = np.broadcast_to(np.asarray(h_ut, dtype=float), d.shape)
    check_heights(h)
    d_2d = np.sqrt(np.maximum(d * d - h * h, 0.0))
    los = uniform < los_probability(d_2d, h)
    pl = np.where(los, path_loss_los_db(d, fc_ghz), path_loss_nlos_db(d, h, fc_ghz))
    if normal is not None:
        pl = pl + shadowing_std_db(h, los) * normal
    return pl - free_space_loss_db(d, fc_ghz), los


def excess_loss_db(
    d_3d: np.ndarray, h_ut: np.ndarray, fc_ghz: float, rng: np.random.Generator, shadowing: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """One draw of the excess loss over free space of every link, and its LoS state.

    Args:
        d_3d: (...) BS-to-UAV distances, metres.
        h_ut: heights broadcastable against ``d_3d``, metres, in (22.5, 300].
        fc_ghz: carrier frequency, GHz.
        rng: the generator (LoS states, then shadowing).
        shadowing: add the log-normal shadowing.

    Returns:
        (loss_db, los): each of ``d_3d``'s shape; loss_db = PL - FSPL (+ X_sigma), dB.
    """
    d = np.asarray(d_3d, dtype=float)
    check_heights(np.broadcast_to(np.asarray(h_ut, dtype=float), d.shape))
    return excess_loss_from(d, h_ut, fc_ghz, *large_scale_variates(d.shape, rng, shadowing))
