"""Sensing power (P2.3): least total sensing power meeting the SCA surrogate of the MI budget.

With x = eta^s / P^s_max and coefficients normalised by the BS noise (a = signal P / sigma_m^2,
C = cross P / sigma_m^2, from :func:`coisac_env.physics.sensing.sensing_coefficients`),

    R^rad = sum_n delta[n]/(QL) sum_{m,b} [ log2(1 + a_mb x_mb + sum_j C_mjb x_jb)
                                           - log2(1 + sum_j C_mjb x_jb) ],

and the second log is replaced by its tangent at the current point (the paper's (Rhat_rad_bound_new)
with B^s of (B_rad_new)): a global lower bound on the true MI, tight at the expansion point.
Each SCA step therefore returns powers whose *true* MI meets the budget.

Size. At N = 40 the full problem has N M Q L = 13,440 exponential cones; it is rebuilt on
every call without DPP (DPP compilation of a problem this size runs out of memory), and
shrunk first: a beam (n, m, b) is dropped (its power fixed at 0) when the MI it could carry
with the whole slot's sensing energy and no interference, delta/(QL) log2(1 + a QL/delta),
is negligible; the dropped bounds sum to at most ``prune_tol * R_min``. Dropping a beam sets
its power to 0, which only lowers the interference on the others, so the surrogate stays a
lower bound of the true MI. Slots with delta[n] = 0 carry no MI and no variables. A cap of
``max_beams`` beams per (slot, BS) (those pointing closest to a UAV, by signal coefficient)
bounds the size further: a departure from P2.3, which optimises every beam; it costs a few
per cent of the reachable MI at 32 of 112 beams and makes the block about 3x smaller.

``objective="max_mi"`` maximises the MI surrogate under the energy constraints instead (used
to find a feasible start when the budget is hard to meet).

Conditioning. The solver sees the same problem in scaled units (:class:`ScaledSurrogate`:
energy shares, logs normalized at the SCA point, the objective in units of the MI budget), where
Clarabel ends ``optimal`` in about 20-30 iterations; an ``optimal_inaccurate`` end is kept as the
candidate without an SCS retry (the AO checks every candidate with the physics).
"""

from __future__ import annotations

import math
import time

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from coisac_env.physics.metrics import flat_beams
from coisac_env.physics.sensing import SensingCoefficients, sensing_coefficients, sensing_sinr, slot_mi
from coisac_env.scenario import Scenario
from optimizer._solve import BlockResult, solve_problem, usable

__all__ = ["solve_sensing_power", "mi_surrogate", "select_beams", "ScaledSurrogate"]

LN2 = math.log(2.0)


def mi_surrogate(coef: SensingCoefficients, x: np.ndarray, x0: np.ndarray, delta: np.ndarray, p_w: float) -> float:
    """The SCA lower bound of the radar MI at powers x (W) expanded at x0 (W), in bits (numpy)."""
    a = coef.signal / coef.noise_w
    c = coef.cross / coef.noise_w
    interf = np.einsum("nmjb,njb->nmb", c, x)
    interf0 = np.einsum("nmjb,njb->nmb", c, x0)
    tangent = np.log1p(interf0) + (interf - interf0) / (1.0 + interf0)
    per_beam = (np.log1p(a * x + interf) - tangent) / LN2
    return float((np.asarray(delta)[:, None, None] * per_beam).sum() / x.shape[-1])


def select_beams(
    coef: SensingCoefficients,
    delta: np.ndarray,
    scenario: Scenario,
    target: float,
    tol: float,
    max_beams: int | None = None,
) -> np.ndarray:
    """Boolean (N, M, B) of the beams kept in the sensing block (see the module docstring).

    ``max_beams`` also keeps at most that many beams per (slot, BS), those with the largest
    signal coefficient (the beams that point at a UAV); None keeps every beam that passes the bound.
    """
    b = scenario.num_beams
    d = np.asarray(delta, dtype=float)[:, None, None]
    active = d > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        energy = np.where(active, b * scenario.p_sense_max_w / np.where(active, d, 1.0), 0.0)
        bound = np.where(active, d / b * np.log2(1.0 + coef.signal * energy / coef.noise_w), 0.0)
    flat = bound.ravel()
    order = np.argsort(flat)
    dropped = np.cumsum(flat[order]) <= tol * max(target, 1e-12)
    keep = np.ones(flat.size, dtype=bool)
    keep[order[dropped]] = False
    keep &= flat > 0
    keep = keep.reshape(bound.shape)
    if max_beams is not None and max_beams < scenario.num_beams:
        top = np.argsort(-coef.signal, axis=-1)[..., :max_beams]
        mask = np.zeros(keep.shape, dtype=bool)
        np.put_along_axis(mask, top, True, axis=-1)
        keep &= mask
    return keep


