"""A rigorous upper bound on the mission sum rate of (P1): :func:`upper_bound`.

The bound holds for every plan that :func:`coisac_env.physics.evaluate` calls feasible (any
trajectory meeting start, end and speed, any powers within the budgets, any delta meeting the
radar-MI budget, all to the checker's tolerances), so ``plan sum rate <= bound`` always and
``(bound - plan) / bound`` (:func:`certified_gap`) certifies how far a plan can be from optimal.

The argument (each step is an upper bound; docs/optimizer.md, "Upper bound", says the same)
---------------------------------------------------------------------------------------------
Write A_n = sum_k log2(1 + gamma_k[n]), I_n = (1/B) sum_m sum_b log2(1 + gamma^s_mb[n])
(B = Q L), so that the objective is J = sum_n (1 - delta_n) A_n and the MI is sum_n delta_n I_n.
Tolerances: a feasible plan may exceed each cap by the checker's REL_TOL, so every budget
below is inflated (P~ = P^c_max (1 + tol), E = B P^s_max (1 + tol), step s = V_max tau (1 + tol)
+ 1e-6 m, R~ = R_min (1 - tol), delta in [-tol, 1 + tol], start and end within 1e-6 m).

1. **Weak duality on the MI budget.** For every lam >= 0 and feasible plan,
   J <= J + lam (MI - R~) = sum_n [(1 - delta_n) A_n + lam delta_n I_n] - lam R~.
2. **Interference dropped.** gamma_k <= sum_m eta_mk G_mkk / sigma^2 (interference >= 0) and
   gamma^s_mb <= a_mb eta_mb / sigma_m^2 with a_mb = sum_k beta^s_mmk S_mkb^2.
3. **Shared comm budget, dualized.** For fixed positions the interference-free sum rate under
   sum_k eta_mk <= P~ is at most, for every mu_m[n] >= 0 (weak duality again, with the implied
   box 0 <= eta_mk <= P~ kept),
   sum_m mu_m P~ + sum_k phi_k,  phi_k = max_{0 <= eta_k <= P~} log2(1 + sum_m eta_mk x_mk) - sum_m mu_m eta_mk,
   x_mk = G_mkk / sigma^2. phi_k is a one-UAV problem solved exactly (a fractional knapsack
   in the received SNR s: log2(1 + s) minus a piecewise-linear convex cost, maximized over the
   clipped stationary point of each piece). With mu = 0 it is log2(1 + P~ sum_m x_mk): every BS
   at full power to every UAV. Since (1 - delta) <= (1 - delta)^+ <= 1 + tol and the bracket
   is >= A_n >= 0, (1 - delta) A_n <= (1 + tol) sum_m mu_m P~ + sum_k (1 - delta)^+ phi_k.
4. **MI split over UAVs.** log2(1 + sum_k y_k) <= sum_k log2(1 + y_k) (y >= 0), and a max of a
   sum is at most the sum of the maxima, so for delta > 0 (budget sum_b eta_mb <= E / delta)
   delta I_n <= sum_k h_k(delta),  h_k(delta) = (delta / B) sum_m W_mk(E / delta),
   W_mk(P) = max_{sum_b p_b <= P} sum_b log2(1 + a_mkb p_b / sigma_m^2) (water-filling), with
   a_mkb = beta^s_mmk S_mkb^2 UAV k's own term. For delta <= 0 the MI term is <= 0.
   h_k is concave (the perspective of the concave W), so every tangent line is above it; the
   bound uses the envelope of J tangents (at geometric points delta_j); on the piece of
   [0, 1 + tol] where tangent j is used, the maximum over delta of the linear
   (1 - delta)^+ phi + lam * tangent_j(delta) sits at a piece end, so the per-slot maximum
   over delta is a maximum over a few (coefficient, value) pairs: exact for the envelope.
5. **delta decoupled per UAV.** max_delta sum_k f_k(delta) <= sum_k max_{delta_k} f_k(delta_k).
6. **Positions on a grid, separation dropped.** Each UAV's positions are relaxed to cells of a
   square grid (side ``cell_m``): the reward of a cell is the reward's maximum over the cell,
   bounded from above: x_mk and beta^s_mmk fall with the distance, so they use the cell's
   nearest point to BS m; S_mkb = F_Nx(Phi - Phi_b) F_Ny(Omega - Omega_b) / Np uses the
   largest Fejer value over the interval of direction cosines the cell spans (the interval
   ends are found among six points of the cell's edges: Phi is increasing in x and monotone
   in |y - v_y|), bounded by the smaller of two bounds (:func:`fejer_interval_max`): the main
   lobe (monotone up to the first null) and the 1 / sin^2 envelope beyond it; and the largest
   sin^2(n h) over the interval over sin^2 of its distance to the nearest peak. A move between
   two cells is allowed when some pair of their points is within s; the start (end) cells are
   those within 1e-6 m of q^I (q^F), and a cell is usable at slot n only within n s of q^I and
   (N - 1 - n) s of q^F. Every feasible trajectory's cell sequence is then a path of the
   per-UAV dynamic program (DP).
7. The bound L(lam, mu) = (1 + tol) P~ sum_{n,m} mu_m[n] + sum_k DP_k(lam, mu) - lam R~ is valid
   for every lam >= 0, mu >= 0; it is convex in (lam, mu) and is minimized numerically
   (golden section in lam at mu = 0, then projected subgradient steps in (lam, mu)); the
   returned value is the smallest bound evaluated, so the search only affects tightness.

Floating-point rounding (about 1e-12 relative) is covered by a final factor 1 + 1e-9, and the
grid's geometric tests (moves, reach, start and end cells) allow 1e-9 relative slack.

What the bound ignores (its slack): interference (the largest term), the separation
constraint, the per-UAV split of delta, of the sensing energy and of the MI, and the grid.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit, vectorize

from coisac_env.errors import InputError
from coisac_env.physics._kernels import fejer_sin
from coisac_env.physics.comm import path_gain
from coisac_env.physics.constraints import POS_TOL_M, REL_TOL
from coisac_env.physics.geometry import codebook_cosines
from coisac_env.physics.sensing import radar_gains
from coisac_env.scenario import Scenario

__all__ = ["BoundOptions", "UpperBound", "upper_bound", "certified_gap", "fejer_interval_max"]

#: Relative safety factor on the final value (covers floating-point rounding).
ROUNDING_MARGIN = 1e-9
#: Relative slack on the grid's geometric tests (moves, reach, start and end cells), so that
#: floating-point cell edges never exclude a feasible position or move.
GEOMETRY_SLACK = 1e-9
#: First mu step, in units of 1 / (P^c_max ln 2) (about the marginal rate per watt at full power).
MU_STEP = 0.3
#: First lam step, relative to the lam of the first (mu = 0) search.
LAM_STEP = 0.1
_LN2 = math.log(2.0)


@dataclass(frozen=True)
class BoundOptions:
    """Options of :func:`upper_bound` (each only affects tightness and time, never validity).

    Attributes:
        cell_m: grid cell side, metres (smaller: tighter and slower).
        num_tangents: tangent points of the concave MI bound h_k(delta).
        delta_min: the smallest tangent point (the others are geometric up to 1 + tol).
        lam_evals: dual-function evaluations of the golden-section search in lam (at mu = 0).
        mu_iters: projected subgradient steps on (lam, mu), mu the per-slot, per-BS comm
            multipliers (0: mu = 0, i.e. every BS at full power to every UAV).
        chunk_cells: cells processed at once in the sensing precomputation (memory).
        max_cells: the most cells of one UAV's grid: larger missions get larger cells (the
            side used is reported in :attr:`UpperBound.cell_m`).
    """

    cell_m: float = 5.0
    num_tangents: int = 24
    delta_min: float = 1e-4
    lam_evals: int = 12
    mu_iters: int = 40
    chunk_cells: int = 2048
    max_cells: int = 250_000

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cell_m) and self.cell_m > 0):
            raise InputError(f"cell_m: must be a positive number, got {self.cell_m!r}")
        if not (isinstance(self.num_tangents, int) and self.num_tangents >= 2):
            raise InputError(f"num_tangents: must be an integer >= 2, got {self.num_tangents!r}")
        if not (math.isfinite(self.delta_min) and 0 < self.delta_min < 1):
            raise InputError(f"delta_min: must be in (0, 1), got {self.delta_min!r}")
        for name in ("lam_evals", "chunk_cells", "max_cells"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise InputError(f"{name}: must be an integer >= 1, got {getattr(self, name)!r}")
        if not (isinstance(self.mu_iters, int) and self.mu_iters >= 0):
            raise InputError(f"mu_iters: must be an integer >= 0, got {self.mu_iters!r}")


@dataclass(frozen=True)
class UpperBound:
    """An upper bound on the mission sum rate and how it was obtained.

    Attributes:
        value: the bound, bits/s/Hz summed over slots (>= every feasible plan's sum rate).
        rate_part: the bound without the MI budget (lam = 0 at the returned mu): an upper
            bound on the sum rate of any plan, MI budget or not (it is also >= ``value``).
        sensing_part: rate_part - value >= 0: how much the MI budget lowers the bound (a
            property of the relaxation, not a proven lower bound on the true cost of sensing).
        lam: the MI multiplier of the returned bound, bits/s/Hz per bit.
        mu: (N, M) the comm-budget multipliers of the returned bound, bits/s/Hz per W.
        per_uav: (K,) each UAV's DP value at (lam, mu).
        cell_m: grid cell side, metres.
        grid_cells: cells over all UAVs' grids.
        evaluations: dual-function evaluations.
        time_s: wall time, seconds.
        method: one line naming the relaxations.
    """

    value: float
    rate_part: float
    sensing_part: float
    lam: float
    mu: np.ndarray
    per_uav: tuple[float, ...]
    cell_m: float
    grid_cells: int
    evaluations: int
    time_s: float
    method: str
    history: tuple[float, ...] = field(default=(), repr=False)

    def to_dict(self) -> dict:
        """JSON-ready fields (``mu`` as a nested list)."""
        return {
            "value": float(self.value),
            "rate_part": float(self.rate_part),
            "sensing_part": float(self.sensing_part),
            "lam": float(self.lam),
            "mu": np.asarray(self.mu).tolist(),
            "per_uav": [float(v) for v in self.per_uav],
            "cell_m": float(self.cell_m),
            "grid_cells": int(self.grid_cells),
            "evaluations": int(self.evaluations),
            "time_s": float(self.time_s),
            "method": self.method,
        }


def certified_gap(plan_sum_rate: float, bound: UpperBound | float) -> float:
    """(bound - plan) / bound: the plan is within this fraction of the optimum (>= 0 when valid).

    Args:
        plan_sum_rate: a feasible plan's sum rate, bits/s/Hz summed over slots.
        bound: an :class:`UpperBound` or its value.

    Raises:
        InputError: a non-finite rate, or a bound that is not positive and finite.
    """
    value = float(bound.value if isinstance(bound, UpperBound) else bound)
    rate = float(plan_sum_rate)
    if not math.isfinite(rate):
        raise InputError(f"plan_sum_rate: must be finite, got {plan_sum_rate!r}")
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"bound: must be positive and finite, got {value!r}")
    return (value - rate) / value


# --- cell maxima of the physics ------------------------------------------------------------


@njit(cache=True)
def _fejer_bound(h_lo, h_hi, n):
    """An upper bound on F_n = sin^2(n h) / sin^2(h) over h in [h_lo, h_hi] (see :func:`fejer_interval_max`)."""
    nn = float(n * n)
    k_up = math.ceil(h_lo / math.pi)  # the first peak j pi at or above h_lo
    if k_up * math.pi <= h_hi:
        return nn
    d = min(h_lo - (k_up - 1.0) * math.pi, k_up * math.pi - h_hi)
    d = min(max(d, 0.0), 0.5 * math.pi)
    first_null = math.pi / n
    s = math.sin(max(d, first_null))
    bound = nn if s * s * nn <= 1.0 else 1.0 / (s * s)  # min(n^2, 1 / sin^2) beyond the main lobe
    if d < first_null:
        bound = max(fejer_sin(math.sin(d), math.sin(n * d), n), bound)
    # product bound: max sin^2(n h) over the interval / sin^2(d)
    x_lo, x_hi = n * h_lo, n * h_hi
    j = math.ceil(x_lo / math.pi - 0.5)  # the first odd multiple of pi / 2 at or above x_lo
    if (j + 0.5) * math.pi <= x_hi:
        top = 1.0
    else:
        top = max(math.sin(x_lo) ** 2, math.sin(x_hi) ** 2)
    sd = math.sin(d)
    if sd > 0.0 and top < bound * sd * sd:
        bound = top / (sd * sd)
    return bound


@vectorize(cache=True)
def _fejer_bound_ufunc(h_lo, h_hi, n):
    return _fejer_bound(h_lo, h_hi, n)


def fejer_interval_max(x_lo: np.ndarray, x_hi: np.ndarray, n: int, u: float) -> np.ndarray:
    """An upper bound on max F_n(x) over x in [x_lo, x_hi] (elementwise, x_lo <= x_hi).

    F_n(x) = sin^2(n h) / sin^2(h), h = u x / 2 (:func:`coisac_env.physics.geometry.fejer`; the
    value inside the main lobe comes from the physics' own compiled kernel
    ``coisac_env.physics._kernels.fejer_sin``), is pi-periodic in h with peaks n^2 at h = j pi.
    With d the distance in h from the interval to the nearest peak (0 when it contains one):
    F is decreasing in the distance to the peak up to the first null pi / n, and
    F <= 1 / sin^2(h) everywhere, so max F <= max(F(d) if d < pi / n, min(n^2, 1 / sin^2(max(d, pi / n)))).
    Also max F <= (max of sin^2(n h) over the interval) / sin^2(d) (1 where n h crosses an odd
    multiple of pi / 2, else the larger end value): exact for a point, tight near nulls. The
    smaller of the two is returned.
    """
    half = 0.5 * u
    return _fejer_bound_ufunc(half * np.asarray(x_lo, dtype=float), half * np.asarray(x_hi, dtype=float), n)


def _cosine_range(
    x0: np.ndarray, x1: np.ndarray, y0: np.ndarray, y1: np.ndarray, bs: np.ndarray, alt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ranges of Phi = (x - v_x) / D and Omega = (y - v_y) / D over cells [x0, x1] x [y0, y1].

    Args:
        x0, x1: (C,) cell x bounds; y0, y1: (C,) y bounds, metres.
        bs: (M, 2) BS positions; alt: the UAV's altitude, metres.

    Returns:
        phi_lo, phi_hi, omega_lo, omega_hi: each (C, M).

    Phi is increasing in x; on an edge of fixed x it is monotone in |y - v_y|, so its extremes
    are among x in {x0, x1} times y in {y0, y1, clip(v_y, y0, y1)} (and likewise for Omega).
    """

    def extremes(a0, a1, b0, b1, va, vb):
        # the cosine along axis a: (a - va) / sqrt(alt^2 + (a - va)^2 + (b - vb)^2)
        a = np.stack([a0, a1])[:, :, None] - va[None, None, :]  # (2, C, M)
        bc = np.stack(
            [b0[:, None] - vb, b1[:, None] - vb, np.clip(vb[None, :], b0[:, None], b1[:, None]) - vb]
        )  # (3, C, M)
        val = a[:, None] / np.sqrt(alt * alt + a[:, None] ** 2 + bc[None] ** 2)  # (2, 3, C, M)
        return val.min(axis=(0, 1)), val.max(axis=(0, 1))

    phi_lo, phi_hi = extremes(x0, x1, y0, y1, bs[:, 0], bs[:, 1])
    om_lo, om_hi = extremes(y0, y1, x0, x1, bs[:, 1], bs[:, 0])
    return phi_lo, phi_hi, om_lo, om_hi


def _nearest_sq(x0, x1, y0, y1, pts: np.ndarray) -> np.ndarray:
    """(C, P) squared distance from each cell's closest point to each point (P, 2)."""
    dx = np.maximum(np.maximum(x0[:, None] - pts[:, 0], pts[:, 0] - x1[:, None]), 0.0)
    dy = np.maximum(np.maximum(y0[:, None] - pts[:, 1], pts[:, 1] - y1[:, None]), 0.0)
    return dx * dx + dy * dy


# --- per-UAV grid -------------------------------------------------------------------------


@dataclass
class _Grid:
    """One UAV's grid: cells [x0 + i h, x0 + (i+1) h] x [y0 + j h, ...], flattened (i, j)."""

    x0: float
    y0: float
    nx: int
    ny: int
    h: float

    @property
    def size(self) -> int:
        return self.nx * self.ny

    def bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        i, j = np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="ij")
        xl = self.x0 + i.ravel() * self.h
        yl = self.y0 + j.ravel() * self.h
        return xl, xl + self.h, yl, yl + self.h


