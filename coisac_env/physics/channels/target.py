"""Radar target fluctuation (Swerling models) for the sensing SINR.

MODEL.md's target is non-fluctuating (Swerling 0): beta^s = radar_ref_gain / (D_j^2 D_m^2).
A fluctuating target multiplies each echo by an RCS factor rho with mean 1, exponential for a
Rayleigh-distributed amplitude (Swerling I/II, chi-square with 2 degrees of freedom):

* Swerling I: one rho per UAV and slot (scan-to-scan fluctuation: constant over a slot's beam dwells);
* Swerling II: one rho per UAV, slot and beam dwell (pulse-to-pulse at the dwell scale).
"""

from __future__ import annotations

import numpy as np

__all__ = ["rcs_factors"]


def rcs_factors(swerling: int, shape_nk: tuple[int, ...], num_beams: int, rng: np.random.Generator):
    """RCS factors of one draw: None (Swerling 0), (..., N, K) (I) or (..., N, K, B) (II)."""
    if swerling == 0:
        return None
    if swerling == 1:
        return rng.exponential(1.0, size=shape_nk)
    if swerling == 2:
        return rng.exponential(1.0, size=(*shape_nk, num_beams))
    raise ValueError(f"swerling: expected 0, 1 or 2, got {swerling!r}")
