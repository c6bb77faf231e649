"""Analytic trajectory gradients of the paper's Section III-C, for any (unequal) altitudes.

With Dbar_mk = ||(x_k - v_mx, y_k - v_my, H_k)||, the direction cosines Phi = (x - v_x)/D and
Omega = (y - v_y)/D have

    dPhi/dx   = ((y - v_y)^2 + H_k^2) / D^3      dPhi/dy   = -(x - v_x)(y - v_y) / D^3
    dOmega/dx = -(x - v_x)(y - v_y) / D^3        dOmega/dy = ((x - v_x)^2 + H_k^2) / D^3

(the paper writes these with H; here H_k is kept, as its unequal-altitude remark says).
The steering-vector derivative follows the chain rule through a = a_x kron a_y, and the
directional gain g_{m,k,i}(q_k) = |a_mk(q_k)^H w_mi|^2 with a fixed beamformer w_mi has

    dg/dq_d = 2 Re{ (da/dq_d)^H w w^H a }.

:func:`directional_gain_gradient` evaluates that formula literally (steering vectors, for
reference and tests); :func:`directional_gain_and_grad` gives the same numbers in closed form
through the Fejer kernel and is what the optimizer uses.
"""

from __future__ import annotations

import numpy as np

from coisac_env.physics.channels.expected import scoped_factor
from coisac_env.physics.geometry import codebook_cosines, direction_cosines, fejer, slant_distance, steering_vector
from coisac_env.scenario import ArrayConfig, Scenario

__all__ = [
    "direction_cosine_jacobian",
    "steering_vector_jacobian",
    "directional_gain_gradient",
    "fejer_derivative",
    "directional_gain_and_grad",
    "mrt_directional_gain_and_grad",
    "mrt_gain_and_grad",
    "radar_terms_and_grad",
]


def direction_cosine_jacobian(traj: np.ndarray, bs_xy: np.ndarray, altitude: np.ndarray) -> np.ndarray:
    """d(Phi, Omega)/d(x, y) of every BS-UAV pair.

    Args:
        traj: (..., N, K, 2) positions, metres.
        bs_xy: (M, 2); altitude: (K,).

    Returns:
        (..., N, M, K, 2, 2) with [..., 0, :] = (dPhi/dx, dPhi/dy) and
        [..., 1, :] = (dOmega/dx, dOmega/dy), in 1/m.
    """
    diff = traj[..., None, :, :] - bs_xy[:, None, :]
    dx, dy = diff[..., 0], diff[..., 1]
    h2 = np.asarray(altitude, dtype=float) ** 2
    d2 = dx**2 + dy**2 + h2
    d3 = d2 * np.sqrt(d2)
    jac = np.empty((*dx.shape, 2, 2))
    jac[..., 0, 0] = (dy**2 + h2) / d3
    jac[..., 0, 1] = -dx * dy / d3
    jac[..., 1, 0] = -dx * dy / d3
    jac[..., 1, 1] = (dx**2 + h2) / d3
    return jac