def _make_grid(start: np.ndarray, end: np.ndarray, reach: float, h: float) -> _Grid:
    """A grid covering the ellipse {q : |q - start| + |q - end| <= reach} (every position)."""
    a = 0.5 * reach
    c = 0.5 * float(np.linalg.norm(end - start))
    b = math.sqrt(max(a * a - c * c, 0.0))
    centre = 0.5 * (start + end)
    u = (end - start) / (2 * c) if c > 0 else np.array([1.0, 0.0])
    ex = math.sqrt((a * u[0]) ** 2 + (b * u[1]) ** 2)
    ey = math.sqrt((a * u[1]) ** 2 + (b * u[0]) ** 2)
    x0, y0 = centre[0] - ex - h, centre[1] - ey - h
    nx = int(math.ceil((2 * ex + 2 * h) / h))
    ny = int(math.ceil((2 * ey + 2 * h) / h))
    return _Grid(float(x0), float(y0), nx, ny, h)


def _stencil(h: float, step: float) -> list[tuple[int, int]]:
    """Row offsets of the move disc: [(dj, w)], cells (di, dj) with |di| <= w are reachable.

    Cells at offset (di, dj) have points within ``step`` iff
    h * hypot(max(|di| - 1, 0), max(|dj| - 1, 0)) <= step.
    """
    step = step * (1.0 + GEOMETRY_SLACK)
    r = int(math.floor(step / h)) + 1
    rows = []
    for dj in range(-r, r + 1):
        gy = max(abs(dj) - 1, 0)
        if gy * h > step:
            continue
        w = 0  # the largest |di| allowed in this row
        while h * math.hypot(w, gy) <= step:  # does |di| = w + 1 qualify?
            w += 1
        rows.append((dj, w))
    return rows


