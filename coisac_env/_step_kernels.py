"""Compiled loops of an environment step outside the physics and the allocator.

The action mapping (:func:`coisac_env.gym_env.action_to_controls`), the motion with speed
clipping and the reachability shield (:func:`coisac_env.sim.project_two_discs`,
:meth:`coisac_env.sim.Simulator.step`), the separation measure and the observation
(:class:`coisac_env.gym_env.ObservationLayout`), which document the rules; these numba loops
apply them entry by entry (a few UAVs per environment, where numpy's per-call overhead would
be most of the cost). Compiled on first use and cached on disk.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from coisac_env import _allocation_kernels as _alloc
from coisac_env.physics import _kernels as _phys

_EPS = 1e-9


@njit(cache=True)
def project_point(px, py, ax, ay, ra, bx, by, rb):
    """Euclidean projection of (px, py) onto disc A (centre (ax, ay), radius ra) intersected
    with disc B; see :func:`coisac_env.sim.project_two_discs`. Returns (x, y)."""
    vax, vay, vbx, vby = px - ax, py - ay, px - bx, py - by
    da = math.sqrt(vax * vax + vay * vay)
    db = math.sqrt(vbx * vbx + vby * vby)
    if da <= ra + _EPS and db <= rb + _EPS:
        return px, py
    # the nearest point of each disc; either may lie in the other disc
    fa = min(1.0, ra / max(da, 1e-300))
    fb = min(1.0, rb / max(db, 1e-300))
    pax, pay = ax + vax * fa, ay + vay * fa
    pbx, pby = bx + vbx * fb, by + vby * fb
    axis_x, axis_y = bx - ax, by - ay
    axis_len = math.sqrt(axis_x * axis_x + axis_y * axis_y)
    d = max(axis_len, 1e-12)
    ux, uy = axis_x / d, axis_y / d
    if math.sqrt((pax - bx) ** 2 + (pay - by) ** 2) <= rb + _EPS:
        ox, oy = pax, pay
    elif math.sqrt((pbx - ax) ** 2 + (pby - ay) ** 2) <= ra + _EPS:
        ox, oy = pbx, pby
    else:  # the nearer of the two corners where the circles cross
        a = (ra * ra - rb * rb + d * d) / (2.0 * d)
        h = math.sqrt(max(ra * ra - a * a, 0.0))
        cx, cy = ax + a * ux, ay + a * uy
        c1x, c1y = cx - h * uy, cy + h * ux
        c2x, c2y = cx + h * uy, cy - h * ux
        if math.sqrt((c1x - px) ** 2 + (c1y - py) ** 2) <= math.sqrt((c2x - px) ** 2 + (c2y - py) ** 2):
            ox, oy = c1x, c1y
        else:
            ox, oy = c2x, c2y
    # rounding: fall back to the point of segment A -> B at distance min(ra, |AB|) (in both discs)
    out_a = math.sqrt((ox - ax) ** 2 + (oy - ay) ** 2) > ra * (1 + 1e-12) + _EPS
    out_b = math.sqrt((ox - bx) ** 2 + (oy - by) ** 2) > rb * (1 + 1e-12) + _EPS
    if out_a or out_b:
        r = min(ra, axis_len)
        ox, oy = ax + ux * r, ay + uy * r
    return ox, oy


@njit(cache=True)
def project_points(p, ca, ra, cb, rb, out):
    """:func:`project_point` of every row: p, ca, cb, out (P, 2); ra, rb (P,)."""
    for i in range(p.shape[0]):
        out[i, 0], out[i, 1] = project_point(p[i, 0], p[i, 1], ca[i, 0], ca[i, 1], ra[i], cb[i, 0], cb[i, 1], rb[i])


@njit(cache=True)
def _separation_residual(q, hreq):
    """sum over pairs i < j of max(0, hreq[i, j] - ||q_i - q_j||) for one environment's (K, 2) positions."""
    total = 0.0
    for i in range(q.shape[0]):
        for j in range(i + 1, q.shape[0]):
            d = math.sqrt((q[i, 0] - q[j, 0]) ** 2 + (q[i, 1] - q[j, 1]) ** 2)
            total += max(hreq[i, j] - d, 0.0)
    return total


