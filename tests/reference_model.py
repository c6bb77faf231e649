"""An independent, brute-force implementation of ``MODEL.md`` for the tests.

Everything here is written from MODEL.md alone, with plain Python loops over the paper's sums
(slots n, BSs m and j, UAVs k and i, beams b) and explicit steering vectors built with
``numpy.kron``. It deliberately does not import :mod:`coisac_env.physics`: only the
:class:`~coisac_env.scenario.Scenario` is read, for its parameters. It is slow (pure Python) and
meant for small scenarios, plus one paper-size check in the benchmark.

Conventions (MODEL.md):

- a_x[i] = exp(-j 2 pi i d Phi / lambda), i = 0..Nx-1; a = kron(a_x, a_y) (element i_x*Ny + i_y).
- Phi_mk = (x_k - v_mx) / D_mk, Omega_mk = (y_k - v_my) / D_mk, D_mk = sqrt(H_k^2 + |q_k - v_m|^2).
- MRT: w^c_mk = a_mk / sqrt(Np); codebook w_b = a(sin th_q cos ph_l, sin th_q sin ph_l) / sqrt(Np),
  bin centres th_q = th_min + (q + 1/2)(th_max - th_min)/Q (likewise ph_l), b = q L + l.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "POS_TOL_M",
    "REL_TOL",
    "codebook_angles_deg",
    "codebook_beams",
    "cosines",
    "fejer_sum",
    "noise_w",
    "reference_constraints",
    "reference_evaluate",
    "steering",
    "steering_1d",
    "violation_keys",
]

REL_TOL = 1e-6
POS_TOL_M = 1e-6


def noise_w(dbm: float) -> float:
    """sigma^2 in W from dBm: 10^((dBm - 30) / 10)."""
    return 10.0 ** ((dbm - 30.0) / 10.0)


def steering_1d(cosine: float, n: int, spacing_m: float, wavelength_m: float) -> np.ndarray:
    """[exp(-j 2 pi i d cosine / lambda) for i in 0..n-1]."""
    return np.array([np.exp(-1j * 2.0 * np.pi * i * spacing_m * cosine / wavelength_m) for i in range(n)])


def steering(phi: float, omega: float, array: Any) -> np.ndarray:
    """a(Phi, Omega) = kron(a_x(Phi), a_y(Omega)) for an ``ArrayConfig``-like object."""
    ax = steering_1d(phi, array.nx, array.spacing_m, array.wavelength_m)
    ay = steering_1d(omega, array.ny, array.spacing_m, array.wavelength_m)
    return np.kron(ax, ay)


def fejer_sum(x: float, n: int, u: float) -> float:
    """|sum_{i<n} exp(j u i x)|^2 by explicit summation."""
    total = 0j
    for i in range(n):
        total += complex(math.cos(u * i * x), math.sin(u * i * x))
    return abs(total) ** 2


def cosines(scenario: Any, pos: Any, k: int, m: int) -> tuple[float, float, float]:
    """(Phi_mk, Omega_mk, D_mk) for UAV k at horizontal position ``pos`` seen from BS m."""
    x, y = float(pos[0]), float(pos[1])
    vx, vy = scenario.bs_positions_m[m]
    h = scenario.altitude_m[k]
    dist = math.sqrt(h * h + (x - vx) ** 2 + (y - vy) ** 2)
    return (x - vx) / dist, (y - vy) / dist, dist


def codebook_angles_deg(scenario: Any) -> list[tuple[float, float]]:
    """[(theta_q, phi_l) in degrees for b = q * L + l], the bin centres."""
    cb = scenario.codebook
    (th0, th1), (ph0, ph1) = cb.zenith_deg, cb.azimuth_deg
    out = []
    for q in range(cb.q):
        for l in range(cb.l):
            out.append((th0 + (q + 0.5) * (th1 - th0) / cb.q, ph0 + (l + 0.5) * (ph1 - ph0) / cb.l))
    return out


def codebook_beams(scenario: Any) -> list[np.ndarray]:
    """The unit-norm codebook beams w_b, b = q * L + l."""
    np_ = scenario.array.nx * scenario.array.ny
    beams = []
    for theta_deg, phi_deg in codebook_angles_deg(scenario):
        th, ph = math.radians(theta_deg), math.radians(phi_deg)
        beams.append(
            steering(math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), scenario.array) / math.sqrt(np_)
        )
    return beams


def _sensing_eta(scenario: Any, sensing_power: Any, n: int, m: int, b: int) -> float:
    sp = np.asarray(sensing_power, dtype=float)
    if sp.ndim == 3:  # (N, M, B)
        return float(sp[n, m, b])
    big_l = scenario.codebook.l
    return float(sp[n, m, b // big_l, b % big_l])


def reference_constraints(
    scenario: Any, traj: Any, delta: Any, comm_power: Any, sensing_power: Any, mi_bits: float
) -> dict[tuple, float]:
    """Every violated constraint of (P1): {(constraint, slot, uav | (i, j) | bs | None): amount}."""
    sc = scenario
    n_slots, n_uavs, n_bs = sc.num_slots, len(sc.start_m), len(sc.bs_positions_m)
    beams = sc.codebook.q * sc.codebook.l
    out: dict[tuple, float] = {}
    for name, n, target in (("start", 0, sc.start_m), ("end", n_slots - 1, sc.end_m)):
        for k in range(n_uavs):
            err = math.hypot(float(traj[n][k][0]) - target[k][0], float(traj[n][k][1]) - target[k][1])
            if err > POS_TOL_M:
                out[(name, n, k)] = err
    cap = sc.v_max_mps * sc.duration_s / n_slots
    for n in range(n_slots - 1):
        for k in range(n_uavs):
            step = math.hypot(
                float(traj[n + 1][k][0]) - float(traj[n][k][0]), float(traj[n + 1][k][1]) - float(traj[n][k][1])
            )
            if step > cap * (1 + REL_TOL) + POS_TOL_M:
                out[("speed", n, k)] = step - cap
    for n in range(n_slots):
        for i in range(n_uavs):
            for j in range(i + 1, n_uavs):
                dx = float(traj[n][j][0]) - float(traj[n][i][0])
                dy = float(traj[n][j][1]) - float(traj[n][i][1])
                dh = sc.altitude_m[j] - sc.altitude_m[i]
                dist = math.sqrt(dx * dx + dy * dy + dh * dh)
                if dist < sc.d_min_m * (1 - REL_TOL) - POS_TOL_M:
                    out[("separation", n, (i, j))] = sc.d_min_m - dist
    for n in range(n_slots):
        for m in range(n_bs):
            load = sum(float(comm_power[n][m][k]) for k in range(n_uavs))
            if load > sc.p_comm_max_w * (1 + REL_TOL):
                out[("comm_power", n, m)] = load - sc.p_comm_max_w
    for n in range(n_slots):
        for m in range(n_bs):
            total = sum(_sensing_eta(sc, sensing_power, n, m, b) for b in range(beams))
            energy = max(float(delta[n]), 0.0) * total  # delta[n] tau/(QL) sum_b eta, in units of tau/(QL)
            cap_e = beams * sc.p_sense_max_w
            if energy > cap_e * (1 + REL_TOL):
                out[("sensing_energy", n, m)] = (energy - cap_e) / beams
    for n in range(n_slots):
        d = float(delta[n])
        if d < -REL_TOL:
            out[("delta", n, None)] = -d
        elif d > 1 + REL_TOL:
            out[("delta", n, None)] = d - 1.0
    if mi_bits < sc.mi_min_bits * (1 - REL_TOL):
        out[("radar_mi", None, None)] = sc.mi_min_bits - mi_bits
    return out


def reference_evaluate(scenario: Any, traj: Any, delta: Any, comm_power: Any, sensing_power: Any) -> dict[str, Any]:
    """Brute-force sum rate, radar MI, per-slot / per-UAV rates, SINRs and violations.

    Args:
        scenario: a Scenario (only its parameters are read).
        traj: [N][K][2] metres.
        delta: [N].
        comm_power: [N][M][K] W.
        sensing_power: [N][M][Q][L] (or [N][M][B]) W.

    Returns:
        dict with sum_rate, radar_mi, rate_per_slot [N], rate_per_uav [N][K], mi_per_slot [N],
        comm_sinr [N][K], sensing_sinr [N][M][B], gains [N][M][K][K] (|h_mk^H w_mi|^2),
        beam_gains [N][M][K][B] (S_mkb), distances [N][M][K], feasible, violations (a set of
        (constraint, slot, uav | (i, j) | bs | None)) and violation_amounts (that dict's amounts).
    """
    sc = scenario
    n_slots, n_uavs, n_bs = sc.num_slots, len(sc.start_m), len(sc.bs_positions_m)
    big_q, big_l = sc.codebook.q, sc.codebook.l
    beams_n = big_q * big_l
    np_ = sc.array.nx * sc.array.ny
    sigma_uav, sigma_bs = noise_w(sc.noise_uav_dbm), noise_w(sc.noise_bs_dbm)

    # Steering vectors and distances of every (n, m, k).
    a = np.empty((n_slots, n_bs, n_uavs, np_), dtype=complex)
    dist = np.empty((n_slots, n_bs, n_uavs))
    for n in range(n_slots):
        for m in range(n_bs):
            for k in range(n_uavs):
                phi, omega, d = cosines(sc, traj[n][k], k, m)
                a[n, m, k] = steering(phi, omega, sc.array)
                dist[n, m, k] = d

    # Communication: MRT beams, gains, noncoherent SINR, rates.
    gains = np.zeros((n_slots, n_bs, n_uavs, n_uavs))
    sinr_c = np.zeros((n_slots, n_uavs))
    rate_uav = np.zeros((n_slots, n_uavs))
    for n in range(n_slots):
        for m in range(n_bs):
            for k in range(n_uavs):
                beta = sc.beta0 / dist[n, m, k] ** 2
                for i in range(n_uavs):
                    w = a[n, m, i] / math.sqrt(np_)
                    h_herm_w = math.sqrt(beta) * np.vdot(a[n, m, k], w)  # h^H w = sqrt(beta) a^H w
                    gains[n, m, k, i] = abs(h_herm_w) ** 2
        for k in range(n_uavs):
            num = 0.0
            den = sigma_uav
            for m in range(n_bs):
                num += float(comm_power[n][m][k]) * gains[n, m, k, k]
                for i in range(n_uavs):
                    if i != k:
                        den += float(comm_power[n][m][i]) * gains[n, m, k, i]
            sinr_c[n, k] = num / den
            rate_uav[n, k] = (1.0 - float(delta[n])) * math.log2(1.0 + sinr_c[n, k])

    # Sensing: codebook beam gains, bistatic radar gains, SINR, MI.
    beams = codebook_beams(sc)
    s = np.zeros((n_slots, n_bs, n_uavs, beams_n))
    for n in range(n_slots):
        for m in range(n_bs):
            for k in range(n_uavs):
                for b in range(beams_n):
                    s[n, m, k, b] = abs(np.vdot(a[n, m, k], beams[b])) ** 2
    sinr_s = np.zeros((n_slots, n_bs, beams_n))
    mi_slot = np.zeros(n_slots)
    for n in range(n_slots):
        total = 0.0
        for m in range(n_bs):
            for b in range(beams_n):
                num = 0.0
                den = sigma_bs
                for k in range(n_uavs):
                    beta_mmk = sc.radar_ref_gain / (dist[n, m, k] ** 2 * dist[n, m, k] ** 2)
                    num += beta_mmk * _sensing_eta(sc, sensing_power, n, m, b) * s[n, m, k, b] ** 2
                    for j in range(n_bs):
                        if j != m:
                            beta_jmk = sc.radar_ref_gain / (dist[n, j, k] ** 2 * dist[n, m, k] ** 2)
                            eta_jb = _sensing_eta(sc, sensing_power, n, j, b)
                            den += beta_jmk * eta_jb * s[n, m, k, b] * s[n, j, k, b]
                sinr_s[n, m, b] = num / den
                total += math.log2(1.0 + sinr_s[n, m, b])
        mi_slot[n] = float(delta[n]) / beams_n * total

    mi = float(sum(mi_slot))
    viol = reference_constraints(sc, traj, delta, comm_power, sensing_power, mi)
    rate_slot = np.array([sum(rate_uav[n]) for n in range(n_slots)])
    return {
        "sum_rate": float(sum(rate_slot)),
        "radar_mi": mi,
        "rate_per_slot": rate_slot,
        "rate_per_uav": rate_uav,
        "mi_per_slot": mi_slot,
        "comm_sinr": sinr_c,
        "sensing_sinr": sinr_s,
        "gains": gains,
        "beam_gains": s,
        "distances": dist,
        "feasible": not viol,
        "violations": set(viol),
        "violation_amounts": viol,
    }


def violation_keys(violations: Any) -> dict[tuple, float]:
    """Key the toolkit's violations (objects or dicts) like :func:`reference_constraints`."""
    out = {}
    for v in violations:
        get = v.get if isinstance(v, dict) else (lambda name, v=v: getattr(v, name))
        uav, bs = get("uav"), get("bs")
        who = tuple(uav) if isinstance(uav, (list, tuple)) else (uav if uav is not None else bs)
        out[(get("constraint"), get("slot"), who)] = float(get("amount"))
    return out