# --- water-filling and the concave MI bound ---------------------------------------------


@njit(cache=True)
def _water_fill_rows(
    lo_hi: np.ndarray,
    beam_x: np.ndarray,
    beam_y: np.ndarray,
    map_x: np.ndarray,
    map_y: np.ndarray,
    mono: np.ndarray,
    nx: int,
    ny: int,
    half_u: float,
    inv_np: float,
    budgets: np.ndarray,
    value: np.ndarray,
    level: np.ndarray,
) -> None:
    """Water-filling over the beams of every (cell, BS) row, with the cell-max beam gains.

    Args:
        lo_hi: (R, 4) Phi_lo, Phi_hi, Omega_lo, Omega_hi of each row's cell seen from its BS.
        beam_x, beam_y: the distinct codebook cosines Phi_b and Omega_b; map_x, map_y: (B,)
            beam b's index in each.
        mono: (R,) beta^s_mm at the cell's nearest point over sigma_m^2 (1 / W).
        budgets: (T,) ascending total powers P, W.
        value, level: (R, T) outputs: W(P) = max_{sum p <= P} sum_b log2(1 + g_b p_b), bits, with
            g_b = mono (F_Nx-bound F_Ny-bound / Np)^2, and its water level nu (W'(P) = 1 / (nu ln 2)).
    """
    n_b = map_x.shape[0]
    inv = np.empty(n_b)
    fx = np.empty(beam_x.shape[0])
    fy = np.empty(beam_y.shape[0])
    for r in range(lo_hi.shape[0]):
        for i in range(beam_x.shape[0]):
            fx[i] = _fejer_bound(half_u * (lo_hi[r, 0] - beam_x[i]), half_u * (lo_hi[r, 1] - beam_x[i]), nx)
        for i in range(beam_y.shape[0]):
            fy[i] = _fejer_bound(half_u * (lo_hi[r, 2] - beam_y[i]), half_u * (lo_hi[r, 3] - beam_y[i]), ny)
        for b in range(n_b):
            g = fx[map_x[b]] * fy[map_y[b]] * inv_np
            inv[b] = 1.0 / max(mono[r] * g * g, 1e-300)  # never 1 / 0 (a larger gain stays a bound)
        inv.sort()
        j = 1  # active beams; beam j+1 joins when P > (j+1) inv_{j+1} - sum_{i<=j+1} inv_i
        csum = inv[0]
        clog = math.log2(inv[0])
        for t in range(budgets.shape[0]):
            p = budgets[t]
            while j < n_b and (j + 1) * inv[j] - (csum + inv[j]) < p:
                csum += inv[j]
                clog += math.log2(inv[j])
                j += 1
            nu = (p + csum) / j
            level[r, t] = nu
            value[r, t] = j * math.log2(nu) - clog