@njit(cache=True)
def _push_apart(q, pos, end, left, step_max, hreq, sweeps):
    """Pairwise pushes and projections (in place on q (K, 2)) toward all horizontal pair
    distances >= hreq while each UAV stays in its feasible set (see :func:`separate_positions`)."""
    k_ = q.shape[0]
    for _ in range(sweeps):
        moved = False
        for i in range(k_):
            for j in range(i + 1, k_):
                target = hreq[i, j] * (1.0 + 1e-9) + 1e-9
                dx, dy = q[i, 0] - q[j, 0], q[i, 1] - q[j, 1]
                d = math.sqrt(dx * dx + dy * dy)
                if d >= hreq[i, j] or hreq[i, j] <= 0.0:
                    continue
                moved = True
                if d < 1e-12:  # on top of each other: part along the line of the current positions
                    dx, dy = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]
                    d = math.sqrt(dx * dx + dy * dy)
                    if d < 1e-12:
                        dx, dy, d = 1.0, 0.0, 1.0
                    d_now = 0.0
                else:
                    d_now = d
                ux, uy = dx / d, dy / d
                half = 0.5 * (target - d_now)
                xi, yi = q[i, 0] + half * ux, q[i, 1] + half * uy
                xj, yj = q[j, 0] - half * ux, q[j, 1] - half * uy
                q[i, 0], q[i, 1] = project_point(xi, yi, pos[i, 0], pos[i, 1], step_max, end[i, 0], end[i, 1],
                                                 left * step_max)  # fmt: skip
                q[j, 0], q[j, 1] = project_point(xj, yj, pos[j, 0], pos[j, 1], step_max, end[j, 0], end[j, 1],
                                                 left * step_max)  # fmt: skip
        if not moved:
            return


@njit(cache=True)
def separate_positions(q, pos, end, left, step_max, hreq, sweeps, work):
    """Separation shield of one environment: q (K, 2) m, the reachability-shielded proposals,
    changed in place so that every pair keeps a horizontal distance >= hreq[i, j] (the D_min
    of the 3-D distance, sqrt(D_min^2 - (H_i - H_j)^2)) while UAV k stays in its feasible set
    disc(pos_k, step_max) intersected with disc(end_k, left step_max).

    Proposals that already keep every distance are returned unchanged (bitwise). Otherwise
    ``sweeps`` rounds of pairwise pushes (each UAV of a close pair moved half the shortfall
    apart along the pair's line, then projected back onto its feasible set) from the
    proposals, and, if that leaves a shortfall, the same from the hold positions (each
    current position projected onto its feasible set; these are separated and need no push
    when the current positions are separated and every UAV may hover); the result with the
    smaller residual shortfall is kept (the proposals' first). ``work``: (K, 2) scratch.

    Returns:
        The residual shortfall sum_{i<j} max(0, hreq - d_ij), m (0 when enforced).
    """
    if _separation_residual(q, hreq) <= 0.0:
        return 0.0
    k_ = q.shape[0]
    for k in range(k_):
        work[k, 0], work[k, 1] = project_point(
            pos[k, 0], pos[k, 1], pos[k, 0], pos[k, 1], step_max, end[k, 0], end[k, 1], left * step_max
        )
    _push_apart(q, pos, end, left, step_max, hreq, sweeps)
    res = _separation_residual(q, hreq)
    if res <= 0.0:
        return 0.0
    _push_apart(work, pos, end, left, step_max, hreq, sweeps)
    res_hold = _separation_residual(work, hreq)
    if res_hold < res:
        for k in range(k_):
            q[k, 0], q[k, 1] = work[k, 0], work[k, 1]
        return res_hold
    return res


@njit(cache=True)
def _straight_path_safe(q, end, first_slot, num_slots, step_max, hreq, work):
    """True when the straight-to-end backup from q (K, 2) in slot first_slot keeps every pair's
    horizontal distance >= hreq in every slot first_slot .. N-1: each UAV flies straight to its
    end point at full speed (step_max per slot) and hovers there. ``work``: (K, 2) scratch."""
    k_ = q.shape[0]
    for k in range(k_):
        work[k, 0], work[k, 1] = q[k, 0], q[k, 1]
    for n in range(first_slot, num_slots):
        for i in range(k_):
            for j in range(i + 1, k_):
                d = math.sqrt((work[i, 0] - work[j, 0]) ** 2 + (work[i, 1] - work[j, 1]) ** 2)
                if d < hreq[i, j]:
                    return False
        if n == num_slots - 1:
            break
        for k in range(k_):
            work[k, 0], work[k, 1] = _toward(work[k, 0], work[k, 1], end[k, 0], end[k, 1], step_max)
    return True


