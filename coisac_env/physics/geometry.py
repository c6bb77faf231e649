"""Geometry: slant distances, direction cosines, UPA steering vectors, the sensing codebook.

Conventions (``../shared/MODEL.md``, "Geometry and arrays"): BS m at (v_mx, v_my, 0), UAV k at
(x_k, y_k, H_k); each BS has a horizontal UPA (boresight +z) whose axes follow global x and y.
All functions take any leading batch axes ``...`` before the slot axis.

Array responses between two directions have a closed form. With u = 2 pi (d / lambda),
a_x(Phi) = [exp(-j u i Phi)]_{i<Nx}, and the Kronecker structure of a = a_x kron a_y,

    |a(Phi1, Omega1)^H a(Phi2, Omega2)|^2 = F_Nx(Phi1 - Phi2) * F_Ny(Omega1 - Omega2),
    F_n(x) = |sum_i exp(j u i x)|^2 = sin^2(n u x / 2) / sin^2(u x / 2)   (the Fejer kernel),

so no steering vector is ever formed on the hot path; :func:`steering_vector` exists for the
gradient formulas of the paper's Section III-C and for tests.

The hot path (:func:`coisac_env.physics.comm.channel_gains`,
:func:`coisac_env.physics.sensing.beam_gains`) evaluates F from per-direction phases instead
of per-pair sines: with h = u (x1 - x2) / 2, sin(h) and sin(n h) follow from the sines and
cosines of u x / 2 and n u x / 2 of each direction by the angle-difference formula
(:func:`axis_phases`, :func:`fejer_from_phases`), so a pair costs multiply-adds only.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from coisac_env._kernel_calls import as_rows, pick
from coisac_env.physics import _kernels
from coisac_env.scenario import ArrayConfig, CodebookConfig, Scenario

__all__ = [
    "slant_distance",
    "direction_cosines",
    "steering_vector",
    "fejer",
    "array_gain",
    "codebook_angles",
    "codebook_cosines",
    "Codebook",
    "SlotGeometry",
    "axis_phases",
    "codebook_directions",
    "slot_geometry",
    "direction_phases",
    "fejer_from_phases",
    "array_gain_from_phases",
    "sine_weights",
    "FEJER_TAYLOR_BELOW",
]

#: Below this |sin h| the phase-based Fejer kernel (:func:`fejer_from_phases`) uses its Taylor
#: form in sin h (see :data:`coisac_env.physics._kernels.FEJER_TAYLOR_BELOW`).
FEJER_TAYLOR_BELOW = _kernels.FEJER_TAYLOR_BELOW


def slant_distance(traj: np.ndarray, bs_xy: np.ndarray, altitude: np.ndarray) -> np.ndarray:
    """BS-to-UAV distances D_mk = sqrt(H_k^2 + ||q_k - v_m||^2).

    Args:
        traj: (..., N, K, 2) UAV horizontal positions, metres.
        bs_xy: (M, 2) BS positions, metres.
        altitude: (K,) UAV altitudes H_k, metres.

    Returns:
        (..., N, M, K) distances, metres.
    """
    diff = traj[..., None, :, :] - bs_xy[:, None, :]  # (..., N, M, K, 2)
    return np.sqrt(np.einsum("...d,...d->...", diff, diff) + np.asarray(altitude) ** 2)


def direction_cosines(
    traj: np.ndarray, bs_xy: np.ndarray, altitude: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Direction cosines Phi_mk = (x_k - v_mx) / D_mk, Omega_mk = (y_k - v_my) / D_mk.

    Args:
        traj: (..., N, K, 2) UAV horizontal positions, metres.
        bs_xy: (M, 2) BS positions, metres, or (..., N, M, 2) (broadcastable against traj's
            leading axes): a BS layout per slot, e.g. one per environment in a batch.
        altitude: (K,) altitudes, metres.

    Returns:
        phi, omega, dist: each (..., N, M, K); phi and omega are dimensionless, dist in metres.
    """
    traj = np.asarray(traj)
    bs_xy = np.asarray(bs_xy)
    lead, k = traj.shape[:-2], traj.shape[-2]
    m = bs_xy.shape[-2]
    shape = (*lead, m, k)
    phi, omega, dist = np.empty(shape), np.empty(shape), np.empty(shape)
    flat = (-1, m, k)
    if bs_xy.ndim == 2:
        bs = as_rows(bs_xy, (m, 2), (1, m, 2))
    else:
        bs = as_rows(bs_xy, (*lead, m, 2), (-1, m, 2))
    _kernels.cosines_table(
        as_rows(traj, traj.shape, (-1, k, 2)),
        bs,
        as_rows(altitude, (k,), (k,)),
        phi.reshape(flat),
        omega.reshape(flat),
        dist.reshape(flat),
    )
    return phi, omega, dist