def _delta_candidates(h: np.ndarray, dh: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-slot delta candidates of the concave MI bound's tangent envelope.

    Args:
        h, dh: (C, T) h(delta_t) and h'(delta_t) at the tangent points ``points`` (T,).

    Returns:
        coef (C, V) = (1 - v)^+ and value (C, V): for every delta in [-tol, 1 + tol],
        (1 - delta)^+ phi + lam * MI-bound(delta) <= max_v coef_v phi + lam value_v
        for phi >= 0, lam >= 0 (see the module docstring, step 4).
    """
    c, t = h.shape
    icpt = h - dh * points  # tangent t: icpt_t + dh_t * delta
    with np.errstate(divide="ignore", invalid="ignore"):
        v = (icpt[:, 1:] - icpt[:, :-1]) / (dh[:, :-1] - dh[:, 1:])
    v = np.where(np.isfinite(v), v, points[:-1])
    v = np.clip(v, points[:-1], points[1:])  # (C, T-1): the break between tangents t and t+1
    left = icpt[:, :-1] + dh[:, :-1] * v
    right = icpt[:, 1:] + dh[:, 1:] * v
    verts = np.concatenate([np.zeros((c, 1)), v, np.full((c, 1), points[-1])], axis=1)
    vals = np.concatenate(
        [icpt[:, :1], np.maximum(left, right), (icpt[:, -1] + dh[:, -1] * points[-1])[:, None]], axis=1
    )
    coef = np.maximum(1.0 - verts, 0.0)
    # delta in [-tol, 0]: comm factor up to 1 + tol, MI term <= 0
    coef = np.concatenate([coef, np.full((c, 1), 1.0 + REL_TOL)], axis=1)
    vals = np.concatenate([vals, np.zeros((c, 1))], axis=1)
    return coef, vals


def _sensing_table(
    scenario: Scenario, k: int, bounds, opts: BoundOptions, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(coef, value) of :func:`_delta_candidates` for every cell of UAV k's grid (step 4)."""
    sc = scenario
    arr = sc.array
    beam_x, map_x = np.unique(codebook_cosines(sc)[0], return_inverse=True)
    beam_y, map_y = np.unique(codebook_cosines(sc)[1], return_inverse=True)
    bs = sc.bs_xy
    alt = float(sc.altitudes[k])
    energy = sc.num_beams * sc.p_sense_max_w * (1.0 + REL_TOL)
    budgets = energy / points  # descending
    order = np.argsort(budgets)
    x0, x1, y0, y1 = bounds
    coefs, vals = [], []
    for s in range(0, len(x0), opts.chunk_cells):
        sl = slice(s, s + opts.chunk_cells)
        lo_hi = np.stack(_cosine_range(x0[sl], x1[sl], y0[sl], y1[sl], bs, alt), axis=-1)  # (C, M, 4)
        dmin = np.sqrt(_nearest_sq(x0[sl], x1[sl], y0[sl], y1[sl], bs) + alt * alt)  # (C, M)
        rg = radar_gains(dmin[:, :, None], sc.radar_ref_gain)  # (C, J, M, 1)
        mono = np.diagonal(rg[..., 0], axis1=1, axis2=2) / sc.noise_bs_w  # beta^s_mm at the nearest point
        c, m = mono.shape
        w = np.empty((c * m, len(budgets)))
        nu = np.empty_like(w)
        _water_fill_rows(
            np.ascontiguousarray(lo_hi.reshape(c * m, 4)), beam_x, beam_y, map_x.astype(np.intp),
            map_y.astype(np.intp), np.ascontiguousarray(mono.reshape(-1)),
            arr.nx, arr.ny, np.pi * arr.spacing_wavelengths, 1.0 / arr.num_elements, budgets[order], w, nu,
        )  # fmt: skip
        inv_order = np.argsort(order)
        w, nu = w[:, inv_order].reshape(c, m, -1), nu[:, inv_order].reshape(c, m, -1)
        h = points / sc.num_beams * w.sum(axis=1)  # (C, T)
        dh = (w - budgets / (nu * _LN2)).sum(axis=1) / sc.num_beams  # h'(delta) = W - P W'(P)
        cf, vl = _delta_candidates(h, dh, points)
        coefs.append(cf)
        vals.append(vl)
    return np.concatenate(coefs), np.concatenate(vals)


# --- the comm term -------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _knapsack(x, mu, p_cap, order, eta):
    """phi = max_{0 <= eta <= p_cap} log2(1 + sum_m eta_m x_m) - sum_m mu_m eta_m, exactly (step 3).

    Args:
        x: (M,) SNR per watt x_m >= 0 (1 / W); mu: (M,) multipliers >= 0; p_cap: the box, W.
        order: (M,) int scratch; eta: (M,) output, the maximizer, W.

    With rho_m = mu_m / x_m sorted ascending, the cheapest way to reach the received SNR s
    fills BSs in that order (a fractional knapsack): cost(s) is piecewise linear and convex,
    so log2(1 + s) - cost(s) is concave and its maximum is the best clipped stationary point
    s* = 1 / (rho ln 2) - 1 of the pieces (s = 0, phi = 0, included).
    """
    m = x.shape[0]
    cnt = 0
    for i in range(m):
        if x[i] > 0.0:
            rho = mu[i] / x[i]
            j = cnt
            while j > 0 and mu[order[j - 1]] / x[order[j - 1]] > rho:
                order[j] = order[j - 1]
                j -= 1
            order[j] = i
            cnt += 1
    best, best_j, best_s = 0.0, -1, 0.0
    s_lo, cost = 0.0, 0.0
    for jj in range(cnt):
        i = order[jj]
        rho = mu[i] / x[i]
        seg = p_cap * x[i]
        s_hi = s_lo + seg
        stat = 1.0 / (rho * _LN2) - 1.0 if rho > 0.0 else s_hi
        s = min(max(stat, s_lo), s_hi)
        val = math.log2(1.0 + s) - cost - rho * (s - s_lo)
        if val > best:
            best, best_j, best_s = val, jj, s
        cost += rho * seg
        s_lo = s_hi
    for i in range(m):
        eta[i] = 0.0
    s_lo = 0.0
    for jj in range(best_j + 1):
        i = order[jj]
        eta[i] = p_cap if jj < best_j else min((best_s - s_lo) / x[i], p_cap)
        s_lo += p_cap * x[i]
    return best


@njit(cache=True)
def _comm_dual_rows(x: np.ndarray, mu: np.ndarray, p_cap: float, phi: np.ndarray, eta: np.ndarray) -> None:
    """:func:`_knapsack` of rows: x (R, M), mu (R, M) -> phi (R,), eta (R, M)."""
    order = np.empty(x.shape[1], dtype=np.intp)
    for r in range(x.shape[0]):
        phi[r] = _knapsack(x[r], mu[r], p_cap, order, eta[r])


def comm_dual_value(x: np.ndarray, mu: np.ndarray, p_cap: float) -> tuple[np.ndarray, np.ndarray]:
    """phi = max_{0 <= eta_m <= p_cap} log2(1 + sum_m eta_m x_m) - sum_m mu_m eta_m and its maximizer.

    Args:
        x: (..., M) SNR per watt, 1 / W; mu: (..., M) multipliers >= 0, bits/s/Hz per W
            (broadcast against x); p_cap: W.

    Returns:
        phi (...,) bits/s/Hz and eta (..., M) W.
    """
    x, mu = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(mu, dtype=float))
    lead, m = x.shape[:-1], x.shape[-1]
    xr = np.ascontiguousarray(x.reshape(-1, m))
    mr = np.ascontiguousarray(mu.reshape(-1, m))
    phi, eta = np.empty(len(xr)), np.empty_like(xr)
    _comm_dual_rows(xr, mr, float(p_cap), phi, eta)
    return phi.reshape(lead), eta.reshape(*lead, m)


