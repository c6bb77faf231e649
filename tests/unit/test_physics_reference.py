"""The vectorized physics against the brute-force reference of MODEL.md (tests/reference_model.py).

Random small scenarios (K 1..4, M 1..3, N 2..6, arrays 1..5 x 1..5 with spacings up to one
wavelength, small random codebooks, unequal altitudes) and random plans: every figure of merit
agrees to 1e-9 relative and the violation sets agree exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference_model import reference_evaluate, violation_keys

from coisac_env.physics import (
    best_server_mask,
    channel_gains,
    comm_sinr,
    direction_cosines,
    evaluate,
    radar_mi,
    sensing_coefficients,
    sensing_sinr,
    slot_mi,
    slot_rates,
    uav_rates,
)
from coisac_env.plan import straight_plan
from coisac_env.scenario import get_scenario

RTOL = 1e-9


def close(got, ref, rtol=RTOL, floor=1e-12):
    """assert_allclose with an absolute floor relative to the largest reference value (for nulls)."""
    ref = np.asarray(ref, dtype=float)
    scale = float(np.max(np.abs(ref))) if ref.size else 0.0
    np.testing.assert_allclose(got, ref, rtol=rtol, atol=floor * scale)


def check_against_reference(sc, traj, delta, comm, sense):
    ev = evaluate(sc, traj, delta, comm, sense)
    ref = reference_evaluate(sc, traj, delta, comm, sense)
    assert ev.sum_rate == pytest.approx(ref["sum_rate"], rel=RTOL, abs=1e-300)
    assert ev.radar_mi == pytest.approx(ref["radar_mi"], rel=RTOL, abs=1e-300)
    close(ev.rate_per_slot, ref["rate_per_slot"])
    close(ev.rate_per_uav, ref["rate_per_uav"])
    close(ev.mi_per_slot, ref["mi_per_slot"])
    close(ev.comm_sinr, ref["comm_sinr"])
    got = violation_keys(ev.violations)
    assert set(got) == ref["violations"]
    for key, amount in got.items():
        assert amount == pytest.approx(ref["violation_amounts"][key], rel=1e-9, abs=1e-12), key
    assert ev.feasible == ref["feasible"]
    return ev, ref


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("num_bs", [1, 2, 3])
@pytest.mark.parametrize("num_uavs", [1, 2, 3, 4])
def test_evaluate_matches_reference(random_scenario, random_plan, num_uavs, num_bs, seed):
    rng = np.random.default_rng([num_uavs, num_bs, seed])
    sc = random_scenario(rng, num_uavs=num_uavs, num_bs=num_bs)
    traj, delta, comm, sense = random_plan(rng, sc)
    check_against_reference(sc, traj, delta, comm, sense)


def test_random_plans_cover_feasible_and_infeasible_cases(random_scenario, random_plan):
    """The random cases above are not all alike: they break many kinds of constraint, and some hold."""
    kinds: set[str] = set()
    feasible = 0
    for seed in range(40):
        rng = np.random.default_rng(1000 + seed)
        sc = random_scenario(rng)
        traj, delta, comm, sense = random_plan(rng, sc, jitter_m=float(rng.choice([0.0, 8.0])))
        if rng.random() < 0.5:  # make some plans feasible-looking
            delta = np.clip(delta, 0.05, 1.0)
            comm = np.minimum(comm, sc.p_comm_max_w / sc.num_uavs)
            sense = np.minimum(sense, sc.p_sense_max_w)
        ev, ref = check_against_reference(sc, traj, delta, comm, sense)
        kinds |= {v.constraint for v in ev.violations}
        feasible += ref["feasible"]
    assert {"start", "end", "speed", "comm_power", "sensing_energy", "delta"} <= kinds
    assert feasible >= 1


def test_intermediate_gains_match_reference(rng, random_scenario, random_plan):
    for _ in range(8):
        sc = random_scenario(rng)
        traj, delta, comm, sense = random_plan(rng, sc)
        ref = reference_evaluate(sc, traj, delta, comm, sense)
        gains = channel_gains(traj, sc)
        for m in range(sc.num_bs):
            for k in range(sc.num_uavs):  # relative to the desired gain beta_mk Np of that row
                close(gains[:, m, k, :], ref["gains"][:, m, k, :])
        np.testing.assert_allclose(
            np.diagonal(gains, axis1=-2, axis2=-1),
            sc.beta0 * sc.array.num_elements / ref["distances"] ** 2,
            rtol=1e-12,
        )
        coef = sensing_coefficients(traj, sc)
        sp = sense.reshape(sc.num_slots, sc.num_bs, sc.num_beams)
        close(sensing_sinr(coef, sp), ref["sensing_sinr"], floor=1e-12)
        from coisac_env.physics import beam_gains

        phi, omega, _ = direction_cosines(traj, sc.bs_xy, sc.altitudes)
        close(beam_gains(phi, omega, sc), ref["beam_gains"], floor=1e-12)


def test_flat_and_grid_sensing_powers_agree(rng, random_scenario, random_plan):
    sc = random_scenario(rng, num_bs=2)
    traj, delta, comm, sense = random_plan(rng, sc)
    flat = sense.reshape(sc.num_slots, sc.num_bs, sc.num_beams)
    a, b = evaluate(sc, traj, delta, comm, sense), evaluate(sc, traj, delta, comm, flat)
    assert a.sum_rate == b.sum_rate and a.radar_mi == b.radar_mi
    assert a.violations == b.violations
    ref = reference_evaluate(sc, traj, delta, comm, flat)
    assert a.radar_mi == pytest.approx(ref["radar_mi"], rel=RTOL)


@pytest.mark.parametrize("name", ["paper-1", "paper-2"])
def test_paper_straight_plans_match_reference(name):
    sc = get_scenario(name)
    plan = straight_plan(sc)
    ev, ref = check_against_reference(sc, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power)
    assert ev.feasible and ref["feasible"]
    assert ev.radar_mi == pytest.approx(sc.mi_min_bits, rel=1e-9)  # the smallest delta meeting the budget


def test_one_bs_one_uav_overhead_closed_forms():
    """One BS, one UAV overhead, one beam pointing straight down: SINRs and MI in closed form."""
    h, eta_c, eta_s, delta = 64.0, 3.0, 2.5, 0.3
    sc = get_scenario(
        "paper-1",
        num_slots=3,
        altitude_m=[h],
        bs_positions_m=[[5.0, 5.0]],
        start_m=[[5.0, 5.0]],
        end_m=[[5.0, 5.0]],
        codebook={"q": 1, "l": 1, "zenith_deg": [-10.0, 10.0], "azimuth_deg": [0.0, 90.0]},
        **{"array.nx": 3, "array.ny": 4},
    )
    n = sc.num_slots
    traj = np.tile(sc.start_xy, (n, 1, 1))
    ev = evaluate(sc, traj, np.full(n, delta), np.full((n, 1, 1), eta_c), np.full((n, 1, 1, 1), eta_s))
    sinr_c = eta_c * sc.beta0 * 12 / (h**2 * sc.noise_uav_w)
    np.testing.assert_allclose(ev.comm_sinr, sinr_c, rtol=1e-12)
    assert ev.sum_rate == pytest.approx(n * (1 - delta) * math.log2(1 + sinr_c), rel=1e-12)
    sinr_s = sc.radar_ref_gain / h**4 * eta_s * 12**2 / sc.noise_bs_w
    assert ev.radar_mi == pytest.approx(n * delta * math.log2(1 + sinr_s), rel=1e-12)


def test_best_server_mask_picks_the_largest_desired_gain(rng, random_scenario, random_plan):
    sc = random_scenario(rng, num_bs=3, num_uavs=3)
    traj = random_plan(rng, sc)[0]
    gains = channel_gains(traj, sc)
    mask = best_server_mask(gains)
    _, _, dist = direction_cosines(traj, sc.bs_xy, sc.altitudes)
    for n in range(sc.num_slots):
        for k in range(sc.num_uavs):
            assert mask[n, :, k].sum() == 1
            assert mask[n, int(np.argmin(dist[n, :, k])), k]  # strongest = nearest (same Np everywhere)


def test_batched_leading_axes_equal_a_loop(rng, random_scenario, random_plan):
    sc = random_scenario(rng, num_uavs=3, num_bs=2, num_slots=4)
    plans = [random_plan(rng, sc) for _ in range(5)]
    traj = np.stack([p[0] for p in plans])  # (B, N, K, 2)
    delta = np.stack([p[1] for p in plans])  # (B, N)
    comm = np.stack([p[2] for p in plans])  # (B, N, M, K)
    sense = np.stack([p[3].reshape(sc.num_slots, sc.num_bs, -1) for p in plans])  # (B, N, M, Bm)

    phi, omega, dist = direction_cosines(traj, sc.bs_xy, sc.altitudes)
    gains = channel_gains(traj, sc)
    sinr = comm_sinr(gains, comm, sc.noise_uav_w)
    coef = sensing_coefficients(traj, sc)
    ssinr = sensing_sinr(coef, sense)
    assert gains.shape == (5, 4, 2, 3, 3) and ssinr.shape == (5, 4, 2, sc.num_beams)
    mi = radar_mi(ssinr, delta)
    assert mi.shape == (5,)
    # A batch over two axes as well: (5, 1, N, K, 2).
    np.testing.assert_allclose(channel_gains(traj[:, None], sc)[:, 0], gains, rtol=1e-15)
    for b in range(5):
        p, o, d = direction_cosines(traj[b], sc.bs_xy, sc.altitudes)
        np.testing.assert_array_equal(phi[b], p)
        np.testing.assert_array_equal(omega[b], o)
        np.testing.assert_array_equal(dist[b], d)
        g = channel_gains(traj[b], sc)
        np.testing.assert_allclose(gains[b], g, rtol=1e-14, atol=0)
        s = comm_sinr(g, comm[b], sc.noise_uav_w)
        np.testing.assert_allclose(sinr[b], s, rtol=1e-14)
        np.testing.assert_allclose(uav_rates(sinr, delta)[b], uav_rates(s, delta[b]), rtol=1e-14)
        np.testing.assert_allclose(slot_rates(sinr, delta)[b], slot_rates(s, delta[b]), rtol=1e-14)
        c = sensing_coefficients(traj[b], sc)
        np.testing.assert_allclose(coef.signal[b], c.signal, rtol=1e-14)
        np.testing.assert_allclose(coef.cross[b], c.cross, rtol=1e-14)
        ss = sensing_sinr(c, sense[b])
        np.testing.assert_allclose(ssinr[b], ss, rtol=1e-14)
        np.testing.assert_allclose(slot_mi(ssinr, delta)[b], slot_mi(ss, delta[b]), rtol=1e-14)
        ev = evaluate(sc, traj[b], delta[b], comm[b], sense[b])
        assert mi[b] == pytest.approx(ev.radar_mi, rel=1e-13)
        ref = reference_evaluate(sc, traj[b], delta[b], comm[b], sense[b])
        assert mi[b] == pytest.approx(ref["radar_mi"], rel=RTOL)
        close(sinr[b], ref["comm_sinr"])


def test_comm_sinr_keeps_interference_far_below_the_signal():
    """Hand-derived: one BS, two UAVs, desired gain 1e15, cross gain 1e-3, unit powers, noise
    1e-9 W: gamma = 1e15 / (1e-3 + 1e-9). As total - signal the 1e-3 W of interference would
    vanish below the rounding of 1e15 (gamma 1e24)."""
    from coisac_env.physics.comm import comm_sinr

    gains = np.array([[[1e15, 1e-3], [1e-3, 1e15]]])  # (M=1, K=2, K=2)
    sinr = comm_sinr(gains, np.ones((1, 2)), 1e-9)
    np.testing.assert_allclose(sinr, 1e15 / (1e-3 + 1e-9), rtol=1e-12)
