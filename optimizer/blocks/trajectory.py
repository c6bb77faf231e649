"""Trajectory (P4): Algorithm 1 of the paper, alternating q-step (P4.1) and z-step (P4.2), repaired.

Outer iteration f linearises the directional MRT gains g_mki at the reference trajectory
q_hat (affine surrogates g~ from the analytic gradients of
:func:`coisac_env.physics.gradients.mrt_directional_gain_and_grad`; the beam toward UAV i
follows q_i, so g~ is affine in both q_k and q_i), and the collision constraint is replaced by
its affine under-estimator at q_hat. The inner loop alternates a q-step (P4.1) and a z-step
(P4.2) under the local trust region ||q_k[n] - q_hat_k[n]|| <= psi_loc, start/end, speed,
linearised collision and the radar-MI surrogate. Two models of the path gain 1/D_mk^2 in the
q-step (``TrajectoryOptions.distance``, docs/optimizer.md departure 11):

* ``minorant`` (default): the paper's tangent lower bound l(z) = 2/z0 - z/z0^2 of 1/z applied
  on the epigraph at equality z = D_mk^2(q) (its tightest value): a concave quadratic
  minorant of 1/D^2 in q, tight with matching gradient at the tangent point z0 = z^(r-1), on
  the desired links; the cross links use the first-order expansion of g~ / D^2 at q_hat. The
  z-step is then closed form, z^(r) = D^2(q^(r)) (the tight epigraph).
* ``epigraph``: the paper's q-step as written, path gains beta0 / z^(r-1) with the ball
  H^2 + ||q_k - v_m||^2 <= z^(r-1), and the z-step (P4.2) by cvxpy; z^(0) = (d + psi)^2 + H^2
  (d the horizontal distance at q_hat), an upper bound of D^2 over the whole trust region, so
  the UAV may also move away from a BS.

Every q-step candidate is repaired before it is judged (:func:`repair_trajectory`: pulled back
toward the current feasible iterate, per slot, until start/end, speed and separation hold
exactly), then handed to ``reschedule`` (the AO's scheme-specific re-allocation of the powers
and delta, which also restores the MI budget the q-step may spend, ``mi_slack``), and accepted
only if the physics (:func:`evaluate`) finds the re-allocated plan feasible and its true sum
rate not below the current one; otherwise psi_loc is halved (Algorithm 1's acceptance rule,
with the true objective). The radar-MI surrogate is the first-order expansion of the true MI
in q (q-step) or in z (z-step) at the current point; see docs/optimizer.md.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from coisac_env.errors import InputError
from coisac_env.physics.channels.expected import scoped_factor
from coisac_env.physics.geometry import slant_distance
from coisac_env.physics.gradients import mrt_directional_gain_and_grad, radar_terms_and_grad
from coisac_env.physics.metrics import Evaluation, evaluate, flat_beams
from coisac_env.scenario import Scenario
from optimizer._solve import BlockResult, solve_problem, usable

__all__ = [
    "TrajectoryOptions",
    "TrajectoryStep",
    "Reschedule",
    "MIPrice",
    "trajectory_block",
    "mi_and_grad",
    "mi_max_step",
    "repair_trajectory",
    "kinematic_excess",
    "DISTANCE_MODELS",
]

LN2 = math.log(2.0)

#: the q-step's models of the path gain (see the module docstring)
DISTANCE_MODELS = ("minorant", "epigraph")

#: relative margins the repair leaves inside the speed cap and outside D_min (exact checks, no tolerance)
SPEED_MARGIN = 1e-9
SEPARATION_MARGIN = 1e-9

#: (q, eta_c, delta, eta_s, fast) -> (delta, eta_c, eta_s): a scheme's re-allocation for a trajectory
Reschedule = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool], tuple[np.ndarray, np.ndarray, np.ndarray]]
#: (q, eta_c, delta, eta_s) -> lam >= 0: the schedule's multiplier of the MI budget (bits of rate per bit of MI)
MIPrice = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], float]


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
        mi_margin: relative margin on the MI budget inside the surrogates when the block runs
            without a re-schedule (fixed powers and delta).
        mi_slack: with a re-schedule, the q-step's MI surrogate only has to reach
            R_min (1 - mi_slack): the re-schedule of every candidate restores the budget (at
            the cost of sensing time, which acceptance weighs).
        distance: the q-step's path-gain model, ``minorant`` or ``epigraph`` (module docstring).
        screen: judge a candidate first by the cheap re-schedule (``fast=True``) and run the
            full one only when the cheap value is within ``screen_tol`` (relative) of the
            current sum rate; the accepted value is always the full one.
        screen_tol: see ``screen``.
        expand: double the radius for the next outer iteration (up to psi0_m or V_max tau)
            when every q-step of the outer iteration was accepted (Algorithm 1 only shrinks it).
        mi_price: price the MI in the q-step's objective at the schedule's multiplier (the AO
            passes it; see :func:`trajectory_block`'s ``mi_price``).
    """

    psi0_m: float | None = None
    max_outer: int = 6
    max_inner: int = 2
    eps_in: float = 1e-4
    eps_out: float = 1e-4
    eps_psi_m: float = 0.05
    mi_margin: float = 5e-4
    mi_slack: float = 0.05
    distance: str = "minorant"
    screen: bool = True
    screen_tol: float = 1e-3
    mi_price: bool = True
    expand: bool = True

    def __post_init__(self) -> None:
        if self.distance not in DISTANCE_MODELS:
            raise InputError(f"distance: expected one of {', '.join(DISTANCE_MODELS)}, got {self.distance!r}")
        if not 0.0 <= self.mi_slack < 1.0:
            raise InputError(f"mi_slack: must be in [0, 1), got {self.mi_slack!r}")
        for name in ("max_outer", "max_inner"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"{name}: must be >= 1, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class TrajectoryStep:
    """The trajectory block's output: a candidate plan and its bookkeeping.

    Attributes:
        traj: (N, K, 2) metres; delta: (N,); eta_c: (N, M, K) W; eta_s: (N, M, B) W (the
            re-allocated values when a candidate was accepted, else the inputs).
        psi: the final trust-region radius, metres.
        result: the block result (``ok`` False when no q-step solve gave a usable point).
        moved_m: one dict per accepted q-step, ``{"max": .., "mean": ..}`` over (n, k) of
            ||q_new - q_old||, metres.
        candidates: q-step candidates judged (after the repair).
    """

    traj: np.ndarray
    delta: np.ndarray
    eta_c: np.ndarray
    eta_s: np.ndarray
    psi: float
    result: BlockResult
    moved_m: list[dict[str, float]] = field(default_factory=list)
    candidates: int = 0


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


def kinematic_excess(scenario: Scenario, traj: np.ndarray) -> dict[str, float]:
    """The largest exact (no tolerance) kinematic violations of ``traj``: 0 where a constraint holds.

    Returns:
        ``start`` / ``end`` (metres from the given points), ``speed`` (metres a leg exceeds
        V_max tau), ``separation`` (metres a pair is inside D_min).
    """
    sc = scenario
    q = np.asarray(traj, dtype=float)
    out = {
        "start": float(np.linalg.norm(q[0] - sc.start_xy, axis=-1).max()),
        "end": float(np.linalg.norm(q[-1] - sc.end_xy, axis=-1).max()),
        "speed": float(max(0.0, (np.linalg.norm(np.diff(q, axis=0), axis=-1) - sc.max_step_m).max(initial=0.0))),
        "separation": 0.0,
    }
    if sc.num_uavs > 1:
        i, j = np.triu_indices(sc.num_uavs, 1)
        dist = np.sqrt(((q[:, i] - q[:, j]) ** 2).sum(-1) + (sc.altitudes[i] - sc.altitudes[j]) ** 2)
        out["separation"] = float(max(0.0, (sc.d_min_m - dist).max(initial=0.0)))
    return out


def _largest_root(a2: np.ndarray, ab: np.ndarray, b2: np.ndarray, lim2: np.ndarray) -> np.ndarray:
    """Largest s in [0, 1] with ||a + s b||^2 <= lim^2, given ||a||^2 <= lim^2 (a convex condition in s)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = np.sqrt(np.clip(ab**2 - b2 * (a2 - lim2), 0.0, None))
        s = np.where(b2 > 0, (-ab + disc) / np.where(b2 > 0, b2, 1.0), 1.0)
    return np.clip(s, 0.0, 1.0)


def _smallest_root(p2: np.ndarray, pc: np.ndarray, c2: np.ndarray, lim2: np.ndarray) -> np.ndarray:
    """Smallest s in [0, 1] where ||p + s c||^2 falls to lim^2, given ||p||^2 >= lim^2 (1 if never)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = pc**2 - c2 * (p2 - lim2)
        s = np.where((c2 > 0) & (disc >= 0), (-pc - np.sqrt(np.clip(disc, 0.0, None))) / np.where(c2 > 0, c2, 1.0), 1.0)
    return np.clip(np.where(s >= 0, s, 1.0), 0.0, 1.0)


def repair_trajectory(scenario: Scenario, q_ref: np.ndarray, q_cand: np.ndarray, max_sweeps: int = 100) -> np.ndarray:
    """Pull ``q_cand`` back toward the feasible ``q_ref`` until every kinematic constraint holds exactly.

    The repaired point is q_ref + t[n, k] (q_cand - q_ref)[n, k] with per-(slot, UAV) factors
    t in [0, 1]: every leg longer than V_max tau (1 - 1e-9) scales both its end points' factors
    by the largest common factor that brings it back (a convex condition, closed form), every
    pair closer than D_min (1 + 1e-9) scales its two UAVs' factors at that slot by the factor at
    which it first reaches D_min (closed form); the sweeps repeat until nothing is violated.
    If they do not settle, one common factor for the whole displacement is bisected instead
    (t = 0 is q_ref). Start and end points are q_ref's (the scenario's). The checks are exact
    (no tolerance) wherever q_ref satisfies them exactly; where q_ref itself is over a limit
    (within the evaluator's tolerance) that limit is q_ref's own value.

    Args:
        scenario: the system.
        q_ref: (N, K, 2) a feasible trajectory, metres.
        q_cand: (N, K, 2) the candidate, metres.
        max_sweeps: speed + separation sweeps before the common-factor fallback.

    Returns:
        (N, K, 2) the repaired trajectory, metres.
    """
    sc = scenario
    q_ref = np.asarray(q_ref, dtype=float)
    d = np.asarray(q_cand, dtype=float) - q_ref
    d[0] = 0.0
    d[-1] = 0.0
    n, k = sc.num_slots, sc.num_uavs
    ref_leg = q_ref[1:] - q_ref[:-1]  # (N-1, K, 2)
    a2 = (ref_leg**2).sum(-1)
    lim_leg2 = np.maximum((sc.max_step_m * (1 - SPEED_MARGIN)) ** 2, a2)
    pairs = k > 1 and sc.d_min_m > 0
    if pairs:
        ii, jj = np.triu_indices(k, 1)
        dh2 = (sc.altitudes[ii] - sc.altitudes[jj]) ** 2
        p = q_ref[:, jj] - q_ref[:, ii]  # (N, P, 2)
        p2 = (p**2).sum(-1)
        lim_sep2 = np.minimum((sc.d_min_m * (1 + SEPARATION_MARGIN)) ** 2 - dh2, p2)

    def violated(t: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        q = q_ref + t[..., None] * d
        leg = ((q[1:] - q[:-1]) ** 2).sum(-1) > lim_leg2
        if not pairs:
            return leg, None
        sep = ((q[:, jj] - q[:, ii]) ** 2).sum(-1) < lim_sep2
        return leg, sep

    t = np.ones((n, k))
    for _ in range(max_sweeps):
        leg, sep = violated(t)
        if not leg.any() and (sep is None or not sep.any()):
            return q_ref + t[..., None] * d
        if leg.any():
            b = t[1:, :, None] * d[1:] - t[:-1, :, None] * d[:-1]
            s = _largest_root(a2, (ref_leg * b).sum(-1), (b**2).sum(-1), lim_leg2)
            s = np.where(leg, s, 1.0)  # (N-1, K)
            fac = np.ones((n, k))
            fac[:-1] = np.minimum(fac[:-1], s)
            fac[1:] = np.minimum(fac[1:], s)
            t = t * fac
            continue
        c = t[:, jj, None] * d[:, jj] - t[:, ii, None] * d[:, ii]
        s = _smallest_root(p2, (p * c).sum(-1), (c**2).sum(-1), lim_sep2)
        s = np.where(sep, s, 1.0)  # (N, P)
        fac = np.ones((n, k))
        for col in range(len(ii)):  # P = K (K - 1) / 2 pairs, each slot-vectorized
            fac[:, ii[col]] = np.minimum(fac[:, ii[col]], s[:, col])
            fac[:, jj[col]] = np.minimum(fac[:, jj[col]], s[:, col])
        t = t * fac
    # fallback: one common factor on the current direction (t = 0 is q_ref, feasible)
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        leg, sep = violated(mid * t)
        ok = not leg.any() and (sep is None or not sep.any())
        lo, hi = (mid, hi) if ok else (lo, mid)
    return q_ref + (lo * t)[..., None] * d


def _gain_model(scenario, eta_c, g, dgo, dgb, q_hat, z, distance):
    """S (signal + interference) and I (interference) of the q-step as functions of dq = q - q_hat.

    S(dq) = s0 + A_s dq - alpha_nk ||dq_nk||^2 and I(dq) = i0 + A_i dq, in units of the UAV noise.

    ``minorant``: desired links beta0 eta_mk Np l_z(D_mk^2(q)) with l_z(x) = 2/z - x/z^2 (z the
    tangent point, z = D^2 at q^(r-1)); cross links the first-order expansion of beta0 eta_mi
    g~_mki / D_mk^2 at q_hat. ``epigraph``: every link beta0 eta_mi g~_mki / z (the paper's).

    Returns:
        s0 (N K,), A_s (sparse N K x N K 2), alpha (N K,), i0 (N K,), A_i (sparse).
    """
    sc = scenario
    n, m, k = eta_c.shape
    eye = np.eye(k, dtype=bool)
    pw = eta_c[:, :, None, :]  # eta_mi -> (N, M, 1, I)
    base = sc.beta0 / sc.noise_uav_w
    if distance == "epigraph":
        p0 = 1.0 / z  # (N, M, K)
        dp = np.zeros((n, m, k, 2))
    else:
        diff = q_hat[:, None, :, :] - sc.bs_xy[None, :, None, :]  # (N, M, K, 2)
        d2 = slant_distance(q_hat, sc.bs_xy, sc.altitudes) ** 2
        p0 = 1.0 / d2
        dp = -2.0 * diff / d2[..., None] ** 2  # gradient of 1 / D^2 in q_k
    scale = base * p0  # (N, M, K)
    cross = ~eye
    # cross links (i != k): value and gradients in q_k (own) and q_i (beam), product rule
    i_val = (scale[..., None] * pw * g * cross).sum(axis=(1, 3))  # (N, K)
    own_x = base * (pw[..., None] * (p0[..., None, None] * dgo + g[..., None] * dp[:, :, :, None, :]))
    own_i = (own_x * cross[None, None, :, :, None]).sum(axis=(1, 3))  # (N, K, 2)
    beam_x = base * (pw[..., None] * p0[..., None, None] * dgb) * cross[None, None, :, :, None]
    beam_i = beam_x.sum(axis=1)  # (N, K, I, 2): row (n, k), column (n, i)
    coef_i = beam_i.copy()
    idx = np.arange(k)
    coef_i[:, idx, idx, :] += own_i
    # desired links (i = k): g_mkk = Np (the beam follows the UAV)
    own_pw = eta_c  # eta_mk: BS m's power toward UAV k
    g_kk = np.einsum("nmkk->nmk", g)
    coef_s = coef_i.copy()
    if distance == "epigraph":
        s_des = (scale * own_pw * g_kk).sum(axis=1)  # (N, K)
        alpha = np.zeros((n, k))
        dgo_kk = np.einsum("nmkkd->nmkd", dgo + dgb)
        coef_s[:, idx, idx, :] += (base * (p0 * own_pw)[..., None] * dgo_kk).sum(axis=1)
    else:
        zt = z  # tangent points (N, M, K)
        amp = base * own_pw * g_kk  # (N, M, K)
        d2 = slant_distance(q_hat, sc.bs_xy, sc.altitudes) ** 2
        s_des = (amp * (2.0 / zt - d2 / zt**2)).sum(axis=1)
        coef_s[:, idx, idx, :] += (-2.0 * (amp / zt**2)[..., None] * diff).sum(axis=1)
        alpha = (amp / zt**2).sum(axis=1)  # (N, K)
    s0 = (s_des + i_val).ravel()
    return s0, _block_matrix(coef_s), alpha.ravel(), i_val.ravel(), _block_matrix(coef_i)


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


def _moved(q_new: np.ndarray, q_old: np.ndarray) -> dict[str, float]:
    step = np.linalg.norm(q_new - q_old, axis=-1)
    return {"max": float(step.max()), "mean": float(step.mean())}


def trajectory_block(
    scenario: Scenario,
    traj: np.ndarray,
    delta: np.ndarray,
    eta_c: np.ndarray,
    eta_s: np.ndarray,
    psi: float | None = None,
    options: TrajectoryOptions | None = None,
    reschedule: Reschedule | None = None,
    mi_price: MIPrice | None = None,
) -> TrajectoryStep:
    """Algorithm 1 from ``traj``; each candidate re-allocated by ``reschedule`` before it is judged.

    Args:
        scenario: the system.
        traj: (N, K, 2) current (feasible) trajectory, metres.
        delta: (N,); eta_c: (N, M, K) W; eta_s: (N, M, B) W: the current plan.
        psi: starting trust-region radius (None: options.psi0_m or V_max tau).
        options: :class:`TrajectoryOptions`.
        reschedule: the scheme's re-allocation ``(q, eta_c, delta, eta_s, fast) -> (delta,
            eta_c, eta_s)`` applied to every repaired candidate (see :func:`optimizer.ao`); the
            q-step may then spend ``mi_slack`` of the MI budget, which the re-schedule
            restores. None: powers and delta stay fixed (the candidate must keep the MI).
        mi_price: with ``reschedule``, the multiplier lam of the schedule's MI budget at the
            current plan; the q-step then maximizes rate + lam MI (both first order in the MI),
            the first-order model of the re-allocated sum rate (envelope theorem), so it does
            not spend MI the re-schedule must buy back at a higher price. None: no price.

    Returns:
        A :class:`TrajectoryStep`. Its plan is never worse than the input in true sum rate and
        is truly feasible (by :func:`evaluate`, the MI budget included).
    """
    t0 = time.perf_counter()
    sc = scenario
    opts = options or TrajectoryOptions()
    n, k, m = sc.num_slots, sc.num_uavs, sc.num_bs
    psi_max = float(opts.psi0_m or sc.max_step_m)
    psi = np.full(n, float(psi if psi is not None else psi_max))
    h2 = sc.altitudes**2
    q_best = np.array(traj, dtype=float)
    cur = [np.array(delta, dtype=float), np.array(eta_c, dtype=float), np.array(flat_beams(eta_s, sc), dtype=float)]
    ev0 = evaluate(sc, q_best, *_plan_args(cur))
    best = ev0.sum_rate
    if reschedule is None:
        # fixed powers: aim at R_min (1 + margin), never above the MI the start already has
        target = max(sc.mi_min_bits * (1 + 1e-6), min(sc.mi_min_bits * (1 + opts.mi_margin), ev0.radar_mi))
    else:
        target = sc.mi_min_bits * (1 - opts.mi_slack)
    status, solver, solves, usable_solves, judged = "skipped", "", 0, 0, 0
    moved: list[dict[str, float]] = []

    provisional = False  # the current plan comes from the cheap schedule (confirmed at the end)

    def judge(q_c: np.ndarray) -> tuple[Evaluation, list[np.ndarray], bool] | None:
        """The candidate's plan if it is feasible and not worse (cheap schedule first), else None."""
        if reschedule is None:
            ev = evaluate(sc, q_c, *_plan_args(cur))
            return (ev, cur, False) if _feasible(ev, sc) and ev.sum_rate >= best else None
        if opts.screen:
            quick = list(reschedule(q_c, cur[1], cur[0], cur[2], True))
            ev = evaluate(sc, q_c, *_plan_args(quick))
            if _feasible(ev, sc) and ev.sum_rate >= best:
                return ev, quick, True  # a feasible plan, not worse: accepted; the full schedule comes later
            if ev.sum_rate < best - opts.screen_tol * abs(best):
                return None
        plan = list(reschedule(q_c, cur[1], cur[0], cur[2], False))
        ev = evaluate(sc, q_c, *_plan_args(plan))
        return (ev, plan, False) if _feasible(ev, sc) and ev.sum_rate >= best else None

    for _f in range(opts.max_outer):
        outer_start = best
        q_hat = q_best.copy()
        g, dgo, dgb = mrt_directional_gain_and_grad(q_hat, sc)
        dist2 = slant_distance(q_hat, sc.bs_xy, sc.altitudes) ** 2
        # --- planning on an average channel model (issue 13): link factors frozen at q_hat
        link = scoped_factor(np.sqrt(dist2), sc)
        if link is not None:
            g, dgo, dgb = g * link[..., None], dgo * link[..., None, None], dgb * link[..., None, None]
        # ---
        if opts.distance == "epigraph":
            # z^(0) = (d + psi)^2 + H^2 >= D^2 over the whole trust region: UAVs may move away from a BS
            z = (np.sqrt(np.clip(dist2 - h2, 0.0, None)) + psi[:, None, None]) ** 2 + h2
        else:
            z = dist2
        psi_loc = psi.copy()  # (N,) per slot
        all_taken = True
        q_in, dq_in = q_hat.copy(), np.zeros((n, k, 2))
        model = None  # the q-step's objective at (q_in, cur, z): kept after a rejected step (same point)
        for r in range(opts.max_inner):
            inner_start = best
            if model is None:
                model = _q_model(sc, cur, g, dgo, dgb, q_hat, z, q_in, dq_in, opts.distance, reschedule, mi_price)
            dq, dq2, obj, mi_in, gq, flat_in = model
            cons = _kinematics(sc, q_hat, dq, np.repeat(psi_loc, k))
            if opts.distance == "epigraph":
                rows = (np.arange(n)[:, None, None] * k + np.arange(k)[None, None, :]).repeat(m, axis=1).ravel()
                offset = (q_hat[:, None, :, :] - sc.bs_xy[None, :, None, :]).reshape(-1, 2)
                radius = np.sqrt(np.clip(z - h2, 0.0, None)).ravel()
                cons.append(cp.norm(offset + dq2[rows], 2, axis=1) <= radius)
            cons.append(mi_in + gq.ravel() @ (dq - flat_in) >= min(target, mi_in))
            prob = cp.Problem(cp.Maximize(obj), cons)
            status, solver, _ = solve_problem(prob, ignore_dpp=True)
            solves += 1
            took = False
            if usable(status) and dq.value is not None:
                usable_solves += 1
                q_c = repair_trajectory(sc, q_in, q_hat + dq.value.reshape(n, k, 2))
                if np.abs(q_c - q_in).max() > 0.0:
                    judged += 1
                    out = judge(q_c)
                    if out is not None:
                        moved.append(_moved(q_c, q_in))
                        best, cur, q_best, provisional = out[0].sum_rate, out[1], q_c, out[2]
                        q_in, dq_in = q_c, q_c - q_hat
                        took = True
                        model = None
            if not took:
                psi_loc /= 2.0
            all_taken = all_taken and took
            # ---- z-step (P4.2)
            if opts.distance == "epigraph":
                w = np.clip(1.0 - cur[0], 0.0, None)
                z_new = _z_step(sc, cur[1], g, dgo, dgb, dq_in, q_in, z, w, cur[0], cur[2], min(target, mi_in))
                z = z_new if z_new is not None else slant_distance(q_in, sc.bs_xy, sc.altitudes) ** 2
                solves += 1
                model = None  # the path-gain model depends on z
            else:
                z = slant_distance(q_in, sc.bs_xy, sc.altitudes) ** 2  # the tight epigraph, closed form
            gain = best - inner_start
            if psi_loc.max() < opts.eps_psi_m or (r >= 1 and took and gain <= opts.eps_in * abs(best)):
                break
        psi = psi_loc
        if opts.expand and all_taken:
            psi = np.minimum(2.0 * psi_loc, psi_max)  # every q-step of this outer iteration was accepted
        if best - outer_start <= opts.eps_out * abs(best) or psi.max() < opts.eps_psi_m:
            break
    if provisional:
        # the last accepted plan used the cheap schedule: the full one for the same trajectory, if better
        plan = list(reschedule(q_best, cur[1], cur[0], cur[2], False))
        ev = evaluate(sc, q_best, *_plan_args(plan))
        if _feasible(ev, sc) and ev.sum_rate >= best:
            best, cur = ev.sum_rate, plan
    ok = solves == 0 or usable_solves > 0
    result = BlockResult(status, best, time.perf_counter() - t0, solves, solver, ok)
    return TrajectoryStep(q_best, cur[0], cur[1], cur[2], max(float(psi.max()), opts.eps_psi_m), result, moved, judged)


def _q_model(sc, cur, g, dgo, dgb, q_hat, z, q_in, dq_in, distance, reschedule, mi_price):
    """The q-step's variable and objective at the inner point q_in (plan ``cur``, tangent points z).

    Returns (dq, dq2, objective, MI at q_in, its gradient (N, K, 2), dq_in flat). They depend on
    q_in, the plan and z only (not on the trust region), so a step rejected at this point is
    retried with the same model and a smaller radius (the same numbers, computed once).
    """
    n, k = sc.num_slots, sc.num_uavs
    w = np.clip(1.0 - cur[0], 0.0, None)
    s0, a_s, alpha, i0, a_i = _gain_model(sc, cur[1], g, dgo, dgb, q_hat, z, distance)
    flat_in = dq_in.ravel()
    i_ref = i0 + a_i @ flat_in  # I^(q) at q^(r-1): the tangent point of log(1 + I)
    sq_in = (dq_in.reshape(-1, 2) ** 2).sum(-1)
    s_ref = np.maximum(1.0 + s0 + a_s @ flat_in - alpha * sq_in, 1.0)  # scales the logs near 1
    dq = cp.Variable(n * k * 2, name="dq")
    dq2 = cp.reshape(dq, (n * k, 2), order="C")
    wk = np.repeat(w, k)
    arg = 1.0 + s0 + a_s @ dq
    if np.any(alpha > 0):
        arg = arg - cp.multiply(alpha, cp.sum(cp.square(dq2), axis=1))
    slope = a_i.T @ (wk / (1.0 + i_ref))
    mi_in, gq, _ = mi_and_grad(sc, q_in, cur[0], cur[2])
    lam = 0.0
    if reschedule is not None and mi_price is not None:
        lam = max(0.0, float(mi_price(q_in, cur[1], cur[0], cur[2])))
        slope = slope - LN2 * lam * gq.ravel()
    obj = cp.sum(cp.multiply(wk, cp.log(cp.multiply(1.0 / s_ref, arg)))) - slope @ dq
    return dq, dq2, obj, mi_in, gq, flat_in


def _plan_args(plan: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[delta, eta_c, eta_s] -> the (delta, comm_power, sensing_power) order of :func:`evaluate`."""
    return plan[0], plan[1], plan[2]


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
    status, _, _ = solve_problem(prob, ignore_dpp=True)
    if not usable(status) or zeta.value is None:
        return None
    return np.maximum(z0 * zeta.value.reshape(n, m, k), dist2)


def mi_max_step(
    scenario: Scenario, traj: np.ndarray, delta: np.ndarray, eta_s: np.ndarray, psi: float, iters: int = 10
) -> tuple[np.ndarray, float]:
    """The trajectory block's MI surrogate as an objective: raise the true MI by trust-region steps.

    Used when even delta = 1 misses the budget at the start. Every candidate is repaired
    (:func:`repair_trajectory`) before its true MI is compared. Returns the trajectory with the
    largest true MI found (kinematically feasible) and that MI.
    """
    sc = scenario
    n, k = sc.num_slots, sc.num_uavs
    q = np.array(traj, dtype=float)
    mi, gq, _ = mi_and_grad(sc, q, delta, eta_s)
    for _ in range(iters):
        dq = cp.Variable(n * k * 2)
        prob = cp.Problem(cp.Maximize(gq.ravel() @ dq), _kinematics(sc, q, dq, psi))
        status, _, _ = solve_problem(prob, ignore_dpp=True)
        if not usable(status) or dq.value is None:
            break
        cand = repair_trajectory(sc, q, q + dq.value.reshape(n, k, 2))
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