@njit(cache=True)
def _rewards(xbar, mu, same_mu, p_cap, coef, mival, lam, reach, reward, pick):
    """reward[n, c] = max_v coef[c, v] phi_n(c) + lam mival[c, v] (-inf off reach) and its argmax v.

    xbar (C, M); mu (N, M) (``same_mu``: every row equal, phi computed once per cell);
    coef, mival (C, V); reach (N, C) bool; reward (N, C) and pick (N, C) outputs.
    """
    n_slots, n_cells = reach.shape
    m = xbar.shape[1]
    order = np.empty(m, dtype=np.intp)
    eta = np.empty(m)
    n_v = coef.shape[1]
    for c in range(n_cells):
        phi, fresh = 0.0, False
        for n in range(n_slots):
            if not reach[n, c]:
                reward[n, c] = -np.inf
                pick[n, c] = 0
                continue
            if not (fresh and same_mu):
                phi, fresh = _knapsack(xbar[c], mu[n], p_cap, order, eta), True
            best, arg = -np.inf, 0
            for v in range(n_v):
                val = coef[c, v] * phi + lam * mival[c, v]
                if val > best:
                    best, arg = val, v
            reward[n, c] = best
            pick[n, c] = arg


# --- the dynamic program ---------------------------------------------------------------------