@njit(cache=True)
def _toward(x, y, tx, ty, step_max):
    """One move of at most step_max from (x, y) straight toward (tx, ty), stopping on it."""
    dx, dy = tx - x, ty - y
    d = math.sqrt(dx * dx + dy * dy)
    if d <= step_max:
        return tx, ty
    f = step_max / d
    return x + dx * f, y + dy * f


@njit(cache=True)
def separation_shield(q, pos, end, slot, num_slots, step_max, hreq, sweeps, work, work2):
    """The separation shield of one environment's move from slot n = ``slot`` (in place on
    q (K, 2) m, the reachability-shielded proposals; pos, end (K, 2) m).

    1. :func:`separate_positions` makes the next positions D_min apart where it can (a
       proposal that already keeps every distance is not touched);
    2. lookahead: the result is kept only if the straight-to-end backup from it (every UAV
       straight to its end point at full speed, then hovering) keeps D_min in every later
       slot (:func:`_straight_path_safe`); else the first safe point of q_t = b + t (q - b),
       t = 1/2, 1/4, 1/8, 0, where b is the backup's own next step from pos, replaces it
       (all q_t lie in the UAVs' reachable discs: b and q do). If the backup from the
       current positions was safe, b is, so by induction D_min holds in every slot whenever
       the backup from the start points is safe. If none is safe (the induction's start
       failed), the step-1 result stays (best effort).

    Returns:
        The residual shortfall at slot n + 1, sum_{i<j} max(0, hreq - d_ij), m.
    """
    k_ = q.shape[0]
    separate_positions(q, pos, end, num_slots - 2 - slot, step_max, hreq, sweeps, work)
    if _straight_path_safe(q, end, slot + 1, num_slots, step_max, hreq, work):
        return _separation_residual(q, hreq)
    for k in range(k_):
        work2[k, 0], work2[k, 1] = _toward(pos[k, 0], pos[k, 1], end[k, 0], end[k, 1], step_max)
    t = 0.5
    for _ in range(4):
        if t < 0.1:
            t = 0.0
        cand = np.empty((k_, 2))
        for k in range(k_):
            cand[k, 0] = work2[k, 0] + t * (q[k, 0] - work2[k, 0])
            cand[k, 1] = work2[k, 1] + t * (q[k, 1] - work2[k, 1])
        if _straight_path_safe(cand, end, slot + 1, num_slots, step_max, hreq, work):
            for k in range(k_):
                q[k, 0], q[k, 1] = cand[k, 0], cand[k, 1]
            return 0.0
        t *= 0.5
    return _separation_residual(q, hreq)


@njit(cache=True)
def _reach_step(px, py, x, y, ex, ey, n, num_slots, step_max):
    """The reachability shield of one UAV at slot n: proposal (px, py) from (x, y), end (ex, ey)."""
    if n + 1 == num_slots - 1:
        return ex, ey
    left = max(num_slots - 2 - n, 0)
    return project_point(px, py, x, y, step_max, ex, ey, left * step_max)


@njit(cache=True)
def waypoint_paths(first, first_slot, end, waypoints, num_slots, step_max, hreq, separate, sweeps, out):
    """The backup paths of the latest-safe MI shield (:meth:`coisac_env.sim.Simulator.step`).

    Path c of environment e starts at first[e] (K, 2) in slot first_slot[e] and then follows
    one deterministic rule: every UAV flies straight toward its waypoint waypoints[e, c, k]
    (at most step_max per slot, stopping on it), through the reachability shield (and the
    separation shield when ``separate``), exactly as :func:`shielded_move` moves UAVs, so
    that the path from any of its points is its own continuation. A waypoint equal to NaN
    means "hold": that UAV proposes its current position (hover until it must leave).

    Args:
        first: (E, K, 2) m; first_slot: (E,); end: (E, K, 2) m; waypoints: (E, C, K, 2) m.
        out: (E, C, N, K, 2) written for slots first_slot[e] .. N - 1 (earlier rows untouched).
    """
    k_ = first.shape[1]
    work, work2 = np.empty((k_, 2)), np.empty((k_, 2))
    q = np.empty((k_, 2))
    for e in range(first.shape[0]):
        n0 = first_slot[e]
        for c in range(waypoints.shape[1]):
            for k in range(k_):
                out[e, c, n0, k, 0], out[e, c, n0, k, 1] = first[e, k, 0], first[e, k, 1]
            for n in range(n0, num_slots - 1):
                for k in range(k_):
                    x, y = out[e, c, n, k, 0], out[e, c, n, k, 1]
                    wx, wy = waypoints[e, c, k, 0], waypoints[e, c, k, 1]
                    if math.isnan(wx):
                        px, py = x, y
                    else:
                        dx, dy = wx - x, wy - y
                        d = math.sqrt(dx * dx + dy * dy)
                        f = min(1.0, step_max / max(d, 1e-300))
                        px, py = x + dx * f, y + dy * f
                    q[k, 0], q[k, 1] = _reach_step(px, py, x, y, end[e, k, 0], end[e, k, 1], n, num_slots, step_max)
                if separate and n + 1 < num_slots - 1:
                    separation_shield(q, out[e, c, n], end[e], n, num_slots, step_max, hreq, sweeps, work, work2)
                for k in range(k_):
                    out[e, c, n + 1, k, 0], out[e, c, n + 1, k, 1] = q[k, 0], q[k, 1]