class ScaledSurrogate:
    """The SCA surrogate of one sensing block in the solver's units (well conditioned).

    In the block's own units the surrogate is, in nats,

        F(x) = sum_i w_i log(1 + (A x)_i) - slope . x + const,

    with x = eta / P^s per kept beam (0 .. Q L / delta), A = a_tot (signal and cross terms over
    the noise, entries from about 1e-1 to 1e7) and w_i = delta / (Q L). Interior-point solvers
    struggle with that (log arguments spanning many decades, constraint rows of very different
    size). The solver instead sees

    * y = x / col (col = Q L / delta[n]: each (slot, BS) row's share of its energy, sum_b y <= 1);
    * each log normalized by its value s_i = 1 + (A x_ref)_i at a reference point:
      log(1 + (A x)_i) = log s_i + log(1/s_i + (A diag(col) y)_i / s_i), the argument about 1
      at x_ref (the SCA point, floored at the row's uniform share so that no s_i collapses to 1
      for a beam that is off);
    * F divided by the MI scale W (ln 2 times the budget in bits), so the objective and the MI
      constraint are O(1).

    :meth:`expression` gives F(col y) / W minus ``offset`` = (sum_i w_i log s_i + const) / W, the
    constant part, which is the same function of y (up to rounding): F(x) / W = expression + offset.
    """

    def __init__(self, a_tot: sp.csr_matrix, col: np.ndarray, weight: np.ndarray, scale_nats: float):
        self.a_tot = sp.csr_matrix(a_tot)
        self.col = np.asarray(col, dtype=float)
        self.weight = np.asarray(weight, dtype=float)
        self.scale = max(float(scale_nats), 1e-12)
        self.a_y = self.a_tot @ sp.diags(self.col)  # (A diag(col)): rows of the log arguments in y

    def expression(
        self, y: cp.Variable, slope: np.ndarray, const: float, x_ref: np.ndarray
    ) -> tuple[cp.Expression, float]:
        """(F(col y) - sum_i w_i log s_i - const) / W as a cvxpy expression, and the offset
        (sum_i w_i log s_i + const) / W, with s = 1 + A x_ref (x_ref (nv,) in the block's units)."""
        s = 1.0 + self.a_tot @ x_ref
        arg = sp.diags(1.0 / s) @ self.a_y
        logs = cp.log(1.0 / s + arg @ y)
        expr = cp.sum(cp.multiply(self.weight / self.scale, logs)) - ((slope * self.col) / self.scale) @ y
        return expr, float(self.weight @ np.log(s) + const) / self.scale

    def surrogate_bits(self, x: np.ndarray, slope: np.ndarray, const: float) -> float:
        """F(x) in bits (numpy), x in the block's units (eta / P^s)."""
        return float(self.weight @ np.log1p(self.a_tot @ x) - slope @ x + const) / LN2


