"""The environments' inner allocator: the slot's powers, given the positions and delta.

Agents decide the motion and delta; the powers of the slot come from here. Two modes:

* ``"optimized"`` (default):

  - communication power eta^c (M, K) maximizing the slot's sum rate
    sum_k log2(1 + gamma_k) under the per-BS budgets sum_k eta^c_mk <= P^c_max. The problem
    is nonconvex (interference); :func:`optimize_comm_power` ranks the BS-to-UAV support
    patterns and runs a monotone projected ascent from uniform and from the best patterns,
    accepting only improving steps, so its value is never below uniform's. Tests compare it
    with a cvxpy SCA multi-start solve.
  - sensing power eta^s (M, B) maximizing the slot's radar MI under the energy budget
    delta * sum_b eta^s_mb <= Q L P^s_max: :func:`optimize_sensing_power` runs iterative
    water-filling (each BS water-fills against the interference the other BSs cause, a few
    rounds) and keeps the best of that and uniform.

* ``"uniform"``: eta^c_mk = P^c_max / K, and the sensing energy spread evenly over the beams,
  eta^s_mb = P^s_max / delta (the energy budget used in full).

In both modes the sensing budget per beam is computed with max(delta, DELTA_FLOOR): for
delta below DELTA_FLOOR = 1e-3 the budget is not used in full (eta^s_mb <= 1000 P^s_max), which
keeps powers finite at delta = 0, where the MI is zero whatever the power.

Every function takes leading batch axes ``...`` (one per environment). The two optimized
allocators run as compiled loops (:mod:`coisac_env._allocation_kernels`, numba): no cvxpy on
the step path, and no per-call numpy overhead on arrays of a few dozen numbers. The rates and
MI are always computed by :mod:`coisac_env.physics`.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np
from numba import typed, types

from coisac_env import _allocation_kernels as _kernels
from coisac_env._kernel_calls import as_rows, pick
from coisac_env.errors import InputError
from coisac_env.physics.comm import comm_sinr
from coisac_env.physics.sensing import SensingCoefficients, sensing_sinr
from coisac_env.scenario import Scenario

__all__ = [
    "DELTA_FLOOR",
    "POWER_MODES",
    "comm_objective",
    "uniform_comm_power",
    "optimize_comm_power",
    "ascend_comm_power",
    "support_patterns",
    "support_subsets",
    "sensing_budget",
    "uniform_sensing_power",
    "optimize_sensing_power",
    "sensing_objective",
    "project_capped_simplex",
    "slot_mi_memo",
    "sensing_time_mi",
    "sensing_time_argmax",
]

POWER_MODES = ("optimized", "uniform")
DELTA_FLOOR = 1e-3


# --- communication power ---------------------------------------------------------------------


def uniform_comm_power(gains: np.ndarray, p_max: float) -> np.ndarray:
    """eta^c_mk = P^c_max / K: (..., M, K) W for gains (..., M, K, K)."""
    k = gains.shape[-1]
    return np.full(gains.shape[:-1], p_max / k)


def comm_objective(gains: np.ndarray, comm_power: np.ndarray, noise_w: float) -> np.ndarray:
    """sum_k log2(1 + gamma_k) (...,) for one slot: gains (..., M, K, K), powers (..., M, K),
    with the SINR of :func:`coisac_env.physics.comm.comm_sinr` (the allocator's objective)."""
    return np.log2(1.0 + comm_sinr(gains, comm_power, noise_w)).sum(axis=-1)


def project_capped_simplex(x: np.ndarray, cap: float) -> np.ndarray:
    """Euclidean projection of each row x[..., :] onto {y >= 0, sum(y) <= cap}.

    The allocator's own projection (:func:`coisac_env._allocation_kernels.project_row`, a
    compiled loop) for any leading axes: max(x - theta, 0) with theta = max(0, max_j
    (sum_{i<=j} u_i - cap) / j), u = x sorted in decreasing order.
    """
    x = np.asarray(x, dtype=float)
    out = np.array(x, dtype=np.float64, order="C").reshape(-1, x.shape[-1])
    _kernels.project_rows(out, float(cap))
    return out.reshape(x.shape)


def support_subsets(num_bs: int, num_uavs: int, p_max: float, limit: int = 4096) -> np.ndarray:
    """The per-BS splits of :func:`support_patterns`: (S, K) W, S^M <= limit (S = 0: none).

    All 2^K subsets of the UAVs, each receiving P^c_max split evenly (the empty subset: the
    BS is silent), when (2^K)^M <= limit; otherwise the K + 1 single-UAV-or-silent vertices,
    and when even (K + 1)^M exceeds ``limit``, none.
    """
    subsets = np.array(list(itertools.product((0.0, 1.0), repeat=num_uavs)))  # (2^K, K)
    if len(subsets) ** num_bs > limit:
        subsets = np.vstack([np.zeros(num_uavs), np.eye(num_uavs)])
        if len(subsets) ** num_bs > limit:
            return np.zeros((0, num_uavs))
    return p_max * subsets / np.maximum(subsets.sum(axis=1, keepdims=True), 1.0)


def support_patterns(num_bs: int, num_uavs: int, p_max: float, limit: int = 4096) -> np.ndarray:
    """Candidate starting points: every BS splits P^c_max evenly over a subset of the UAVs.

    Every combination of :func:`support_subsets` over the BSs, in itertools.product order
    (pattern v gives BS m the subset of digit m of v in base S, the last BS fastest).

    Returns:
        (V, M, K) W, V = S^M.
    """
    subsets = support_subsets(num_bs, num_uavs, p_max, limit)
    idx = np.array(list(itertools.product(range(len(subsets)), repeat=num_bs)), dtype=np.intp)
    return subsets[idx.reshape(-1, num_bs)]


@functools.lru_cache(maxsize=16)
def _cached_subsets(num_bs: int, num_uavs: int, p_max: float) -> np.ndarray:
    return support_subsets(num_bs, num_uavs, p_max)


def ascend_comm_power(
    gains: np.ndarray, p_max: float, noise_w: float, init: np.ndarray, iterations: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    """Monotone local ascent of sum_k log2(1 + gamma_k) from ``init`` (see :func:`optimize_comm_power`).

    Each iteration proposes two projected steps, a curvature-scaled (diagonal Newton) one and
    a plain gradient one, each with its own step length (doubled on success, quartered on
    failure; the Newton one capped at 1), and moves to the better one only if it improves the
    objective. The gradient and the diagonal Hessian are those of sum_k ln(T_k / I_k), with
    T_k and I_k the total and the interference-plus-noise power at UAV k.

    Args:
        gains: (..., M, K, K); init: (..., M, K) feasible powers, W.

    Returns:
        eta (..., M, K) W and its objective (...,).
    """
    m, k = gains.shape[-3], gains.shape[-1]
    init = np.asarray(init, dtype=float)
    batch = np.broadcast_shapes(gains.shape[:-3], init.shape[:-2])
    flat = as_rows(gains, (*batch, m, k, k), (-1, m, k, k))
    start = as_rows(init, (*batch, m, k), (-1, m, k))
    eta, val = np.empty_like(start), np.empty(len(start))
    _kernels.comm_ascend(flat, float(p_max), float(noise_w), start, int(iterations), eta, val)
    return eta.reshape(*batch, m, k), val.reshape(batch)


def optimize_comm_power(
    gains: np.ndarray,
    p_max: float,
    noise_w: float,
    iterations: int = 12,
    num_starts: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Communication powers maximizing one slot's sum of log2(1 + gamma_k).

    The problem is nonconvex: at high SINR a little interference costs more than a lot of
    extra signal brings, so the best allocations often switch links off. The allocator
    therefore (1) scores every support pattern of :func:`support_patterns` (each BS splitting
    its budget evenly over a subset of UAVs), (2) runs :func:`ascend_comm_power` from uniform
    and from the ``num_starts`` best patterns (ties to the earlier pattern), and (3) keeps the
    best result (ties to the earlier start). Every ascent is monotone and uniform is one of
    the starts, so the value is never below uniform's. Compiled loops
    (:mod:`coisac_env._allocation_kernels`), one environment at a time.

    Args:
        gains: (..., M, K, K) MRT gains of one slot
            (:func:`coisac_env.physics.comm.channel_gains` with N = 1, slot axis dropped).
        p_max: P^c_max, W.
        noise_w: sigma_k^2, W.
        iterations: ascent iterations per start.
        num_starts: how many of the best patterns to start from (besides uniform).

    Returns:
        eta: (..., M, K) W, and its objective (...,) in bits/s/Hz (before the (1 - delta) factor).
    """
    m, k = gains.shape[-3], gains.shape[-1]
    subsets = _cached_subsets(m, k, float(p_max))
    batch = gains.shape[:-3]
    flat = as_rows(gains, gains.shape, (-1, m, k, k))
    eta, val = np.empty((len(flat), m, k)), np.empty(len(flat))
    starts = min(int(num_starts), len(subsets) ** m if len(subsets) else 0)
    kernel = pick(_kernels.comm_allocate, _kernels.comm_allocate_parallel, len(flat), _kernels.PARALLEL_FROM)
    kernel(flat, float(p_max), float(noise_w), subsets, starts, int(iterations), eta, val)
    return eta.reshape(*batch, m, k), val.reshape(batch)


# --- sensing power ---------------------------------------------------------------------------


def sensing_budget(delta: np.ndarray, scenario: Scenario) -> np.ndarray:
    """Per-BS sensing power budget sum_b eta^s_mb = Q L P^s_max / max(delta, DELTA_FLOOR), W."""
    return scenario.num_beams * scenario.p_sense_max_w / np.maximum(np.asarray(delta, dtype=float), DELTA_FLOOR)


def uniform_sensing_power(delta: np.ndarray, scenario: Scenario) -> np.ndarray:
    """eta^s_mb = P^s_max / max(delta, DELTA_FLOOR) on every beam: (..., M, B) for delta (...,)."""
    per_beam = sensing_budget(delta, scenario) / scenario.num_beams
    shape = (*np.shape(delta), scenario.num_bs, scenario.num_beams)
    return np.broadcast_to(np.asarray(per_beam)[..., None, None], shape).copy()


def sensing_objective(coef: SensingCoefficients, sensing_power: np.ndarray) -> np.ndarray:
    """sum_m sum_b log2(1 + gamma^s_mb) (...,) for one slot (the MI before delta / (Q L))."""
    return np.log2(1.0 + sensing_sinr(coef, sensing_power)).sum(axis=(-2, -1))


def optimize_sensing_power(
    coef: SensingCoefficients,
    delta: np.ndarray,
    scenario: Scenario,
    rounds: int = 2,
    exact_value: bool = True,
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Sensing powers maximizing one slot's MI under the energy budget.

    Iterative water-filling: starting from uniform, each BS water-fills its budget against
    noise plus the interference of the other BSs' current powers, ``rounds`` times; the best
    of the iterates (uniform included, ties to the earlier) by the exact objective is
    returned, so the result is never below uniform. Without interference (one BS) one round
    is the exact optimum. Compiled loops (:mod:`coisac_env._allocation_kernels`).

    Args:
        coef: one slot's :class:`~coisac_env.physics.sensing.SensingCoefficients`, signal (..., M, B).
        delta: (...,) sensing fractions.
        scenario: the system.
        rounds: water-filling rounds.
        exact_value: compute the returned objective exactly (a logarithm per beam); False
            returns the score the iterates were ranked by (the same to about 1e-13 relative
            for SINRs that are not tiny; the environments, which recompute the MI with
            :mod:`coisac_env.physics`, skip the exact pass).
        out: an optional C-contiguous float64 array (..., M, B) for eta^s, written and returned.

    Returns:
        eta^s: (..., M, B) W, and its objective (...,) sum_m sum_b log2(1 + gamma^s_mb).
    """
    shape = coef.signal.shape
    m, b = shape[-2:]
    lead = shape[:-2]
    budget = as_rows(sensing_budget(delta, scenario), lead, (-1,))
    signal = as_rows(coef.signal, shape, (-1, m, b))
    cross = as_rows(coef.cross, (*lead, m, m, b), (-1, m, m, b))
    eta = np.empty(signal.shape) if out is None else out.reshape(signal.shape)
    val = np.empty(len(signal))
    kernel = pick(_kernels.sensing_allocate, _kernels.sensing_allocate_parallel, len(signal), _kernels.PARALLEL_FROM)
    kernel(signal, cross, float(coef.noise_w), budget, int(rounds), bool(exact_value), eta, val)
    return eta.reshape(shape), val.reshape(shape[:-2])


# --- the sensing-time block's slot MI ----------------------------------------------------------


def _slot_inputs(coef: SensingCoefficients, eta_unit: np.ndarray | None) -> tuple:
    """signal (N, M, B), cross (N, M, J, B), eta_unit (N, M, B) (zeros (N, 1, 1) when None), has_unit."""
    signal = np.ascontiguousarray(coef.signal, dtype=np.float64)
    cross = np.ascontiguousarray(coef.cross, dtype=np.float64)
    if signal.ndim != 3 or cross.shape != (*signal.shape[:2], signal.shape[1], signal.shape[2]):
        raise InputError(f"coef: expected signal (N, M, B) and cross (N, M, M, B), got {signal.shape}, {cross.shape}")
    if eta_unit is None:
        return signal, cross, np.zeros((signal.shape[0], 1, 1)), False
    unit = np.ascontiguousarray(eta_unit, dtype=np.float64)
    if unit.shape != signal.shape:
        raise InputError(f"eta_unit: expected shape {signal.shape}, got {unit.shape}")
    return signal, cross, unit, True


def slot_mi_memo() -> typed.Dict:
    """An empty memo for :func:`sensing_time_argmax`: (slot, delta) -> MI_n(delta), bits.

    One memo belongs to one set of coefficients and powers (one block solve).
    """
    return typed.Dict.empty(key_type=types.UniTuple(types.float64, 2), value_type=types.float64)


def sensing_time_mi(
    coef: SensingCoefficients,
    delta: np.ndarray,
    scenario: Scenario,
    eta_unit: np.ndarray | None = None,
    rounds: int = 2,
    powers: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The sensing-time block's per-slot MI curve MI_n(d) at every (p, n) of ``delta``, one compiled call.

    MI_n(d) is the better (by the slot MI d/(Q L) sum_mb log2(1 + gamma^s_mb)) of the
    water-filling of :func:`optimize_sensing_power` at d (``rounds`` rounds) and, when
    ``eta_unit`` is given, the powers eta_unit / d; 0 at d = 0 (clipped to [0, 1]). The MI is
    the water-filling's ranking score (:func:`coisac_env._allocation_kernels._sensing_score`):
    the exact sum to about 1e-13 relative.

    Args:
        coef: the trajectory's coefficients, signal (N, M, B) and cross (N, M, M, B).
        delta: (P, N) sensing fractions.
        scenario: the system (Q L P^s_max is the slot's sensing energy).
        eta_unit: optional (N, M, B) W, powers per unit delta (eta d = eta_unit).
        rounds: water-filling rounds.
        powers: also return the chosen powers.

    Returns:
        MI (P, N) bits and, with ``powers``, the powers (P, N, M, B) W (else None).
    """
    signal, cross, unit, has_unit = _slot_inputs(coef, eta_unit)
    d = np.ascontiguousarray(np.asarray(delta, dtype=np.float64))
    if d.ndim != 2 or d.shape[1] != signal.shape[0]:
        raise InputError(f"delta: expected shape (P, {signal.shape[0]}), got {d.shape}")
    mi = np.empty(d.shape)
    eta = np.empty((*d.shape, *signal.shape[1:])) if powers else np.empty((1, 1, 1, 1))
    energy = scenario.num_beams * scenario.p_sense_max_w
    _kernels.slot_mi_table(
        signal, cross, float(coef.noise_w), unit, has_unit, energy, DELTA_FLOOR, int(rounds), d, bool(powers), mi, eta
    )
    return mi, (eta if powers else None)


def sensing_time_argmax(
    coef: SensingCoefficients,
    r: np.ndarray,
    lam: float,
    grid: np.ndarray,
    mi_grid: np.ndarray,
    scenario: Scenario,
    eta_unit: np.ndarray | None = None,
    refine: int = 16,
    memo: typed.Dict | None = None,
    rounds: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """argmax_d -d r_n + lam MI_n(d) per slot (MI_n of :func:`sensing_time_mi`), one compiled call.

    The best point of ``grid`` (G,) by ``mi_grid`` (G, N) (the first of ties), then ``refine``
    ternary steps in the bracket of its grid neighbours; the bracket's midpoint replaces the
    grid point only if strictly better. ``memo`` (:func:`slot_mi_memo`, for the same coef and
    eta_unit) keeps every MI evaluated, so calls at nearby multipliers that retrace a ternary
    path cost nothing there.

    Returns:
        d (N,) and MI_n(d) (N,) bits.
    """
    signal, cross, unit, has_unit = _slot_inputs(coef, eta_unit)
    n = signal.shape[0]
    r = np.ascontiguousarray(r, dtype=np.float64)
    grid = np.ascontiguousarray(grid, dtype=np.float64)
    mi_grid = np.ascontiguousarray(mi_grid, dtype=np.float64)
    if r.shape != (n,) or mi_grid.shape != (grid.shape[0], n):
        raise InputError(f"r, mi_grid: expected ({n},) and ({grid.shape[0]}, {n}), got {r.shape}, {mi_grid.shape}")
    memo = slot_mi_memo() if memo is None else memo
    d, mi = np.empty(n), np.empty(n)
    energy = scenario.num_beams * scenario.p_sense_max_w
    _kernels.slot_argmax(
        signal, cross, float(coef.noise_w), unit, has_unit, energy, DELTA_FLOOR, int(rounds),
        r, float(lam), grid, mi_grid, int(refine), memo, d, mi,
    )  # fmt: skip
    return d, mi