@njit(cache=True)
def shielded_move(pos, vel, end, slot, num_slots, v_max, slot_s, step_max, hreq, separate, sweeps, nxt, shield):
    """Positions of the next slot for every environment (:meth:`coisac_env.sim.Simulator.step`).

    Each UAV's velocity (non-finite entries read as 0) is clipped to speed v_max; the proposal
    pos + vel slot_s is projected onto the disc of radius step_max around pos intersected with
    the disc of radius (N - 2 - n) step_max around the end point; the move into the last slot
    lands on the end point. With ``separate``, the separation shield
    (:func:`separation_shield`, ``sweeps`` rounds of pushes) then keeps every pair's horizontal distance
    >= hreq (K, K) m, except on the move into the last slot (the end points, fixed). Environments
    on their last slot stay put.

    Args:
        pos, vel, end: (E, K, 2) m, m/s, m; slot: (E,) n.
        nxt: (E, K, 2) written; shield: (E,) written, the total distance between the
            proposals and the shielded positions, m (0 for environments that do not move).
    """
    k_ = pos.shape[1]
    prop = np.empty((k_, 2))
    work, work2 = np.empty((k_, 2)), np.empty((k_, 2))
    q = np.empty((k_, 2))
    for e in range(pos.shape[0]):
        n = slot[e]
        if n >= num_slots - 1:
            for k in range(k_):
                nxt[e, k, 0], nxt[e, k, 1] = pos[e, k, 0], pos[e, k, 1]
            shield[e] = 0.0
            continue
        for k in range(k_):
            vx, vy = vel[e, k, 0], vel[e, k, 1]
            if not (math.isfinite(vx) and math.isfinite(vy)):
                vx = vx if math.isfinite(vx) else 0.0
                vy = vy if math.isfinite(vy) else 0.0
            speed = math.sqrt(vx * vx + vy * vy)
            f = min(1.0, v_max / max(speed, 1e-300))
            px = pos[e, k, 0] + vx * f * slot_s
            py = pos[e, k, 1] + vy * f * slot_s
            prop[k, 0], prop[k, 1] = px, py
            q[k, 0], q[k, 1] = _reach_step(px, py, pos[e, k, 0], pos[e, k, 1], end[e, k, 0], end[e, k, 1], n,
                                           num_slots, step_max)  # fmt: skip
        if separate and n + 1 < num_slots - 1:
            separation_shield(q, pos[e], end[e], n, num_slots, step_max, hreq, sweeps, work, work2)
        total = 0.0
        for k in range(k_):
            nxt[e, k, 0], nxt[e, k, 1] = q[k, 0], q[k, 1]
            total += math.sqrt((q[k, 0] - prop[k, 0]) ** 2 + (q[k, 1] - prop[k, 1]) ** 2)
        shield[e] = total


@njit(cache=True)
def separation_shortfall(pos, alt, d_min, out):
    """out[e] = sum over UAV pairs i < j of max(0, D_min - d_ij), with d_ij the 3-D distance of
    UAVs i and j (positions pos (E, K, 2) m, altitudes alt (K,) m)."""
    for e in range(pos.shape[0]):
        total = 0.0
        for i in range(pos.shape[1]):
            for j in range(i + 1, pos.shape[1]):
                dx = pos[e, i, 0] - pos[e, j, 0]
                dy = pos[e, i, 1] - pos[e, j, 1]
                dh = alt[i] - alt[j]
                total += max(d_min - math.sqrt(dx * dx + dy * dy + dh * dh), 0.0)
        out[e] = total