@njit(cache=True)
def _dp_forward(reward, start, nx, ny, row_dj, row_w, vals):
    """The forward pass of :func:`_dp` into vals (N, nx, ny).

    vals[0][i, j] = reward[0, i ny + j] on start cells (-inf elsewhere); vals[n][i, j] =
    reward[n, i ny + j] + max over the stencil rows (dj, w) and |i' - i| <= w of
    vals[n - 1][i', j + dj] (-inf when none is inside the grid). A cell off reach
    (reward -inf) stays -inf without the max (the max is never +inf).
    """
    n_slots = reward.shape[0]
    w_max = 0
    for r in range(row_w.shape[0]):
        w_max = max(w_max, row_w[r])
    spread = np.empty((w_max + 1, nx, ny))  # spread[w][i, j] = max over |i' - i| <= w of vals[n - 1][i', j]
    for i in range(nx):
        for j in range(ny):
            vals[0, i, j] = reward[0, i * ny + j] if start[i * ny + j] else -np.inf
    for n in range(1, n_slots):
        prev = vals[n - 1]
        for i in range(nx):
            for j in range(ny):
                spread[0, i, j] = prev[i, j]
        for w in range(1, w_max + 1):
            for i in range(nx):
                for j in range(ny):
                    s = spread[w - 1, i, j]
                    if i - w >= 0 and prev[i - w, j] > s:
                        s = prev[i - w, j]
                    if i + w < nx and prev[i + w, j] > s:
                        s = prev[i + w, j]
                    spread[w, i, j] = s
        for i in range(nx):
            for j in range(ny):
                here = reward[n, i * ny + j]
                if here == -np.inf:
                    vals[n, i, j] = here
                    continue
                best = -np.inf
                for r in range(row_dj.shape[0]):
                    jj = j + row_dj[r]
                    if 0 <= jj < ny:
                        s = spread[row_w[r], i, jj]
                        if s > best:
                            best = s
                vals[n, i, j] = best + here


@njit(cache=True)
def _dp_backtrack(vals, reward, row_dj, row_w, i, j, path):
    """One optimal path of :func:`_dp_forward`'s vals ending at cell (i, j), into path (N,);
    False if a step finds no predecessor with the expected value (within 1e-9 relative)."""
    n_slots, nx, ny = vals.shape
    path[n_slots - 1] = i * ny + j
    for n in range(n_slots - 1, 0, -1):
        target = vals[n, i, j] - reward[n, i * ny + j]
        found_i, found_j, best_v = -1, -1, -np.inf
        for r in range(row_dj.shape[0]):  # the first row of the best value, as the stencil order
            jj = j - row_dj[r]
            if jj < 0 or jj >= ny:
                continue
            lo, hi = max(i - row_w[r], 0), min(i + row_w[r] + 1, nx)
            a, av = lo, vals[n - 1, lo, jj]
            for ii in range(lo + 1, hi):  # the first maximum of the segment (np.argmax)
                if vals[n - 1, ii, jj] > av:
                    a, av = ii, vals[n - 1, ii, jj]
            if av > best_v:
                found_i, found_j, best_v = a, jj, av
        if found_i < 0 or not best_v >= target - 1e-9 * max(1.0, abs(target)):
            return False
        i, j = found_i, found_j
        path[n - 1] = i * ny + j
    return True