def steering_vector(phi: np.ndarray, omega: np.ndarray, array: ArrayConfig) -> np.ndarray:
    """UPA steering vectors a(Phi, Omega) = a_x(Phi) kron a_y(Omega).

    a_x[i] = exp(-j 2 pi i d_x Phi / lambda); element index i_x * Ny + i_y (numpy.kron order).

    Args:
        phi, omega: (...) direction cosines.
        array: the array; ||a||^2 = Np = nx * ny.

    Returns:
        (..., Np) complex steering vectors.
    """
    u = 2.0 * np.pi * array.spacing_wavelengths
    ax = np.exp(-1j * u * np.asarray(phi)[..., None] * np.arange(array.nx))  # (..., Nx)
    ay = np.exp(-1j * u * np.asarray(omega)[..., None] * np.arange(array.ny))  # (..., Ny)
    return (ax[..., :, None] * ay[..., None, :]).reshape(*ax.shape[:-1], array.nx * array.ny)


def fejer(x: np.ndarray, n: int, u: float) -> np.ndarray:
    """F_n(x) = |sum_{i<n} exp(j u i x)|^2 = sin^2(n u x / 2) / sin^2(u x / 2), with F_n(0) = n^2.

    Args:
        x: (...) difference of direction cosines.
        n: number of elements along the axis.
        u: 2 pi d / lambda.

    Returns:
        (...) values in [0, n^2].
    """
    half = 0.5 * u * np.asarray(x, dtype=float)
    # F has period pi in h: evaluate it at the offset h' from the nearest lobe peak, so that
    # next to a grating lobe sin(h') keeps its relative precision.
    wrapped = half - np.pi * np.round(half / np.pi)
    s = np.sin(wrapped)
    small = np.abs(s) < 1e-6
    # Near a grating/main lobe use the Taylor form (sin(n h)/sin(h))^2 ~ n^2 (1 - (n^2-1) h'^2/3)
    # in the wrapped offset h' (|h'| tiny there), avoiding 0/0.
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (np.sin(n * wrapped) / s) ** 2
    if np.any(small):
        taylor = n * n * (1.0 - (n * n - 1.0) * wrapped**2 / 3.0)
        out = np.where(small, taylor, out)
    return out


def array_gain(
    phi1: np.ndarray, omega1: np.ndarray, phi2: np.ndarray, omega2: np.ndarray, array: ArrayConfig
) -> np.ndarray:
    """|a(Phi1, Omega1)^H a(Phi2, Omega2)|^2 for broadcastable direction cosines; in [0, Np^2]."""
    u = 2.0 * np.pi * array.spacing_wavelengths
    return fejer(np.asarray(phi1) - phi2, array.nx, u) * fejer(np.asarray(omega1) - omega2, array.ny, u)


def codebook_angles(codebook: CodebookConfig) -> tuple[np.ndarray, np.ndarray]:
    """Bin-centre angles of beam b = q * L + l, in radians.

    theta_q = th_min + (q + 1/2)(th_max - th_min)/Q, phi_l = ph_min + (l + 1/2)(ph_max - ph_min)/L.

    Returns:
        theta, phi: each (B,), zenith and azimuth in radians.
    """
    th0, th1 = np.deg2rad(codebook.zenith_deg)
    ph0, ph1 = np.deg2rad(codebook.azimuth_deg)
    theta = th0 + (np.arange(codebook.q) + 0.5) * (th1 - th0) / codebook.q
    phi = ph0 + (np.arange(codebook.l) + 0.5) * (ph1 - ph0) / codebook.l
    return np.repeat(theta, codebook.l), np.tile(phi, codebook.q)