@njit(cache=True)
def action_controls(action, k_, v_max, vel, delta):
    """vel (E, K, 2) m/s and delta (E,) from actions (E, 2K + 1): entries clipped to [-1, 1],
    each UAV's pair scaled back to the unit disc, times v_max; delta = (a + 1) / 2.

    Returns -1 when every entry is finite, else the flat (row-major) index of the first
    non-finite entry (then vel and delta are incomplete: the caller raises).
    """
    width = 2 * k_ + 1
    for e in range(action.shape[0]):
        for i in range(width):
            if not math.isfinite(action[e, i]):
                return e * width + i
        for k in range(k_):
            ax = min(max(action[e, 2 * k], -1.0), 1.0)
            ay = min(max(action[e, 2 * k + 1], -1.0), 1.0)
            norm = max(math.sqrt(ax * ax + ay * ay), 1.0)
            vel[e, k, 0] = ax / norm * v_max
            vel[e, k, 1] = ay / norm * v_max
        delta[e] = 0.5 * (min(max(action[e, 2 * k_], -1.0), 1.0) + 1.0)
    return -1


@njit(cache=True)
def observation(pos, end, bs, slot, mi_bits, last_rate, last_delta, consts, low, high, out):
    """The flat observations (E, D) of :class:`coisac_env.gym_env.ObservationLayout`, float32;
    pos, end (E, K, 2) and bs (E, M, 2) in metres.

    consts: centre x, centre y, scale, max step (m), number of slots N, R^MI_min (bits),
    rate normalization.
    """
    cx, cy, scale, step, n_slots, mi_min, rate_norm = (
        consts[0],
        consts[1],
        consts[2],
        consts[3],
        consts[4],
        consts[5],
        consts[6],
    )
    e_, k_, m_ = pos.shape[0], pos.shape[1], bs.shape[1]
    row = np.empty(out.shape[1])
    for e in range(e_):
        for k in range(k_):
            row[2 * k] = (pos[e, k, 0] - cx) / scale
            row[2 * k + 1] = (pos[e, k, 1] - cy) / scale
            row[2 * k_ + 2 * k] = (end[e, k, 0] - cx) / scale
            row[2 * k_ + 2 * k + 1] = (end[e, k, 1] - cy) / scale
        for m in range(m_):
            row[4 * k_ + 2 * m] = (bs[e, m, 0] - cx) / scale
            row[4 * k_ + 2 * m + 1] = (bs[e, m, 1] - cy) / scale
        c = 4 * k_ + 2 * m_
        reach = (n_slots - 1 - slot[e]) * step
        for k in range(k_):
            dx, dy = end[e, k, 0] - pos[e, k, 0], end[e, k, 1] - pos[e, k, 1]
            row[c + k] = math.sqrt(dx * dx + dy * dy) / reach if reach > 0 else 0.0
        row[c + k_] = slot[e] / (n_slots - 1)
        row[c + k_ + 1] = max(mi_min - mi_bits[e], 0.0) / mi_min if mi_min > 0 else 0.0
        for k in range(k_):
            row[c + k_ + 2 + k] = last_rate[e, k] / rate_norm
        row[c + 2 * k_ + 2] = last_delta[e]
        for i in range(out.shape[1]):
            out[e, i] = min(max(row[i], low[i]), high[i])


