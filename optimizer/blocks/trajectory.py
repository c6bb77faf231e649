"""Trajectory (P4): Algorithm 1 of the paper, alternating q-step (P4.1) and z-step (P4.2).

Outer iteration f linearises the directional MRT gains g_mki at the reference trajectory
q_hat (affine surrogates g~ from the analytic gradients of
:func:`coisac_env.physics.gradients.mrt_directional_gain_and_grad`; the beam toward UAV i
follows q_i, so g~ is affine in both q_k and q_i), and the collision constraint is replaced by
its affine under-estimator at q_hat. The inner loop alternates

* q-step (P4.1): z fixed, path gains beta0 / z; maximise sum_n (1 - delta) sum_k
  [ln(1 + S_k) - tangent of ln(1 + I_k)] subject to H_k^2 + ||q_k - v_m||^2 <= z_mk, the local
  trust region ||q_k[n] - q_hat_k[n]|| <= psi_loc, start/end, speed, linearised collision
  and the radar-MI surrogate;
* z-step (P4.2): q fixed, the reciprocal 1/z replaced by its tangent lower bound
  l(z) = 1/z0 - (z - z0)/z0^2; z >= H_k^2 + ||q_k - v_m||^2 and the MI surrogate.

A q-step candidate is accepted only if the true sum rate (the physics' :func:`evaluate`)
does not decrease and the candidate is truly feasible (MI budget, speed, separation);
otherwise it is rejected and psi_loc is halved (Algorithm 1's acceptance rule, with the true
objective). The radar-MI surrogate is the first-order expansion of the true MI in q (q-step)
or in z (z-step) at the current point (value and gradient exact there); see docs/optimizer.md.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from coisac_env.physics.geometry import slant_distance
from coisac_env.physics.gradients import mrt_directional_gain_and_grad, radar_terms_and_grad
from coisac_env.physics.metrics import Evaluation, evaluate, flat_beams
from coisac_env.scenario import Scenario
from optimizer._solve import BlockResult, solve_problem, usable

__all__ = ["TrajectoryOptions", "trajectory_block", "mi_and_grad", "mi_max_step"]

LN2 = math.log(2.0)


@dataclass(frozen=True)
class TrajectoryOptions:
    """Knobs of Algorithm 1.

    Attributes:
        psi0_m: initial trust-region radius psi^(1), metres (None: V_max tau).
        max_outer: outer iterations f.
        max_inner: inner q/z iterations r per outer iteration.
        eps_in: relative true-objective improvement below which the inner loop stops.
        eps_out: relative improvement below which the outer loop stops.
        eps_psi_m: the inner loop stops when psi_loc falls below this, metres.
        mi_margin: relative margin on the MI budget inside the surrogates.
    """

    psi0_m: float | None = None
    max_outer: int = 2
    max_inner: int = 3
    eps_in: float = 1e-4
    eps_out: float = 1e-4
    eps_psi_m: float = 0.05
    mi_margin: float = 5e-4


def mi_and_grad(scenario: Scenario, traj: np.ndarray, delta: np.ndarray, eta_s: np.ndarray):
    """True radar MI, its gradient in q (N, K, 2), and the data for its gradient in z.

    Returns:
        mi (bits), grad_q (N, K, 2) bits/m, grad_z (N, M, K) bits/m^2 (derivative in the squared
        slant ranges z_mk through the radar path gains, beam gains fixed).
    """
    sc = scenario
    sig = sc.noise_bs_w
    eta = flat_beams(eta_s, sc)  # (N, M, B)
    terms, dterms = radar_terms_and_grad(traj, sc)  # (N, M, J, B, K), (..., 2)
    m_bs = sc.num_bs
    x = terms.sum(axis=-1)  # X_mjb
    pw = eta[:, None, :, :]  # eta_jb -> (N, 1, J, B)
    tot = (pw * x).sum(axis=2) + sig  # (N, M, B)
    offd = ~np.eye(m_bs, dtype=bool)[None, :, :, None]
    intf = (pw * x * offd).sum(axis=2) + sig
    mi = float((np.asarray(delta)[:, None, None] * np.log2(tot / intf)).sum() / sc.num_beams)
    w = np.asarray(delta)[:, None, None, None] / (sc.num_beams * LN2)
    # dMI/dX_mjb = w eta_jb [1/tot_mb - [j != m]/intf_mb]
    dx = w * pw * (1.0 / tot[:, :, None, :] - offd / intf[:, :, None, :])  # (N, M, J, B)
    grad_q = np.einsum("nmjb,nmjbkd->nkd", dx, dterms)
    dist2 = slant_distance(traj, sc.bs_xy, sc.altitudes) ** 2  # (N, M, K)
    # T_mjbk ~ 1/(z_jk z_mk): dT/dz_lk = -T ([j = l] + [m = l]) / z_lk
    tk = np.einsum("nmjb,nmjbk->nmjk", dx, terms)  # (N, M, J, K)
    grad_z = -(tk.sum(axis=1) + tk.sum(axis=2)) / dist2  # (N, L, K)
    return mi, grad_q, grad_z


def _affine_gain_rows(scenario, eta_c, g, dgo, dgb, z):
    """S and I of the q-step as affine functions of dq (N, K, 2): values (N,K) and sparse coefficients."""
    sc = scenario
    n, m, k = eta_c.shape
    scale = sc.beta0 / sc.noise_uav_w / z  # (N, M, K): beta0 / (z sigma)
    eye = np.eye(k, dtype=bool)
    pw = eta_c[:, :, None, :]  # eta_mi -> (N, M, 1, I)
    s_val = (scale[..., None] * pw * g).sum(axis=(1, 3))  # (N, K)
    i_val = (scale[..., None] * pw * g * ~eye).sum(axis=(1, 3))
    # coefficient on dq[n, k', d] of row (n, k)
    own_s = np.einsum("nmk,nmkid->nkd", scale, pw[..., None] * dgo)
    own_i = np.einsum("nmk,nmkid->nkd", scale, pw[..., None] * dgo * ~eye[..., None])
    beam = np.einsum("nmk,nmkid->nkid", scale, pw[..., None] * dgb)  # row (n,k), column (n,i)
    beam = beam * ~eye[None, :, :, None]
    coef_s = beam.copy()
    coef_i = beam.copy()
    idx = np.arange(k)
    coef_s[:, idx, idx, :] += own_s
    coef_i[:, idx, idx, :] += own_i
    return s_val, i_val, coef_s, coef_i  # coef: (N, K, I, 2)


def _block_matrix(coef: np.ndarray) -> sp.csr_matrix:
    """(N, K, I, 2) per-slot coefficients -> sparse (N K, N K 2) acting on dq.ravel()."""
    n, k, i, d = coef.shape
    rows = np.broadcast_to((np.arange(n)[:, None] * k + np.arange(k)[None, :])[:, :, None, None], coef.shape)
    cols = np.broadcast_to(
        (np.arange(n)[:, None, None] * (i * d) + np.arange(i)[None, :, None] * d + np.arange(d)[None, None, :])[
            :, None, :, :
        ],
        coef.shape,
    )
    return sp.csr_matrix((coef.ravel(), (rows.ravel(), cols.ravel())), shape=(n * k, n * i * d))


def _kinematics(scenario: Scenario, q_hat: np.ndarray, dq: cp.Variable, psi: float) -> list:
    """Start/end, trust region, speed and the linearised collision constraints (on dq = q - q_hat)."""
    sc = scenario
    n, k = sc.num_slots, sc.num_uavs
    dq2 = cp.reshape(dq, (n * k, 2), order="C")
    cons = [dq2[:k] == 0, dq2[(n - 1) * k :] == 0, cp.norm(dq2, 2, axis=1) <= psi]
    cur = np.arange((n - 1) * k)
    step = (q_hat[1:] - q_hat[:-1]).reshape(-1, 2)
    cons.append(cp.norm(step + dq2[cur + k] - dq2[cur], 2, axis=1) <= sc.max_step_m * (1 - 1e-7))
    if k > 1 and sc.d_min_m > 0:
        ii, jj = np.triu_indices(k, 1)
        alt = sc.altitudes
        rhs = sc.d_min_m**2 * (1 + 1e-6) - (alt[ii] - alt[jj]) ** 2
        live = rhs > 0
        if live.any():
            ii, jj, rhs = ii[live], jj[live], rhs[live]
            diff = q_hat[:, jj] - q_hat[:, ii]  # (N, P, 2)
            base = (diff**2).sum(-1)
            rows_i = (np.arange(n)[:, None] * k + ii[None, :]).ravel()
            rows_j = (np.arange(n)[:, None] * k + jj[None, :]).ravel()
            lin = cp.sum(cp.multiply(diff.reshape(-1, 2), dq2[rows_j] - dq2[rows_i]), axis=1)
            cons.append(base.ravel() + 2 * lin >= np.tile(rhs, n))
    return cons


def _feasible(ev: Evaluation, scenario: Scenario) -> bool:
    return ev.feasible and ev.radar_mi >= scenario.mi_min_bits


def trajectory_block(
    scenario: Scenario,
    traj: np.ndarray,
    delta: np.ndarray,
    eta_c: np.ndarray,
    eta_s: np.ndarray,
    psi: float | None = None,
    options: TrajectoryOptions | None = None,
    project: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, float, BlockResult]:
    """Algorithm 1 from ``traj`` at fixed powers and delta.

    Args:
        scenario: the system.
        traj: (N, K, 2) current (feasible) trajectory, metres.
        delta: (N,); eta_c: (N, M, K) W; eta_s: (N, M, B) W.
        psi: starting trust-region radius (None: options.psi0_m or V_max tau).
        options: :class:`TrajectoryOptions`.
        project: optional map (traj, eta_c) -> eta_c applied to every candidate (the
            best-server benchmark re-associates its powers with the candidate's geometry).

    Returns:
        traj, eta_c (possibly re-associated), the final radius psi, and the block result.
        The trajectory is never worse than ``traj`` in true sum rate and is truly feasible.
    """
    t0 = time.perf_counter()
    sc = scenario
    opts = options or TrajectoryOptions()
    n, k, m = sc.num_slots, sc.num_uavs, sc.num_bs
    psi = float(psi if psi is not None else (opts.psi0_m or sc.max_step_m))
    delta = np.asarray(delta, dtype=float)
    w = np.clip(1.0 - delta, 0.0, None)
    eta_s = flat_beams(eta_s, sc)
    target = sc.mi_min_bits * (1 + opts.mi_margin)
    h2 = sc.altitudes**2
    q_best = np.array(traj, dtype=float)
    eta_best = np.array(eta_c, dtype=float)
    ev0 = evaluate(sc, q_best, delta, eta_best, eta_s)
    best = ev0.sum_rate
    # the surrogates aim at R_min (1 + margin), but never above the MI the start already has
    target = max(sc.mi_min_bits * (1 + 1e-6), min(target, ev0.radar_mi))
    status, solver, solves, accepted = "skipped", "", 0, 0
    for _f in range(opts.max_outer):
        outer_start = best
        q_hat = q_best.copy()
        g, dgo, dgb = mrt_directional_gain_and_grad(q_hat, sc)
        z = slant_distance(q_hat, sc.bs_xy, sc.altitudes) ** 2  # z^(0)
        psi_loc = psi
        q_in, dq_in = q_hat.copy(), np.zeros((n, k, 2))
        for r in range(opts.max_inner):
            inner_start = best
            # ---- q-step (P4.1)
            s_val, i_val, coef_s, coef_i = _affine_gain_rows(sc, eta_best, g, dgo, dgb, z)
            a_s, a_i = _block_matrix(coef_s), _block_matrix(coef_i)
            flat_in = dq_in.ravel()
            i_ref = i_val.ravel() + a_i @ flat_in  # I^(q) at q^(r-1)
            s0 = s_val.ravel()
            dq = cp.Variable(n * k * 2, name="dq")
            wk = np.repeat(w, k)
            slope = a_i.T @ (wk / (1.0 + i_ref))
            obj = cp.sum(cp.multiply(wk, cp.log(1.0 + s0 + a_s @ dq))) - slope @ dq
            cons = _kinematics(sc, q_hat, dq, psi_loc)
            dq3 = cp.reshape(dq, (n * k, 2), order="C")
            rows = (np.arange(n)[:, None, None] * k + np.arange(k)[None, None, :]).repeat(m, axis=1).ravel()
            offset = (q_hat[:, None, :, :] - sc.bs_xy[None, :, None, :]).reshape(-1, 2)
            radius = np.sqrt(np.clip(z - h2, 0.0, None)).ravel()
            cons.append(cp.norm(offset + dq3[rows], 2, axis=1) <= radius)
            mi_in, gq, _ = mi_and_grad(sc, q_in, delta, eta_s)
            cons.append(mi_in + gq.ravel() @ (dq - flat_in) >= target)
            prob = cp.Problem(cp.Maximize(obj), cons)
            status, solver, _ = solve_problem(prob)
            solves += 1
            took = False
            if usable(status) and dq.value is not None:
                dq_c = dq.value.reshape(n, k, 2).copy()
                dq_c[0] = 0.0
                dq_c[-1] = 0.0
                q_c = q_hat + dq_c
                eta_c_c = project(q_c, eta_best) if project is not None else eta_best
                ev = evaluate(sc, q_c, delta, eta_c_c, eta_s)
                if _feasible(ev, sc) and ev.sum_rate >= best:
                    q_best, eta_best, best, q_in, dq_in = q_c, eta_c_c, ev.sum_rate, q_c, dq_c
                    took = True
                    accepted += 1
            if not took:
                psi_loc /= 2.0
            # ---- z-step (P4.2)
            z_new = _z_step(sc, eta_best, g, dgo, dgb, dq_in, q_in, z, w, delta, eta_s, target)
            z = z_new if z_new is not None else slant_distance(q_in, sc.bs_xy, sc.altitudes) ** 2
            solves += 1
            gain = best - inner_start
            if psi_loc < opts.eps_psi_m or (r >= 1 and took and gain <= opts.eps_in * abs(best)):
                break
        psi = psi_loc
        if best - outer_start <= opts.eps_out * abs(best) or psi < opts.eps_psi_m:
            break
    value = best
    ok = True  # the block never returns a worse or infeasible trajectory
    result = BlockResult(status, value, time.perf_counter() - t0, solves, solver, ok)
    return q_best, eta_best, max(psi, opts.eps_psi_m), result


def _z_step(sc, eta_c, g, dgo, dgb, dq_in, q_in, z0, w, delta, eta_s, target):
    """(P4.2): returns the new z (N, M, K), or None when the solve fails."""
    n, k, m = sc.num_slots, sc.num_uavs, sc.num_bs
    dist2 = slant_distance(q_in, sc.bs_xy, sc.altitudes) ** 2
    # affine directional gains evaluated at q^(r): g~ = g + dg_own . dq_k + dg_beam . dq_i
    gt = g + np.einsum("nmkid,nkd->nmki", dgo, dq_in) + np.einsum("nmkid,nid->nmki", dgb, dq_in)
    gt = np.clip(gt, 0.0, None)
    pw = eta_c[:, :, None, :]
    eye = np.eye(k, dtype=bool)
    base = sc.beta0 / sc.noise_uav_w
    a_s = base * (pw * gt).sum(-1) / z0  # (N, M, K) multiplies (2 - zeta)
    a_i = base * (pw * gt * ~eye).sum(-1) / z0
    zeta = cp.Variable((n, m * k), name="zeta")
    lo = (dist2 / z0).reshape(n, m * k)
    sel = np.kron(np.ones((m, 1)), np.eye(k))  # (M*K, K): sums over BSs for each UAV
    two_minus = 2.0 - zeta
    s_expr = cp.multiply(a_s.reshape(n, m * k), two_minus) @ sel  # (N, K)
    i_expr = cp.multiply(a_i.reshape(n, m * k), two_minus) @ sel
    i_ref = a_i.sum(axis=1)  # at zeta = 1
    obj = cp.sum(cp.multiply(w[:, None], cp.log(1.0 + s_expr))) - cp.sum(
        cp.multiply(w[:, None] / (1.0 + i_ref), i_expr)
    )
    mi, _, gz = mi_and_grad(sc, q_in, delta, eta_s)
    zvar = cp.multiply(z0.reshape(n, m * k), zeta)
    cons = [
        zeta >= lo,
        zeta <= 1.999,
        mi + cp.sum(cp.multiply(gz.reshape(n, m * k), zvar - dist2.reshape(n, m * k))) >= target,
    ]
    prob = cp.Problem(cp.Maximize(obj), cons)
    status, _, _ = solve_problem(prob)
    if not usable(status) or zeta.value is None:
        return None
    return np.maximum(z0 * zeta.value.reshape(n, m, k), dist2)


def mi_max_step(
    scenario: Scenario, traj: np.ndarray, delta: np.ndarray, eta_s: np.ndarray, psi: float, iters: int = 10
) -> tuple[np.ndarray, float]:
    """The trajectory block's MI surrogate as an objective: raise the true MI by trust-region steps.

    Used when even delta = 1 misses the budget at the start. Returns the trajectory with the
    largest true MI found (kinematically feasible) and that MI.
    """
    sc = scenario
    n, k = sc.num_slots, sc.num_uavs
    q = np.array(traj, dtype=float)
    mi, gq, _ = mi_and_grad(sc, q, delta, eta_s)
    for _ in range(iters):
        dq = cp.Variable(n * k * 2)
        prob = cp.Problem(cp.Maximize(gq.ravel() @ dq), _kinematics(sc, q, dq, psi))
        status, _, _ = solve_problem(prob)
        if not usable(status) or dq.value is None:
            break
        d = dq.value.reshape(n, k, 2)
        d[0] = d[-1] = 0.0
        cand = q + d
        ev = evaluate(sc, cand, delta, np.zeros((n, sc.num_bs, k)), eta_s)
        kin_ok = not [v for v in ev.violations if v.constraint in ("speed", "separation", "start", "end")]
        if kin_ok and ev.radar_mi > mi:
            q, mi = cand, ev.radar_mi
            mi, gq, _ = mi_and_grad(sc, q, delta, eta_s)
            if mi >= sc.mi_min_bits * 1.001:
                break
        else:
            psi /= 2.0
            if psi < 0.05:
                break
    return q, mi