def codebook_cosines(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Direction cosines of the Q*L codebook beams w_b = a(sin th cos ph, sin th sin ph)/sqrt(Np).

    Returns:
        phi_b, omega_b: each (B,), b = q * L + l.
    """
    theta, phi = codebook_angles(scenario.codebook)
    return np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi)


def axis_phases(x: np.ndarray, n: int, u: float) -> np.ndarray:
    """Per-direction phases for :func:`fejer_from_phases`.

    Args:
        x: (...) direction cosines along one array axis.
        n: number of elements along the axis.
        u: 2 pi d / lambda.

    Returns:
        (4, ...) sin(u x / 2), cos(u x / 2), sin(n u x / 2), cos(n u x / 2).
    """
    half = (0.5 * u) * np.asarray(x, dtype=float)
    ang = np.stack([half, n * half])
    return np.stack([np.sin(ang), np.cos(ang)], axis=1).reshape(4, *half.shape)


def direction_phases(phi: np.ndarray, omega: np.ndarray, array: ArrayConfig) -> np.ndarray:
    """(8, ...) :func:`axis_phases` of the x axis (Phi, Nx), then of the y axis (Omega, Ny)."""
    phi, omega = np.asarray(phi), np.asarray(omega)
    shape = phi.shape if phi.shape == omega.shape else np.broadcast_shapes(phi.shape, omega.shape)
    out = np.empty((8, *shape))
    half = np.pi * array.spacing_wavelengths  # u / 2
    _kernels.phases_table(
        as_rows(phi, shape, (-1,)),
        as_rows(omega, shape, (-1,)),
        half,
        half,
        float(array.nx),
        float(array.ny),
        out.reshape(8, -1),
    )
    return out


class Codebook(NamedTuple):
    """The codebook's beam directions, precomputed once per scenario (:func:`codebook_directions`).

    Attributes:
        phi, omega: (B,) direction cosines (:func:`codebook_cosines`).
        phases: (8, B) their :func:`direction_phases`.
        weights: (4, 2, B) the :func:`array_gain_from_phases` contraction weights of ``phases``.
    """

    phi: np.ndarray
    omega: np.ndarray
    phases: np.ndarray
    weights: np.ndarray


def sine_weights(d2: np.ndarray) -> np.ndarray:
    """(4, 2, ...) [cos b, -sin b] for each of the four (sin, cos) pairs of phases d2 (8, ...)."""
    return np.stack([d2[1::2], -d2[0::2]], axis=1)


def codebook_directions(scenario: Scenario) -> Codebook:
    """The :class:`Codebook` of ``scenario`` (cosines and phases of every beam)."""
    phi, omega = codebook_cosines(scenario)
    phases = direction_phases(phi, omega, scenario.array)
    return Codebook(phi, omega, phases, sine_weights(phases))


class SlotGeometry(NamedTuple):
    """Per-slot geometry shared by the comm and the sensing gains (:func:`slot_geometry`).

    Attributes:
        phi, omega, dist: (..., N, M, K) as returned by :func:`direction_cosines`.
        phases: (8, ..., N, M, K) :func:`direction_phases` of (phi, omega).
    """

    phi: np.ndarray
    omega: np.ndarray
    dist: np.ndarray
    phases: np.ndarray


def slot_geometry(traj: np.ndarray, scenario: Scenario, bs_xy: np.ndarray | None = None) -> SlotGeometry:
    """Direction cosines, distances and phases of a trajectory (..., N, K, 2), computed once.

    ``bs_xy``: BS positions other than the scenario's, (M, 2) or (..., N, M, 2) as
    :func:`direction_cosines` takes them (the batched simulator's per-environment layouts).
    """
    bs = scenario.bs_xy if bs_xy is None else bs_xy
    phi, omega, dist = direction_cosines(traj, bs, scenario.altitudes)
    return SlotGeometry(phi, omega, dist, direction_phases(phi, omega, scenario.array))


def fejer_from_phases(p1: np.ndarray, p2: np.ndarray, n: int) -> np.ndarray:
    """F_n(x1 - x2) from :func:`axis_phases` p1 = phases(x1), p2 = phases(x2) (broadcastable).

    sin h = s1 c2 - c1 s2 and sin(n h) = S1 C2 - C1 S2 with h = u (x1 - x2) / 2; F = (sin(n h) /
    sin h)^2, or its Taylor form in sin h where |sin h| < FEJER_TAYLOR_BELOW (next to the main
    and grating lobes: F is pi-periodic in h and depends on sin^2 h only). Agrees with
    :func:`fejer` to about 1e-11 relative, 1e-11 n^2 absolute near nulls
    (tests/unit/test_fast_paths.py).
    """
    return _kernels.fejer_sin_ufunc(p1[0] * p2[1] - p1[1] * p2[0], p1[2] * p2[3] - p1[3] * p2[2], n)


def array_gain_from_phases(
    d1: np.ndarray, d2: np.ndarray, array: ArrayConfig, weights: np.ndarray | None = None, scale: float = 1.0
) -> np.ndarray:
    """|a_1^H a_2|^2 = F_Nx F_Ny between every direction of d1 and every direction of d2.

    Args:
        d1: (8, ...) :func:`direction_phases` of the first directions.
        d2: (8, B) :func:`direction_phases` of the second ones (e.g. a codebook).
        array: the array.
        weights: optional precomputed contraction weights of d2 (:attr:`Codebook.weights`).
        scale: a factor applied to every gain (e.g. 1 / Np for beam gains).

    Returns:
        (..., B): scale times the same numbers as :func:`array_gain` of every pair (to about
        1e-11 relative), computed as (sin(Nx hx) sin(Ny hy) / (sin hx sin hy))^2, each sine by
        the angle-difference formula sin(a - b) = sin a cos b - cos a sin b; where
        |sin hx sin hy| < FEJER_TAYLOR_BELOW each axis is computed as in
        :func:`fejer_from_phases`. One compiled loop (:mod:`coisac_env.physics._kernels`):
        as a numpy expression this is the costliest array of a slot.
    """
    w = sine_weights(d2) if weights is None else weights
    w = as_rows(w, w.shape, w.shape)
    lead = d1.shape[1:]
    flat = as_rows(d1, d1.shape, (8, -1))
    out = np.empty((flat.shape[1], w.shape[2]))
    kernel = pick(_kernels.gain_table, _kernels.gain_table_parallel, out.size, _kernels.PARALLEL_FROM)
    kernel(flat, w, array.nx, array.ny, float(scale), out)
    return out.reshape(*lead, w.shape[2])