def solve_sensing_power(
    scenario: Scenario,
    traj: np.ndarray,
    delta: np.ndarray,
    eta0: np.ndarray,
    target_bits: float,
    objective: str = "min_power",
    max_sca: int = 4,
    tol: float = 1e-3,
    prune_tol: float = 1e-4,
    max_beams: int | None = 32,
) -> tuple[np.ndarray, BlockResult]:
    """(P2.3) by SCA from ``eta0``.

    Args:
        scenario: the system.
        traj: (N, K, 2) metres.
        delta: (N,) sensing fractions (fixed here).
        eta0: (N, M, B) or (N, M, Q, L) starting sensing powers, W.
        target_bits: the MI the surrogate must reach (R_min, possibly with a margin).
        objective: ``min_power`` (the paper) or ``max_mi``.
        max_sca: cap on SCA iterations.
        tol: relative change of the objective below which SCA stops.
        prune_tol: beam-dropping tolerance (fraction of the budget).
        max_beams: keep at most this many beams per (slot, BS) (None: no cap).

    Returns:
        eta: (N, M, B) W; the block result. When no step succeeds, ``eta`` is ``eta0`` with
        ``ok=False`` (or ``ok=True`` when the SCA already converged at ``eta0``).
    """
    t0 = time.perf_counter()
    sc = scenario
    n_slots, m_bs, n_beams = sc.num_slots, sc.num_bs, sc.num_beams
    p = sc.p_sense_max_w
    delta = np.clip(np.asarray(delta, dtype=float), 0.0, 1.0)
    coef = sensing_coefficients(traj, sc)
    keep = select_beams(coef, delta, sc, target_bits, prune_tol, max_beams)
    idx = -np.ones(keep.shape, dtype=np.int64)
    idx[keep] = np.arange(int(keep.sum()))
    nv = int(keep.sum())
    x_start = flat_beams(np.asarray(eta0, dtype=float), sc) / p
    if nv == 0:
        return x_start * p, BlockResult("infeasible", float("nan"), time.perf_counter() - t0, 0, "", False)
    # rows = kept (n, m, b); the total of row (n,m,b) involves x_(n,j,b) for every kept j
    rn, rm, rb = np.nonzero(keep)
    a = coef.signal[rn, rm, rb] * p / coef.noise_w
    rows_t, cols_t, vals_t = [np.arange(nv)], [np.arange(nv)], [a]
    rows_i, cols_i, vals_i = [], [], []
    for j in range(m_bs):
        col = idx[rn, j, rb]
        ok = (col >= 0) & (rm != j)
        v = coef.cross[rn[ok], rm[ok], j, rb[ok]] * p / coef.noise_w
        for rr, cc, vv in ((rows_t, cols_t, vals_t), (rows_i, cols_i, vals_i)):
            rr.append(np.flatnonzero(ok))
            cc.append(col[ok])
            vv.append(v)
    a_tot = sp.csr_matrix((np.concatenate(vals_t), (np.concatenate(rows_t), np.concatenate(cols_t))), shape=(nv, nv))
    a_int = sp.csr_matrix(
        (
            np.concatenate(vals_i) if vals_i else [],
            (np.concatenate(rows_i), np.concatenate(cols_i)) if rows_i else ([], []),
        ),
        shape=(nv, nv),
    )
    weight = delta[rn] / n_beams  # bits per nat handled below
    # energy: delta[n] sum_b x_nmb <= Q L  -> per (n, m) row over kept beams
    e_rows = rn * m_bs + rm
    energy = sp.csr_matrix((np.full(nv, 1.0), (e_rows, np.arange(nv))), shape=(n_slots * m_bs, nv))
    with np.errstate(divide="ignore"):
        cap = np.where(delta > 0, n_beams / np.where(delta > 0, delta, 1.0), np.inf)
    cap_rows = np.repeat(cap, m_bs)
    if objective not in ("min_power", "max_mi"):
        raise ValueError(f"objective: expected 'min_power' or 'max_mi', got {objective!r}")
    # the solver sees y = x / cap (each (slot, BS) row's share of its energy: sum_b y <= 1)
    x_cap = cap[rn]
    kept_per_row = np.bincount(e_rows, minlength=n_slots * m_bs)
    x_uniform = x_cap / kept_per_row[e_rows]  # the row's energy spread over its kept beams
    scaled = ScaledSurrogate(a_tot, x_cap, weight, LN2 * target_bits)
    y = cp.Variable(nv, nonneg=True, name="y_sense")
    used = np.unique(e_rows)
    cons = [sp.csr_matrix(energy[used]) @ y <= 1.0]

    def true_mi(xk: np.ndarray) -> float:
        full = np.zeros((n_slots, m_bs, n_beams))
        full[keep] = xk * p
        return float(slot_mi(sensing_sinr(coef, full), delta).sum()), full

    xk = np.clip(x_start[keep], 0.0, None)
    # respect the energy cap at the start (it may come from another delta)
    load = np.bincount(e_rows, weights=xk, minlength=n_slots * m_bs)
    scale = np.where(load > cap_rows, cap_rows / np.where(load > 0, load, 1.0), 1.0)
    xk = xk * scale[e_rows]
    mi_k, full_k = true_mi(xk)
    best_obj = xk.sum() if objective == "min_power" else mi_k
    have = objective == "max_mi" or mi_k >= target_bits
    status, solver, value, it = "skipped", "", float("nan"), 0
    log: list[dict] = []
    for it in range(1, max_sca + 1):  # noqa: B007
        interf0 = a_int @ xk
        slope = a_int.T @ (weight / (1.0 + interf0))
        const = float(weight @ (interf0 / (1.0 + interf0) - np.log1p(interf0)))
        # rebuilt on every SCA step: plain constants, no DPP (see the module docstring)
        mi_y, offset = scaled.expression(y, slope, const, np.maximum(xk, x_uniform))
        if objective == "min_power":
            power = x_cap / max(float(xk.sum()), 1e-12)  # sum x / sum x_k
            prob = cp.Problem(cp.Minimize(power @ y), [*cons, mi_y >= 1.0 - offset])
        else:
            prob = cp.Problem(cp.Maximize(mi_y), cons)
        status, solver, _ = solve_problem(prob, log=log, retry_inaccurate=False, ignore_dpp=True)
        if not usable(status) or y.value is None:
            break
        xn = np.clip(y.value, 0.0, None) * x_cap
        load = energy @ xn
        over = np.where(load > cap_rows, cap_rows / np.where(load > 0, load, 1.0), 1.0)
        xn = xn * over[e_rows]
        mi_n, full_n = true_mi(xn)
        value = float(xn.sum() * p) if objective == "min_power" else scaled.surrogate_bits(xn, slope, const)
        if objective == "min_power":
            if mi_n < target_bits:
                break  # solver tolerance: keep the last point that truly meets the budget
            obj = xn.sum()
            improved = obj <= best_obj or not have
            if improved:
                change = abs(best_obj - obj) / max(abs(best_obj), 1e-12)
                xk, mi_k, full_k, best_obj, have = xn, mi_n, full_n, obj, True
                if change <= tol:
                    break
            else:
                break
        else:
            if mi_n < best_obj:
                break
            change = (mi_n - best_obj) / max(abs(best_obj), 1e-12)
            xk, mi_k, full_k, best_obj = xn, mi_n, full_n, mi_n
            if change <= tol:
                break
    ok = have and (usable(status) or it > 1)
    if not have:
        full_k = x_start * p
    return full_k, BlockResult(status, value, time.perf_counter() - t0, it, solver, ok, tuple(log))