@njit(cache=True)
def slot_physics(
    pos, bs, alt, phase_half, nx_f, ny_f, nx, ny, inv_np, beta0, weights, radar_gain,
    p_comm, noise_uav, subsets, starts, comm_iters, optimized, delta, budget_num, delta_floor, noise_bs, rounds,
    phi, omega, dist, phases, sq, beta, inv_d2, gains, signal, cross, comm, comm_val, budget, sense, sense_val,
    sinr_s, link, leg, rho_sqrt,
):  # fmt: skip
    """One slot of every environment up to the sensing SINRs, in one call, serial loops: the
    compiled loops that :meth:`coisac_env.sim.Simulator.step` reaches through
    :func:`~coisac_env.physics.geometry.slot_geometry`,
    :func:`~coisac_env.physics.comm.channel_gains`,
    :func:`~coisac_env.physics.sensing.sensing_coefficients`, the optimized allocators of
    :mod:`coisac_env.allocation` and :func:`~coisac_env.physics.sensing.sensing_sinr`, called
    in the same order on the same numbers (the elementwise steps between them are the same
    IEEE operations: D^2 = D D, beta = beta0 / D^2, 1 / D^2, the budget Q L P^s / max(delta,
    floor)), so the results are bit for bit those of the Python path (tested).

    Args:
        pos: (E, K, 2) m; bs: (E, M, 2) m; alt: (K,) m; delta: (E,) in [0, 1].
        phase_half, nx_f, ny_f, nx, ny, inv_np: the array (pi d / lambda, Nx, Ny as floats
            and as integers, 1 / Np); beta0, radar_gain: the path and radar reference gains;
            weights: (4, 2, B) the codebook's contraction weights.
        p_comm, noise_uav, subsets, starts, comm_iters: the comm allocator's inputs
            (:func:`coisac_env.allocation.optimize_comm_power`); budget_num (Q L P^s_max, W),
            delta_floor, noise_bs, rounds: the sensing allocator's.
        optimized: the optimized allocators, else the uniform powers
            (:func:`~coisac_env.allocation.uniform_comm_power`, P^c_max / K, and
            :func:`~coisac_env.allocation.uniform_sensing_power`, the budget / (Q L)).
        phi, omega, dist, sq, beta, inv_d2: (E, M, K) scratch and outputs; phases: (8, E M K);
            gains: (E, M, K, K); signal, sense, sinr_s: (E, M, B); cross: (E, M, M, B);
            comm: (E, M, K) W; comm_val, budget, sense_val: (E,). All written.
        link, leg: (E, M, K) a channel model's power factors on beta_mk and on the radar legs'
            1 / D_mk^2, and rho_sqrt: (E, K) the square roots of a Swerling I draw's RCS
            factors (:mod:`coisac_env.physics.channels`), applied as ``channel_gains(link_gain=)``
            and ``sensing_coefficients(leg_gain=, target_gain=)`` apply them (the same products,
            in the same order); each an empty array (first axis 0) for the paper's model, which
            then runs exactly as without them.
    """
    _phys.cosines_table(pos, bs, alt, phi, omega, dist)
    _phys.phases_table(phi.reshape(-1), omega.reshape(-1), phase_half, phase_half, nx_f, ny_f, phases)
    d = dist.reshape(-1)
    sq1, beta1, inv1 = sq.reshape(-1), beta.reshape(-1), inv_d2.reshape(-1)
    for i in range(d.shape[0]):
        sq1[i] = d[i] * d[i]
        beta1[i] = beta0 / sq1[i]
        inv1[i] = 1.0 / sq1[i]
    if link.shape[0] > 0:  # a channel draw (see the docstring); skipped for the paper's model
        link1 = link.reshape(-1)
        for i in range(d.shape[0]):
            beta1[i] = beta1[i] * link1[i]
    if leg.shape[0] > 0:
        leg1 = leg.reshape(-1)
        for i in range(d.shape[0]):
            inv1[i] = inv1[i] * leg1[i]
    if rho_sqrt.shape[0] > 0:
        for e in range(inv_d2.shape[0]):
            for m in range(inv_d2.shape[1]):
                for k in range(inv_d2.shape[2]):
                    inv_d2[e, m, k] = inv_d2[e, m, k] * rho_sqrt[e, k]
    _phys.pair_gain_table(phases, beta, nx, ny, inv_np, gains)
    _phys.coefficient_table(phases, inv_d2, weights, nx, ny, inv_np, radar_gain, signal, cross)
    if optimized:
        _alloc.comm_allocate(gains, p_comm, noise_uav, subsets, starts, comm_iters, comm, comm_val)
    else:
        comm[:] = p_comm / comm.shape[2]
    for e in range(delta.shape[0]):
        budget[e] = budget_num / max(delta[e], delta_floor)
    if optimized:
        _alloc.sensing_allocate(signal, cross, noise_bs, budget, rounds, False, sense, sense_val)
    else:
        for e in range(sense.shape[0]):
            sense[e] = budget[e] / sense.shape[2]
    _phys.sensing_sinr_table(signal, cross, sense, noise_bs, sinr_s)