def _dp(reward: np.ndarray, grid: _Grid, rows, start: np.ndarray, end: np.ndarray) -> tuple[float, np.ndarray]:
    """max over cell paths of sum_n reward[n, c_n] (c_0 in start, c_{N-1} in end, disc moves).

    A cell (i, j) (index i ny + j) moves to (i', j + dj) for every stencil row (dj, w) with
    |i' - i| <= w (compiled loops: :func:`_dp_forward`, :func:`_dp_backtrack`).

    Args:
        reward: (N, C) with C = nx * ny; rows: :func:`_stencil`; start, end: (C,) bool.

    Returns:
        the value and one optimal path (N,) of cell indices.
    """
    n_slots = reward.shape[0]
    shape = (grid.nx, grid.ny)
    row_dj = np.array([dj for dj, _ in rows], dtype=np.intp)
    row_w = np.array([w for _, w in rows], dtype=np.intp)
    reward = np.ascontiguousarray(reward, dtype=float)
    vals = np.empty((n_slots, *shape))
    _dp_forward(reward, np.ascontiguousarray(start, dtype=np.bool_), grid.nx, grid.ny, row_dj, row_w, vals)
    final = np.where(end.reshape(shape), vals[-1], -np.inf)
    value = float(final.max())
    if not np.isfinite(value):
        raise InputError("scenario: no path of the bound's grid joins a start to its end point")
    path = np.empty(n_slots, dtype=np.intp)
    i, j = np.unravel_index(int(np.argmax(final)), shape)
    if not _dp_backtrack(vals, reward, row_dj, row_w, int(i), int(j), path):
        raise RuntimeError("bound DP backtracking failed")  # pragma: no cover
    return value, path


# --- the bound --------------------------------------------------------------------------------


@dataclass
class _Uav:
    grid: _Grid
    xbar: np.ndarray  # (C, M)
    coef: np.ndarray  # (C, V)
    mival: np.ndarray  # (C, V)
    start: np.ndarray  # (C,) bool
    end: np.ndarray  # (C,) bool
    reach: np.ndarray  # (N, C) bool


def _prepare(scenario: Scenario, opts: BoundOptions) -> tuple[list[_Uav], list[tuple[int, int]], float, float]:
    """Every UAV's grid and reward tables: (uavs, move stencil, P~, the cell side used)."""
    sc = scenario
    n_slots = sc.num_slots
    step = sc.max_step_m * (1.0 + REL_TOL) + POS_TOL_M
    reach_m = (n_slots - 1) * step + 2 * POS_TOL_M
    h = opts.cell_m
    for _ in range(60):  # grow the cells until every grid fits in max_cells
        size = max(_make_grid(sc.start_xy[k], sc.end_xy[k], reach_m, h).size for k in range(sc.num_uavs))
        if size <= opts.max_cells:
            break
        h *= max(math.sqrt(size / opts.max_cells), 1.01)
    rows = _stencil(h, step)
    points = np.geomspace(opts.delta_min, 1.0 + REL_TOL, opts.num_tangents)
    p_cap = sc.p_comm_max_w * (1.0 + REL_TOL)
    uavs = []
    for k in range(sc.num_uavs):
        qi, qf = sc.start_xy[k], sc.end_xy[k]
        grid = _make_grid(qi, qf, reach_m, h)
        bounds = grid.bounds()
        x0, x1, y0, y1 = bounds
        alt = float(sc.altitudes[k])
        dmin = np.sqrt(_nearest_sq(x0, x1, y0, y1, sc.bs_xy) + alt * alt)  # (C, M)
        xbar = path_gain(dmin, sc.beta0) * sc.array.num_elements / sc.noise_uav_w
        # distances shrunk by the slack: cell edges are computed in floating point
        d_start = np.sqrt(_nearest_sq(x0, x1, y0, y1, qi[None]))[:, 0] * (1.0 - GEOMETRY_SLACK)
        d_end = np.sqrt(_nearest_sq(x0, x1, y0, y1, qf[None]))[:, 0] * (1.0 - GEOMETRY_SLACK)
        slots = np.arange(n_slots)[:, None]
        tol = POS_TOL_M * (1.0 + GEOMETRY_SLACK) + GEOMETRY_SLACK * h
        reach = (d_start <= slots * step + tol) & (d_end <= (n_slots - 1 - slots) * step + tol)
        live = reach.any(axis=0)
        coef = np.zeros((len(x0), opts.num_tangents + 2))
        mival = np.zeros_like(coef)
        coef[live], mival[live] = _sensing_table(sc, k, tuple(b[live] for b in bounds), opts, points)
        uavs.append(_Uav(grid, xbar, coef, mival, d_start <= tol, d_end <= tol, reach))
    return uavs, rows, p_cap, h


def _evaluate(uavs, rows, p_cap: float, lam: float, mu: np.ndarray):
    """L(lam, mu) + lam R~: (value, per-UAV values, d/d mu of the UAV terms' load (N, M), MI bound)."""
    n_slots, m = mu.shape
    total = (1.0 + REL_TOL) * p_cap * float(mu.sum())
    per_uav, load, mi = [], np.zeros((n_slots, m)), 0.0
    same = bool(np.all(mu == mu[0]))
    slots = np.arange(n_slots)
    for uav in uavs:
        n_cells = len(uav.xbar)
        reward = np.empty((n_slots, n_cells))
        pick = np.empty((n_slots, n_cells), dtype=np.intp)
        _rewards(uav.xbar, mu, same, p_cap, uav.coef, uav.mival, float(lam), uav.reach, reward, pick)
        value, path = _dp(reward, uav.grid, rows, uav.start, uav.end)
        per_uav.append(value)
        total += value
        v_pick = pick[slots, path]
        mi += float(uav.mival[path, v_pick].sum())
        _, eta = comm_dual_value(uav.xbar[path], mu, p_cap)  # (N, M) on the path
        load += eta * uav.coef[path, v_pick][:, None]  # d/d mu of coef * phi = -coef * eta
    return total, per_uav, load, mi


