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
"""

from __future__ import annotations

import numpy as np

from coisac_env.scenario import ArrayConfig, CodebookConfig, Scenario

__all__ = [
    "slant_distance",
    "direction_cosines",
    "steering_vector",
    "fejer",
    "array_gain",
    "codebook_angles",
    "codebook_cosines",
]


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
        bs_xy: (M, 2) BS positions, metres.
        altitude: (K,) altitudes, metres.

    Returns:
        phi, omega, dist: each (..., N, M, K); phi and omega are dimensionless, dist in metres.
    """
    diff = traj[..., None, :, :] - bs_xy[:, None, :]  # (..., N, M, K, 2)
    dist = np.sqrt(np.einsum("...d,...d->...", diff, diff) + np.asarray(altitude) ** 2)
    return diff[..., 0] / dist, diff[..., 1] / dist, dist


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
