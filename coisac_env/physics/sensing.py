"""Sensing (Phase I): beam gains, radar gains, sensing SINR and the cumulative radar MI.

MODEL.md, "Sensing": every BS sweeps the same Q*L codebook in the same order, receives with
u_{m,b} = w_b, and

    S_mkb        = |a_mk^H w_b|^2                                  (0 .. Np)
    beta^s_jmk   = radar_ref_gain / (D_jk^2 D_mk^2)
    gamma^s_mb   = sum_k beta^s_mmk eta_mb S_mkb^2
                   / (sum_k sum_{j != m} beta^s_jmk eta_jb S_mkb S_jkb + sigma_m^2)
    R^rad        = sum_n delta[n] / (Q L) sum_m sum_b log2(1 + gamma^s_mb[n]).

The sensing SINR is a ratio of linear forms in the powers; :func:`sensing_coefficients`
returns those forms once per trajectory, so the optimizer's surrogates use exactly the same
numbers as the evaluator.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from coisac_env._kernel_calls import as_rows, pick
from coisac_env.physics import _kernels
from coisac_env.physics.channels.expected import scoped_factor
from coisac_env.physics.geometry import (
    Codebook,
    SlotGeometry,
    array_gain_from_phases,
    codebook_directions,
    direction_phases,
    sine_weights,
    slot_geometry,
)
from coisac_env.scenario import Scenario

__all__ = [
    "SensingCoefficients",
    "beam_gains",
    "radar_gains",
    "sensing_coefficients",
    "sensing_sinr",
    "slot_mi",
    "radar_mi",
]


def beam_gains(
    phi: np.ndarray,
    omega: np.ndarray,
    scenario: Scenario,
    codebook: tuple[np.ndarray, np.ndarray] | Codebook | None = None,
    phases: np.ndarray | None = None,
) -> np.ndarray:
    """Codebook beam gains S_mkb = |a_mk^H w_b|^2 = |a_mk^H a_b|^2 / Np.

    Args:
        phi, omega: (..., N, M, K) direction cosines of the UAVs seen from each BS.
        scenario: the system (array and codebook).
        codebook: optional precomputed (phi_b, omega_b), each (B,), or a
            :class:`~coisac_env.physics.geometry.Codebook` (cosines and phases).
        phases: optional (8, ..., N, M, K) :func:`~coisac_env.physics.geometry.direction_phases`
            of (phi, omega).

    Returns:
        (..., N, M, K, B) in [0, Np].
    """
    arr = scenario.array
    d = direction_phases(phi, omega, arr) if phases is None else phases
    if codebook is None:
        codebook = codebook_directions(scenario)
    elif not isinstance(codebook, Codebook):
        phi_b, omega_b = codebook
        beams = direction_phases(phi_b, omega_b, arr)
        return array_gain_from_phases(d, beams, arr, scale=1.0 / arr.num_elements)
    return array_gain_from_phases(d, codebook.phases, arr, codebook.weights, 1.0 / arr.num_elements)


def radar_gains(dist: np.ndarray, radar_ref_gain: float) -> np.ndarray:
    """Bistatic radar gains beta^s_jmk = radar_ref_gain / (D_jk^2 D_mk^2).

    Args:
        dist: (..., N, M, K) BS-to-UAV distances, metres.

    Returns:
        (..., N, J=M, M, K): transmitter j, receiver m, via UAV k.
    """
    inv = 1.0 / dist**2
    return radar_ref_gain * inv[..., :, None, :] * inv[..., None, :, :]


class SensingCoefficients(NamedTuple):
    """Linear forms of the sensing SINR in the sensing powers eta^s (W).

    Attributes:
        signal: (..., N, M, B) a_mb = sum_k beta^s_mmk S_mkb^2; numerator = a_mb * eta_mb.
        cross: (..., N, M, J, B) c_mjb = sum_k beta^s_jmk S_mkb S_jkb for j != m (zero on j = m);
            interference at receiver m = sum_j c_mjb * eta_jb.
        noise_w: sigma_m^2, W.
    """

    signal: np.ndarray
    cross: np.ndarray
    noise_w: float


def sensing_coefficients(
    traj: np.ndarray,
    scenario: Scenario,
    codebook: tuple[np.ndarray, np.ndarray] | Codebook | None = None,
    geometry: SlotGeometry | None = None,
    out: SensingCoefficients | None = None,
    leg_gain: np.ndarray | None = None,
    target_gain: np.ndarray | None = None,
) -> SensingCoefficients:
    """The coefficients of every sensing SINR for a trajectory (..., N, K, 2).

    Args:
        traj: (..., N, K, 2) UAV positions, metres.
        scenario: the system.
        codebook: optional precomputed codebook (as :func:`beam_gains` takes it).
        geometry: optional :func:`~coisac_env.physics.geometry.slot_geometry` of ``traj``.
        out: optional coefficients of the result's shapes (C-contiguous float64), written in
            place and returned: the environments reuse one per batch, since fresh arrays of a
            few MB cost page faults on every step.
        leg_gain: optional (..., N, M, K) power factor on each radar leg BS m <-> UAV k (a
            channel model's draw): beta^s_jmk becomes beta^s_jmk leg_jk leg_mk.
        target_gain: optional RCS factor rho of each UAV (a Swerling draw): (..., N, K), the
            same over the slot's beams, or (..., N, K, B), one per beam dwell; beta^s_jmk
            becomes rho_k beta^s_jmk. None for both: MODEL.md's model (inside
            :func:`~coisac_env.physics.channels.expected.planning_channel`, ``leg_gain`` defaults
            to the expected factors of its model).
    """
    geo = slot_geometry(traj, scenario) if geometry is None else geometry
    if codebook is None:
        codebook = codebook_directions(scenario)
    elif not isinstance(codebook, Codebook):
        phases = direction_phases(codebook[0], codebook[1], scenario.array)
        codebook = Codebook(codebook[0], codebook[1], phases, sine_weights(phases))
    # cross[m, j, b] = sum_k beta^s_jmk S_mkb S_jkb = g sum_k t_mkb t_jkb, t_mkb = S_mkb / D_mk^2,
    # in one compiled loop over slots with the gains of beam_gains (the same formula)
    lead = geo.dist.shape[:-2]
    m, k = geo.dist.shape[-2:]
    arr = scenario.array
    inv_d2 = 1.0 / (geo.dist * geo.dist)
    if leg_gain is None:  # inside an optimizer's planning_channel scope: the average model's factors
        leg_gain = scoped_factor(geo.dist, scenario)
    # beta^s_jmk = g inv_jk inv_mk: a per-leg factor scales inv, a per-UAV one its square root
    if leg_gain is not None:
        inv_d2 = inv_d2 * leg_gain
    b = codebook.weights.shape[-1]
    if target_gain is not None and np.ndim(target_gain) == inv_d2.ndim:  # one rho per beam dwell
        return _per_beam_coefficients(geo, inv_d2, np.asarray(target_gain), codebook, scenario)
    if target_gain is not None:
        inv_d2 = inv_d2 * np.sqrt(target_gain)[..., None, :]
    inv_d2 = inv_d2.reshape(-1, m, k)
    if out is None:
        signal, cross = np.empty((len(inv_d2), m, b)), np.empty((len(inv_d2), m, m, b))
    else:
        signal, cross = out.signal.reshape(-1, m, b), out.cross.reshape(-1, m, m, b)
    kernel = pick(
        _kernels.coefficient_table, _kernels.coefficient_table_parallel, inv_d2.size * b, _kernels.PARALLEL_FROM
    )
    kernel(
        as_rows(geo.phases, geo.phases.shape, (8, -1)),
        inv_d2,
        as_rows(codebook.weights, codebook.weights.shape, codebook.weights.shape),
        arr.nx,
        arr.ny,
        1.0 / arr.num_elements,
        scenario.radar_ref_gain,
        signal,
        cross,
    )
    return SensingCoefficients(
        signal=signal.reshape(*lead, m, b), cross=cross.reshape(*lead, m, m, b), noise_w=scenario.noise_bs_w
    )


def _per_beam_coefficients(
    geo: SlotGeometry, inv_d2: np.ndarray, rho: np.ndarray, codebook: Codebook, scenario: Scenario
) -> SensingCoefficients:
    """The coefficients with an RCS factor per UAV and beam dwell, rho (..., N, K, B).

    signal_mb = g sum_k rho_kb t_mkb^2, cross_mjb = g sum_k rho_kb t_mkb t_jkb (j != m), with
    t_mkb = S_mkb inv_mk: the compiled kernel's sums, each term weighted by its own rho.
    """
    s = beam_gains(geo.phi, geo.omega, scenario, codebook, phases=geo.phases)  # (..., N, M, K, B)
    t = s * inv_d2[..., None]
    g = scenario.radar_ref_gain
    weighted = t * rho[..., None, :, :]  # (..., N, M, K, B)
    signal = g * np.einsum("...mkb,...mkb->...mb", weighted, t)
    cross = g * np.einsum("...mkb,...jkb->...mjb", weighted, t)
    m = cross.shape[-2]
    cross[..., np.arange(m), np.arange(m), :] = 0.0
    return SensingCoefficients(signal=signal, cross=cross, noise_w=scenario.noise_bs_w)


def sensing_sinr(coef: SensingCoefficients, sensing_power: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Sensing SINR gamma^s (..., N, M, B) for sensing powers eta^s (..., N, M, B), W.

    gamma^s_mb = signal_mb eta_mb / (sum_j cross_mjb eta_jb + sigma_m^2); the leading axes of
    the coefficients and the powers broadcast. One compiled loop (:mod:`coisac_env.physics._kernels`).
    ``out``: an optional C-contiguous float64 array of the result's shape, written and returned.
    """
    power = np.asarray(sensing_power)
    signal, cross = coef.signal, coef.cross
    m, b = signal.shape[-2:]
    lead = signal.shape[:-2]
    if power.shape[:-2] != lead or cross.shape[:-3] != lead:
        lead = np.broadcast_shapes(lead, cross.shape[:-3], power.shape[:-2])
    if out is None:
        out = np.empty((*lead, m, b))
    kernel = pick(
        _kernels.sensing_sinr_table, _kernels.sensing_sinr_table_parallel, out.size * m, _kernels.PARALLEL_FROM
    )
    kernel(
        as_rows(signal, (*lead, m, b), (-1, m, b)),
        as_rows(cross, (*lead, m, m, b), (-1, m, m, b)),
        as_rows(power, (*lead, m, b), (-1, m, b)),
        float(coef.noise_w),
        out.reshape(-1, m, b),
    )
    return out


def slot_mi(sinr: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Radar MI collected in each slot: delta[n]/(Q L) sum_m sum_b log2(1 + gamma^s_mb[n]).

    Args:
        sinr: (..., N, M, B) sensing SINRs.
        delta: (..., N).

    Returns:
        (..., N) bits.
    """
    num_beams = sinr.shape[-1]
    bits = 1.0 + sinr
    np.log2(bits, out=bits)
    return np.asarray(delta) / num_beams * bits.sum(axis=(-2, -1))


def radar_mi(sinr: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Cumulative radar MI R^rad (...,) in bits."""
    return slot_mi(sinr, delta).sum(axis=-1)