def _golden(fun, lo: float, hi: float, evals: int) -> tuple[float, float]:
    """Minimize a unimodal fun on [lo, hi] (log scale when lo > 0): (argmin, min) seen."""
    log = lo > 0
    a, b = (math.log(lo), math.log(hi)) if log else (lo, hi)
    g = (math.sqrt(5) - 1) / 2
    cache: dict[float, float] = {}

    def f(t: float) -> float:
        if t not in cache:
            cache[t] = fun(math.exp(t) if log else t)
        return cache[t]

    c, d = b - g * (b - a), a + g * (b - a)
    while len(cache) < evals:
        if f(c) < f(d):
            b, d = d, c
            c = b - g * (b - a)
        else:
            a, c = c, d
            d = a + g * (b - a)
    t = min(cache, key=cache.get)
    return (math.exp(t) if log else t), cache[t]


def _channel_model(scenario: Scenario) -> str:
    """The scenario's channel model name ("paper" when it carries none)."""
    channel = getattr(scenario, "channel", None)
    if channel is None:
        return "paper"
    if isinstance(channel, str):
        return channel
    if isinstance(channel, dict):
        return str(channel.get("model", "paper"))
    return str(getattr(channel, "model", "paper"))


def upper_bound(scenario: Scenario, **options) -> UpperBound:
    """A rigorous upper bound on the sum rate of every feasible plan of ``scenario``.

    Args:
        scenario: the system; its ``mi_min_bits`` is the MI budget.
        **options: fields of :class:`BoundOptions` (``cell_m``, ``num_tangents``,
            ``delta_min``, ``lam_evals``, ``mu_iters``, ``chunk_cells``).

    Returns:
        An :class:`UpperBound`; ``value`` >= sum_n R[n] of every plan that
        :func:`coisac_env.physics.evaluate` calls feasible (module docstring for the proof).

    Raises:
        InputError: an unknown option or a bad option value.
    """
    t0 = time.perf_counter()
    known = set(BoundOptions.__dataclass_fields__)
    unknown = set(options) - known
    if unknown:
        raise InputError(f"unknown bound option(s): {', '.join(sorted(unknown))}")
    opts = BoundOptions(**options)
    sc = scenario
    model = _channel_model(sc)
    if model != "paper":
        raise InputError(f"channel.model: the bound covers the paper's channel model only, got {model!r}")
    uavs, rows, p_cap, cell_m = _prepare(sc, opts)
    r_min = sc.mi_min_bits * (1.0 - REL_TOL)
    n_slots, m = sc.num_slots, sc.num_bs
    evals = 0
    history: list[float] = []
    best: dict = {"value": math.inf}

    def dual(lam: float, mu: np.ndarray) -> tuple[float, np.ndarray, float]:
        nonlocal evals
        evals += 1
        total, per_uav, load, mi = _evaluate(uavs, rows, p_cap, lam, mu)
        value = total - lam * r_min
        history.append(value)
        if value < best["value"]:
            best.update(value=value, lam=lam, mu=mu.copy(), per_uav=tuple(per_uav))
        return value, load, mi

    def search_lam(mu: np.ndarray, lo: float, hi: float, count: int) -> float:
        if r_min <= 0:  # lam = 0 is optimal: L is nondecreasing in lam when R~ <= 0
            dual(0.0, mu)
            return 0.0
        lam, _ = _golden(lambda x: dual(x, mu)[0], lo, hi, count)
        return lam

    mu = np.zeros((n_slots, m))
    # lam: rate bits per MI bit, bracketed generously (golden section on log lam)
    lam = search_lam(mu, 1e-2, 1e2, opts.lam_evals)
    lam0 = max(lam, 1e-6)
    # (lam, mu): normalized projected subgradient steps with diminishing lengths
    scale = MU_STEP / (p_cap * _LN2)  # the marginal rate per watt at full power is about 1 / (P ln 2)
    value, load, mi = dual(lam, mu)
    for it in range(opts.mu_iters):
        shrink = 1.0 / math.sqrt(it + 1.0)
        grad = (1.0 + REL_TOL) * p_cap - load  # a subgradient of L in mu
        top = float(np.abs(grad).max())
        if top > 0.0:
            mu = np.maximum(mu - scale * shrink * grad / top, 0.0)
        if r_min > 0:  # d L / d lam = MI bound of the DP's choice - R~
            lam = max(lam - LAM_STEP * lam0 * shrink * float(np.clip((mi - r_min) / r_min, -1.0, 1.0)), 0.0)
        value, load, mi = dual(lam, mu)
    # the no-sensing bound at the best mu (lam = 0; also a valid bound with the MI budget)
    rate, _, _ = dual(0.0, best["mu"])
    value = best["value"] * (1.0 + ROUNDING_MARGIN)
    rate_part = rate * (1.0 + ROUNDING_MARGIN)
    cells = sum(u.grid.nx * u.grid.ny for u in uavs)
    return UpperBound(
        value=value,
        rate_part=rate_part,
        sensing_part=max(rate_part - value, 0.0),
        lam=float(best["lam"]),
        mu=best["mu"],
        per_uav=best["per_uav"],
        cell_m=cell_m,
        grid_cells=cells,
        evaluations=evals,
        time_s=time.perf_counter() - t0,
        method=(
            "Lagrangian on the MI budget and the per-BS comm budgets; interference dropped; "
            "per-UAV split of the MI and delta; per-UAV grid DP with cell maxima; separation dropped"
        ),
        history=tuple(history),
    )
