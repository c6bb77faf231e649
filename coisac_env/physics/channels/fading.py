"""Small-scale Rician fading of the communication links.

The channel of link (m, k) is the paper's line-of-sight channel times a scalar
h = sqrt(K / (K + 1)) e^{j phi} + sqrt(1 / (K + 1)) CN(0, 1), whose power |h|^2 has mean 1:
the scattered part is taken to arrive around the line-of-sight direction (a narrow angular
spread at the BS, the usual assumption for a high UAV seen from a BS), so it scales the link
without changing its beam gains. K may grow with the elevation angle theta of the link
(K_dB linear from ``k_factor_db`` at 0 degrees to ``k_factor_90_db`` at 90 degrees).
"""

from __future__ import annotations

import numpy as np

__all__ = ["k_factor_linear", "rician_normals", "rician_power", "rician_power_from"]


def k_factor_linear(elevation_rad: np.ndarray, k0_db: float, k90_db: float | None) -> np.ndarray:
    """K (linear) of each link from its elevation angle (radians, 0 = horizon)."""
    el = np.asarray(elevation_rad, dtype=float)
    k_db = np.full(el.shape, float(k0_db)) if k90_db is None else k0_db + (k90_db - k0_db) * el / (np.pi / 2)
    return 10.0 ** (k_db / 10.0)


def rician_normals(shape: tuple[int, ...], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The random numbers of one fading draw: two standard normal arrays of ``shape`` (real
    part first, then imaginary part)."""
    return rng.standard_normal(shape), rng.standard_normal(shape)


def rician_power_from(k_factor: np.ndarray, re_normal: np.ndarray, im_normal: np.ndarray) -> np.ndarray:
    """|h|^2 per link from K (linear) and the normals of :func:`rician_normals` (broadcastable)."""
    k = np.asarray(k_factor, dtype=float)
    los = np.sqrt(k / (k + 1.0))
    scatter = np.sqrt(0.5 / (k + 1.0))
    re = los + scatter * re_normal
    im = scatter * im_normal
    return re * re + im * im


def rician_power(k_factor: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One draw of |h|^2 per link (K linear, any shape): mean 1, Rician with that K-factor."""
    k = np.asarray(k_factor, dtype=float)
    return rician_power_from(k, *rician_normals(k.shape, rng))