@njit(cache=True)
def local_observation(pos, end, bs, slot, mi_bits, last_rate, last_delta, consts, low, high, out):
    """Every UAV's local observation (E, K, 2K + 2M + 7) float32 of :mod:`coisac_env.parallel_env`
    (its table documents the entries); pos, end (E, K, 2) and bs (E, M, 2) in metres.

    consts as :func:`observation` takes them (centre x, centre y, scale, max step, N,
    R^MI_min, rate normalization). The entries are computed in float64 with the same
    operations as the numpy formulation (differences of positions divided by the scale, the
    distance to the end point as sqrt(dx^2 + dy^2)), clipped to [low, high], then rounded to
    float32.
    """
    cx, cy, scale, step, n_slots, mi_min, rate_norm = (
        consts[0],
        consts[1],
        consts[2],
        consts[3],
        consts[4],
        consts[5],
        consts[6],
    )
    e_, k_, m_ = pos.shape[0], pos.shape[1], bs.shape[1]
    row = np.empty(out.shape[2])
    for e in range(e_):
        reach = (n_slots - 1 - slot[e]) * step
        frac = slot[e] / (n_slots - 1)
        mi_frac = max(mi_min - mi_bits[e], 0.0) / mi_min if mi_min > 0 else 0.0
        for k in range(k_):
            px, py = pos[e, k, 0], pos[e, k, 1]
            row[0] = (px - cx) / scale
            row[1] = (py - cy) / scale
            dx, dy = end[e, k, 0] - px, end[e, k, 1] - py
            row[2] = dx / scale
            row[3] = dy / scale
            row[4] = math.sqrt(dx * dx + dy * dy) / max(reach, 1e-300) if reach > 0 else 0.0
            c = 5
            for j in range(k_):
                if j != k:
                    row[c] = (pos[e, j, 0] - px) / scale
                    row[c + 1] = (pos[e, j, 1] - py) / scale
                    c += 2
            for m in range(m_):
                row[c] = (bs[e, m, 0] - px) / scale
                row[c + 1] = (bs[e, m, 1] - py) / scale
                c += 2
            row[c] = frac
            row[c + 1] = mi_frac
            row[c + 2] = last_rate[e, k] / rate_norm
            row[c + 3] = last_delta[e]
            for i in range(out.shape[2]):
                out[e, k, i] = min(max(row[i], low[i]), high[i])


@njit(cache=True)
def slot_tail(gains, comm, noise_uav, sinr_s, delta, log_rate, rate, sum_rate, mi, with_mi=True):
    """The rates and the radar MI of a slot from its gains and powers (the numpy formulas of
    :func:`~coisac_env.physics.comm.comm_sinr`, :func:`~coisac_env.physics.comm.uav_rates`
    and :func:`~coisac_env.physics.sensing.slot_mi`, as plain loops).

    The gains are an input array, so that multipliers (channel models) can be applied to them
    before this function. The sums run in another order than numpy's (and log2 is libm's), so
    the results equal the numpy ones to about 1e-15 relative, not bit for bit.

    Args:
        gains: (E, M, K, K) MRT gains (gains[m, k, i]: BS m's beam for UAV i at UAV k);
            comm: (E, M, K) W; noise_uav: W; sinr_s: (E, M, B) sensing SINRs; delta: (E,).
        log_rate: (E, K) log2(1 + gamma_k), written; rate: (E, K) (1 - delta) log2(1 + gamma_k),
            bits/s/Hz, written; sum_rate, mi: (E,) R[n] bits/s/Hz and the slot's MI
            delta / B sum_mb log2(1 + gamma^s_mb) bits, written (mi only ``with_mi``).
    """
    e_, m_, k_ = comm.shape
    b_ = sinr_s.shape[2]
    for e in range(e_):
        total = 0.0
        for k in range(k_):
            sig = 0.0
            interf = 0.0
            for m in range(m_):
                sig += gains[e, m, k, k] * comm[e, m, k]
                for i in range(k_):
                    if i != k:
                        interf += gains[e, m, k, i] * comm[e, m, i]
            lr = math.log2(1.0 + sig / (max(interf, 0.0) + noise_uav))
            log_rate[e, k] = lr
            rate[e, k] = (1.0 - delta[e]) * lr
            total += rate[e, k]
        sum_rate[e] = total
        if not with_mi:
            continue
        bits = 0.0
        for m in range(m_):
            for b in range(b_):
                bits += math.log2(1.0 + sinr_s[e, m, b])
        mi[e] = delta[e] / b_ * bits


@njit(cache=True)
def clip_delta(delta_in, out):
    """out = delta_in clipped to [0, 1], NaN read as 0 (np.fmin(np.fmax(x, 0), 1))."""
    for e in range(delta_in.shape[0]):
        d = delta_in[e]
        out[e] = 0.0 if math.isnan(d) else min(max(d, 0.0), 1.0)