def steering_vector_jacobian(traj: np.ndarray, scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Steering vectors and their derivatives in the UAV's x and y.

    da/dq_d = (da_x/dPhi dPhi/dq_d) kron a_y + a_x kron (da_y/dOmega dOmega/dq_d), with
    da_x/dPhi[i] = -j 2 pi i d/lambda a_x[i] (likewise a_y).

    Returns:
        a: (..., N, M, K, Np) complex; da: (..., N, M, K, Np, 2) complex, per metre.
    """
    arr = scenario.array
    phi, omega, _ = direction_cosines(traj, scenario.bs_xy, scenario.altitudes)
    jac = direction_cosine_jacobian(traj, scenario.bs_xy, scenario.altitudes)
    u = 2.0 * np.pi * arr.spacing_wavelengths
    ix, iy = np.arange(arr.nx), np.arange(arr.ny)
    ax = np.exp(-1j * u * phi[..., None] * ix)  # (..., Nx)
    ay = np.exp(-1j * u * omega[..., None] * iy)  # (..., Ny)
    dax = -1j * u * ix * ax  # d a_x / d Phi
    day = -1j * u * iy * ay  # d a_y / d Omega
    a = (ax[..., :, None] * ay[..., None, :]).reshape(*phi.shape, -1)
    da = np.empty((*a.shape, 2), dtype=complex)
    for d in range(2):
        term_x = (dax * jac[..., 0, d, None])[..., :, None] * ay[..., None, :]
        term_y = ax[..., :, None] * (day * jac[..., 1, d, None])[..., None, :]
        da[..., d] = (term_x + term_y).reshape(a.shape)
    return a, da


def directional_gain_gradient(
    traj: np.ndarray, ref_traj: np.ndarray, scenario: Scenario
) -> tuple[np.ndarray, np.ndarray]:
    """g_{m,k,i} and its gradient in q_k, literally as the paper writes them.

    The beamformers w^c_mi = a_mi(ref_traj) / sqrt(Np) are fixed at ``ref_traj``; g is
    evaluated at ``traj``.

    Args:
        traj, ref_traj: (..., N, K, 2) metres.

    Returns:
        g: (..., N, M, K, I=K) dimensionless; grad: (..., N, M, K, I, 2) per metre
        (derivative in q_k of g_{m,k,i}).
    """
    a, da = steering_vector_jacobian(traj, scenario)
    phi_w, omega_w, _ = direction_cosines(ref_traj, scenario.bs_xy, scenario.altitudes)
    w = steering_vector(phi_w, omega_w, scenario.array) / np.sqrt(scenario.array.num_elements)
    inner = np.einsum("...kp,...ip->...ki", a.conj(), w)  # a_mk^H w_mi, (..., N, M, K, I)
    g = np.abs(inner) ** 2
    # 2 Re{ (da/dq)^H w  w^H a } = 2 Re{ conj(da^H w) ... } arranged per (k, i, d)
    dinner = np.einsum("...kpd,...ip->...kid", da.conj(), w)  # (da_mk/dq)^H w_mi
    grad = 2.0 * np.real(dinner * np.conj(inner)[..., None])
    return g, grad


def fejer_derivative(x: np.ndarray, n: int, u: float) -> np.ndarray:
    """dF_n/dx for F_n(x) = sin^2(n h)/sin^2(h), h = u x / 2.

    dF/dx = u (sin(n h)/sin h) (n cos(n h) sin h - sin(n h) cos h) / sin^2 h, and 0 at the
    lobe peaks (sin h = 0), where F has a maximum.
    """
    half = 0.5 * u * np.asarray(x, dtype=float)
    # dF/dh has period pi in h: evaluate it at the offset from the nearest lobe peak, so that
    # next to a grating lobe the cancelling numerator is not swamped by the rounding of sin(h).
    wrapped = half - np.pi * np.round(half / np.pi)
    s, c = np.sin(wrapped), np.cos(wrapped)
    sn, cn = np.sin(n * wrapped), np.cos(n * wrapped)
    small = np.abs(s) < 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        out = u * sn * (n * cn * s - sn * c) / s**3
    if np.any(small):
        # F ~ n^2 (1 - (n^2 - 1) h'^2 / 3)  =>  dF/dx ~ -n^2 (n^2 - 1) u h' / 3
        out = np.where(small, -n * n * (n * n - 1.0) * u * wrapped / 3.0, out)
    return out


def directional_gain_and_grad(
    phi: np.ndarray,
    omega: np.ndarray,
    jac: np.ndarray,
    phi_w: np.ndarray,
    omega_w: np.ndarray,
    array: ArrayConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """g = |a(Phi, Omega)^H w|^2 for steering-type beams w = a(Phi_w, Omega_w)/sqrt(Np), and dg/dq.

    Closed form of :func:`directional_gain_gradient`: g = F_Nx(Phi - Phi_w) F_Ny(Omega - Omega_w)/Np.

    Args:
        phi, omega: (...) the UAV's direction cosines (broadcast against the beams).
        jac: (..., 2, 2) d(Phi, Omega)/d(x, y) from :func:`direction_cosine_jacobian`,
            broadcastable with ``phi`` on the leading axes.
        phi_w, omega_w: (...) beam direction cosines, broadcastable with ``phi``.
        array: the array.

    Returns:
        g: broadcast shape; grad: broadcast shape + (2,), per metre.
    """
    u = 2.0 * np.pi * array.spacing_wavelengths
    np_ = array.num_elements
    dphi, domega = phi - phi_w, omega - omega_w
    fx, fy = fejer(dphi, array.nx, u), fejer(domega, array.ny, u)
    dfx, dfy = fejer_derivative(dphi, array.nx, u), fejer_derivative(domega, array.ny, u)
    g = fx * fy / np_
    dg_dphi = (dfx * fy / np_)[..., None]
    dg_domega = (fx * dfy / np_)[..., None]
    grad = dg_dphi * jac[..., 0, :] + dg_domega * jac[..., 1, :]
    return g, grad


# --- additions for the optimizer's trajectory block (issue 3) ---------------------------------
def mrt_directional_gain_and_grad(traj: np.ndarray, scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directional MRT gains g_mki = |a_mk^H a_mi|^2 / Np and their gradients in q_k and q_i.

    Args:
        traj: (..., N, K, 2) metres.
        scenario: the system.

    Returns:
        g: (..., N, M, K, I) in [0, Np]; dg_own: (..., N, M, K, I, 2), dg/dq_k (receiver);
        dg_beam: (..., N, M, K, I, 2), dg/dq_i (the UAV beam i follows), per metre.
    """
    phi, omega, _ = direction_cosines(traj, scenario.bs_xy, scenario.altitudes)
    jac = direction_cosine_jacobian(traj, scenario.bs_xy, scenario.altitudes)  # (..., N, M, K, 2, 2)
    arr = scenario.array
    # receiver k (axis -2), beam toward i (axis -1)
    g, dg_own = directional_gain_and_grad(
        phi[..., :, None], omega[..., :, None], jac[..., :, None, :, :], phi[..., None, :], omega[..., None, :], arr
    )
    # exchange roles: the same g seen as a function of q_i (the Fejer kernel is even)
    _, dg_beam = directional_gain_and_grad(
        phi[..., None, :], omega[..., None, :], jac[..., None, :, :, :], phi[..., :, None], omega[..., :, None], arr
    )
    return g, dg_own, dg_beam


def mrt_gain_and_grad(traj: np.ndarray, scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MRT channel gains G_mki = beta_mk g_mki and their gradients in both UAVs' positions.

    With MRT toward every UAV's own position (MODEL.md), g_mki = |a_mk^H a_mi|^2 / Np depends on
    q_k (through a_mk) and on q_i (through the beam w_mi = a_mi / sqrt(Np)); it is symmetric in
    the two directions (the Fejer kernel is even), so the q_i-derivative is the q_k-derivative
    with the roles exchanged. The path gain beta_mk = beta0 / D_mk^2 depends on q_k only.

    Args:
        traj: (..., N, K, 2) metres.
        scenario: the system.

    Returns:
        gains: (..., N, M, K, I=K), equal to :func:`coisac_env.physics.comm.channel_gains`;
        d_own: (..., N, M, K, I, 2), dG_mki / dq_k (the receiving UAV), per metre;
        d_beam: (..., N, M, K, I, 2), dG_mki / dq_i (the UAV the beam follows), per metre.
        On the diagonal i = k the beam follows the receiver: g_mkk = Np, and d_own + d_beam is
        the total derivative of beta_mk Np (use ``d_own`` alone off the diagonal only).
    """
    g, dg_own, dg_beam = mrt_directional_gain_and_grad(traj, scenario)
    dist = slant_distance(traj, scenario.bs_xy, scenario.altitudes)
    diff = traj[..., None, :, :] - scenario.bs_xy[:, None, :]  # (..., N, M, K, 2)
    beta = scenario.beta0 / dist**2
    dbeta = -2.0 * beta[..., None] * diff / dist[..., None] ** 2  # (..., N, M, K, 2)
    gains = beta[..., None] * g
    d_own = beta[..., None, None] * dg_own + dbeta[..., :, None, :] * g[..., None]
    d_beam = beta[..., None, None] * dg_beam
    return gains, d_own, d_beam


def radar_terms_and_grad(traj: np.ndarray, scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Per-UAV terms of the sensing coefficients and their gradients in that UAV's position.

    X_mjb = sum_k T_mjbk with T_mjbk = beta^s_jmk S_mkb S_jkb (transmitter j, receiver m,
    beam b, via UAV k), so that :func:`coisac_env.physics.sensing.sensing_coefficients` has
    signal_mb = X_mmb and cross_mjb = X_mjb (j != m). T_mjbk depends on q_k only.

    Args:
        traj: (..., N, K, 2) metres.
        scenario: the system.

    Inside :func:`~coisac_env.physics.channels.expected.planning_channel` the terms carry the
    expected leg factors at ``traj`` (as ``sensing_coefficients`` does) and the gradients treat
    them as constants (frozen at the SCA point: the factors' own slope is left out).

    Returns:
        terms: (..., N, M, J, B, K); grad: (..., N, M, J, B, K, 2), dT_mjbk / dq_k per metre.
    """
    phi, omega, dist = direction_cosines(traj, scenario.bs_xy, scenario.altitudes)
    jac = direction_cosine_jacobian(traj, scenario.bs_xy, scenario.altitudes)
    phi_b, omega_b = codebook_cosines(scenario)
    s, ds = directional_gain_and_grad(
        phi[..., None], omega[..., None], jac[..., None, :, :], phi_b, omega_b, scenario.array
    )  # S_mkb: (..., N, M, K, B); dS: (..., N, M, K, B, 2)
    diff = traj[..., None, :, :] - scenario.bs_xy[:, None, :]
    inv = 1.0 / dist**2  # (..., N, M, K)
    dinv = -2.0 * inv[..., None] ** 2 * diff  # d(1/D^2)/dq_k: (..., N, M, K, 2)
    leg = scoped_factor(dist, scenario)  # planning on an average model: leg factors frozen at traj
    if leg is not None:
        inv, dinv = inv * leg, dinv * leg[..., None]
    ref = scenario.radar_ref_gain
    # beta^s_jmk = ref * inv_j * inv_m
    beta = ref * inv[..., :, None, :] * inv[..., None, :, :]  # (..., N, J, M, K)
    dbeta = ref * (
        dinv[..., :, None, :, :] * inv[..., None, :, :, None] + inv[..., :, None, :, None] * dinv[..., None, :, :, :]
    )
    # T[m, j, b, k] = beta[j, m, k] * S[m, k, b] * S[j, k, b]
    bt = np.swapaxes(beta, -3, -2)  # (..., N, M, J, K)
    dbt = np.swapaxes(dbeta, -4, -3)  # (..., N, M, J, K, 2)
    sm = np.swapaxes(s, -2, -1)[..., :, None, :, :]  # S[m, k, b] -> (..., N, M, 1, B, K)
    sj = np.swapaxes(s, -2, -1)[..., None, :, :, :]  # S[j, k, b] -> (..., N, 1, J, B, K)
    dsm = np.swapaxes(ds, -3, -2)[..., :, None, :, :, :]  # (..., N, M, 1, B, K, 2)
    dsj = np.swapaxes(ds, -3, -2)[..., None, :, :, :, :]  # (..., N, 1, J, B, K, 2)
    b4 = bt[..., :, :, None, :]  # (..., N, M, J, 1, K)
    terms = b4 * sm * sj
    grad = dbt[..., :, :, None, :, :] * (sm * sj)[..., None] + b4[..., None] * (
        dsm * sj[..., None] + sm[..., None] * dsj
    )
    return terms, grad