@njit(cache=True)
def finish_step(
    pos, end, slot, vel, delta, gains, comm, sense, sinr_s, num_slots, v_max, slot_s, step_max, hreq, separate,
    sweeps, alt, d_min, mi_min, noise_uav, mi_bits, total_rate, h_traj, h_delta, h_comm, h_sense, h_rate, h_mi,
    nxt, shield, log_rate, rate, sum_rate, mi, separation, new_slot, done, shortfall, with_mi,
):  # fmt: skip
    """The rest of one :meth:`coisac_env.sim.Simulator.step` (no replay, no MI shield) after
    :func:`slot_physics`, in one call: :func:`shielded_move`, :func:`slot_tail`,
    :func:`separation_shortfall` and the bookkeeping (a separate kernel from
    :func:`slot_physics`, so that neither compiles the other's loops again).

    Args:
        pos, end, vel: (E, K, 2) m, m, m/s; slot: (E,) n; delta: (E,) clipped.
        gains, comm, sense, sinr_s: :func:`slot_physics`'s outputs.
        num_slots .. sweeps: :func:`shielded_move`'s constants; alt: (K,) m; d_min: m;
            mi_min: R^MI_min bits; noise_uav: W.
        mi_bits, total_rate: (E,), updated in place.
        h_traj (E, N, K, 2), h_delta (E, N), h_comm (E, N, M, K), h_sense (E, N, M, B), h_rate
            (E, N, K), h_mi (E, N): the history, slot n of each environment written.
        nxt: (E, K, 2); shield, sum_rate, mi, separation, shortfall: (E,); log_rate, rate:
            (E, K); new_slot: (E,) int64 n + 1; done: (E,) bool. All written.
        with_mi: also the slot's MI (mi, its history, the totals, the shortfall); else the
            caller computes those from sinr_s.
    """
    shielded_move(pos, vel, end, slot, num_slots, v_max, slot_s, step_max, hreq, separate, sweeps, nxt, shield)
    slot_tail(gains, comm, noise_uav, sinr_s, delta, log_rate, rate, sum_rate, mi, with_mi)
    separation_shortfall(pos, alt, d_min, separation)
    for e in range(pos.shape[0]):
        n = slot[e]
        h_traj[e, n] = pos[e]
        h_delta[e, n] = delta[e]
        h_comm[e, n] = comm[e]
        h_sense[e, n] = sense[e]
        h_rate[e, n] = rate[e]
        total_rate[e] += sum_rate[e]
        new_slot[e] = n + 1
        done[e] = n + 1 >= num_slots
        if with_mi:
            h_mi[e, n] = mi[e]
            mi_bits[e] += mi[e]
            shortfall[e] = max(mi_min - mi_bits[e], 0.0) if done[e] else 0.0


@njit(cache=True)
def uniform_sensing_sinr(pos, bs, alt, phase_half, nx_f, ny_f, nx, ny, inv_np, weights, radar_gain, power, noise_bs,
                         out):  # fmt: skip
    """Sensing SINRs (P, M, B) at the positions pos (P, K, 2) m with BS layouts bs (P, M, 2) m
    and the same sensing powers ``power`` (M, B) W everywhere (the latest-safe MI shield's
    uniform powers at delta = 1): the loops of :func:`slot_physics` up to the coefficients,
    then :func:`~coisac_env.physics._kernels.sensing_sinr_table`, one position at a time (small
    scratch), so the numbers are bit for bit those of
    :func:`~coisac_env.physics.sensing.sensing_coefficients` and
    :func:`~coisac_env.physics.sensing.sensing_sinr`. The other arguments as :func:`slot_physics`'s.
    """
    p_, k_ = pos.shape[0], pos.shape[1]
    m_, b_ = bs.shape[1], power.shape[1]
    phi, omega, dist = np.empty((1, m_, k_)), np.empty((1, m_, k_)), np.empty((1, m_, k_))
    inv_d2 = np.empty((1, m_, k_))
    phases = np.empty((8, m_ * k_))
    signal, cross = np.empty((1, m_, b_)), np.empty((1, m_, m_, b_))
    pw = np.empty((1, m_, b_))
    pw[0] = power
    for p in range(p_):
        _phys.cosines_table(pos[p : p + 1], bs[p : p + 1], alt, phi, omega, dist)
        _phys.phases_table(phi.reshape(-1), omega.reshape(-1), phase_half, phase_half, nx_f, ny_f, phases)
        d = dist.reshape(-1)
        inv1 = inv_d2.reshape(-1)
        for i in range(d.shape[0]):
            inv1[i] = 1.0 / (d[i] * d[i])
        _phys.coefficient_table(phases, inv_d2, weights, nx, ny, inv_np, radar_gain, signal, cross)
        _phys.sensing_sinr_table(signal, cross, pw, noise_bs, out[p : p + 1])
