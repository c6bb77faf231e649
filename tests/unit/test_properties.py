"""Properties of the physics and of the constraint checks (Hypothesis, modest example counts)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_model import reference_evaluate, violation_keys

from coisac_env.physics import (
    channel_gains,
    comm_sinr,
    evaluate,
    sensing_coefficients,
    sensing_sinr,
    slot_mi,
)
from coisac_env.plan import straight_plan

# Derandomized: the same examples on every run (and in CI), no example database written.
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)
seeds = st.integers(0, 2**32 - 1)


@SETTINGS
@given(seed=seeds, k=st.integers(1, 4), m=st.integers(1, 3))
def test_sinrs_are_nonnegative_and_finite(random_scenario, random_plan, seed, k, m):
    rng = np.random.default_rng(seed)
    sc = random_scenario(rng, num_uavs=k, num_bs=m)
    traj, delta, comm, sense = random_plan(rng, sc)
    sinr = comm_sinr(channel_gains(traj, sc), comm, sc.noise_uav_w)
    ssinr = sensing_sinr(sensing_coefficients(traj, sc), sense.reshape(sc.num_slots, m, -1))
    assert sinr.shape == (sc.num_slots, k) and ssinr.shape == (sc.num_slots, m, sc.num_beams)
    assert np.all(np.isfinite(sinr)) and np.all(sinr >= 0)
    assert np.all(np.isfinite(ssinr)) and np.all(ssinr >= 0)
    # Zero power means zero SINR, on that link only.
    comm0 = comm.copy()
    comm0[:, :, 0] = 0.0
    assert np.all(comm_sinr(channel_gains(traj, sc), comm0, sc.noise_uav_w)[:, 0] == 0)


@SETTINGS
@given(seed=seeds, k=st.integers(1, 4), scale=st.floats(1.001, 10.0))
def test_single_bs_mi_is_nondecreasing_in_every_sensing_power(random_scenario, random_plan, seed, k, scale):
    rng = np.random.default_rng(seed)
    sc = random_scenario(rng, num_uavs=k, num_bs=1)
    traj, delta, _, sense = random_plan(rng, sc)
    delta = np.abs(delta)  # MI counts positively
    coef = sensing_coefficients(traj, sc)
    sp = sense.reshape(sc.num_slots, 1, sc.num_beams)
    base = slot_mi(sensing_sinr(coef, sp), delta)
    for n in range(sc.num_slots):
        for b in range(sc.num_beams):
            more = sp.copy()
            more[n, 0, b] = more[n, 0, b] * scale + 1e-3
            mi = slot_mi(sensing_sinr(coef, more), delta)
            assert mi[n] >= base[n] * (1 - 1e-12)
            others = np.arange(sc.num_slots) != n
            np.testing.assert_array_equal(mi[others], base[others])
    # All powers up together, too.
    assert slot_mi(sensing_sinr(coef, sp * scale), delta).sum() >= base.sum() * (1 - 1e-12)


@SETTINGS
@given(seed=seeds, k=st.integers(1, 4), m=st.integers(1, 3))
def test_rate_is_nonincreasing_in_delta(random_scenario, random_plan, seed, k, m):
    rng = np.random.default_rng(seed)
    sc = random_scenario(rng, num_uavs=k, num_bs=m)
    traj, delta, comm, sense = random_plan(rng, sc)
    delta = rng.uniform(0.0, 1.0, size=sc.num_slots)
    higher = delta + rng.uniform(0.0, 1.0, size=sc.num_slots) * (1.0 - delta)
    low = evaluate(sc, traj, delta, comm, sense, check=False)
    high = evaluate(sc, traj, higher, comm, sense, check=False)
    assert np.all(high.rate_per_slot <= low.rate_per_slot * (1 + 1e-12) + 1e-300)
    assert np.all(high.rate_per_uav <= low.rate_per_uav * (1 + 1e-12) + 1e-300)
    assert high.sum_rate <= low.sum_rate * (1 + 1e-12)
    full = evaluate(sc, traj, np.ones(sc.num_slots), comm, sense, check=False)
    assert full.sum_rate == 0.0


# --- constraint checks: break one constraint at a time ---------------------------------------
def _base(rng, random_scenario, **kw):
    """A random scenario and its straight plan, with delta about 0.5 (MI budget half of the delta=1 MI)."""
    sc = random_scenario(rng, **kw)
    full = straight_plan(sc.with_overrides(mi_min_bits=0.0))
    mi_full = evaluate(sc, full.trajectory, np.ones(sc.num_slots), full.comm_power, full.sensing_power).radar_mi
    sc = sc.with_overrides(mi_min_bits=0.5 * mi_full)
    plan = straight_plan(sc)
    arrays = [np.array(a, dtype=float) for a in (plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power)]
    return sc, arrays, mi_full


def _violations(sc, arrays):
    ev = evaluate(sc, *arrays)
    ref = reference_evaluate(sc, *arrays)
    got = violation_keys(ev.violations)
    assert set(got) == ref["violations"]
    return set(got)


@SETTINGS
@given(seed=seeds, k=st.integers(1, 4), m=st.integers(1, 3))
def test_straight_plan_is_feasible(random_scenario, seed, k, m):
    rng = np.random.default_rng(seed)
    sc, arrays, mi_full = _base(rng, random_scenario, num_uavs=k, num_bs=m)
    assert _violations(sc, arrays) == set()
    assert evaluate(sc, *arrays).radar_mi == pytest.approx(0.5 * mi_full, rel=1e-9)
    assert arrays[1][0] == pytest.approx(0.5, rel=1e-9)


BREAKS = ["start", "end", "speed", "separation", "comm_power", "sensing_energy", "delta_high", "delta_low", "radar_mi"]


@pytest.mark.parametrize("what", BREAKS)
@settings(max_examples=15, deadline=None, derandomize=True, database=None)
@given(seed=seeds, k=st.integers(1, 4), m=st.integers(1, 3), n=st.integers(3, 6))
def test_checks_flag_exactly_the_broken_constraint(random_scenario, seed, k, m, n, what):
    rng = np.random.default_rng(seed)
    if what == "separation":
        k = max(k, 2)
    sc, arrays, mi_full = _base(rng, random_scenario, num_uavs=k, num_bs=m, num_slots=n, alt_spread_m=4.0)
    traj, delta, comm, sense = arrays
    slot = int(rng.integers(1, n - 1))  # an interior slot
    uav = int(rng.integers(k))
    bs = int(rng.integers(m))
    check_sc = sc.with_overrides(mi_min_bits=0.0)  # only "radar_mi" looks at the budget
    cap = sc.max_step_m
    if what == "start":
        angle = rng.uniform(0.0, 2 * np.pi)
        traj[0, uav] += 0.05 * np.array([np.cos(angle), np.sin(angle)])
        expected = {("start", 0, uav)}
    elif what == "end":
        traj[-1, uav] -= 0.1
        expected = {("end", n - 1, uav)}
    elif what == "speed":
        away = -1.0 if uav == 0 else 1.0 if uav == k - 1 else 0.0  # outer lanes move outwards
        traj[slot, uav] += [0.0, 2.0 * cap * away] if away else [2.0 * cap, 0.0]
        expected = {("speed", slot - 1, uav), ("speed", slot, uav)}
    elif what == "separation":
        check_sc = check_sc.with_overrides(v_max_mps=sc.v_max_mps * 1e3)  # jumps allowed, closeness not
        dh = sc.altitude_m[1] - sc.altitude_m[0]
        r = np.sqrt(max((0.5 * sc.d_min_m) ** 2 - dh**2, 0.0))
        traj[slot, 1] = traj[slot, 0] - [0.0, r]  # UAV 1 just below UAV 0 (away from the other lanes)
        expected = {("separation", slot, (0, 1))}
    elif what == "comm_power":
        comm[slot, bs, uav] += sc.p_comm_max_w * 0.01
        expected = {("comm_power", slot, bs)}
    elif what == "sensing_energy":
        sense[slot, bs] *= 2.2  # delta ~ 0.5: energy 1.1 x budget
        expected = {("sensing_energy", slot, bs)}
    elif what == "delta_high":
        delta[slot] = 1.2
        sense[slot] *= 0.5  # energy 0.6 x budget
        expected = {("delta", slot, None)}
    elif what == "delta_low":
        c = slot_mi(sensing_sinr(sensing_coefficients(traj, sc), sense.reshape(n, m, -1)), np.ones(n))
        slot = int(np.argmin(c))  # keep the MI positive
        delta[slot] = -1e-3
        expected = {("delta", slot, None)}
    else:  # radar_mi: a budget above what delta = 1 achieves
        check_sc = sc.with_overrides(mi_min_bits=1.5 * mi_full)
        expected = {("radar_mi", None, None)}
    assert _violations(check_sc, arrays) == expected
    assert not evaluate(check_sc, *arrays).feasible


def test_separation_counts_the_altitude_difference(random_scenario):
    rng = np.random.default_rng(5)
    sc = random_scenario(rng, num_uavs=2, num_slots=3, altitude_m=[50.0, 75.0], d_min_m=20.0)
    sc = sc.with_overrides(v_max_mps=sc.v_max_mps * 1e3, mi_min_bits=0.0)
    plan = straight_plan(sc)
    traj = plan.trajectory.copy()
    traj[1, 1] = traj[1, 0]  # same horizontal point, 25 m apart vertically > D_min: fine
    args = (plan.delta, plan.comm_power, plan.sensing_power)
    assert evaluate(sc, traj, *args).feasible
    low = sc.with_overrides(altitude_m=[50.0, 62.0])  # now only 12 m apart
    ev = evaluate(low, traj, *args)
    assert [(v.constraint, v.slot, v.uav) for v in ev.violations] == [("separation", 1, [0, 1])]
    assert ev.violations[0].amount == pytest.approx(8.0)


def test_tolerances_are_those_of_model_md(random_scenario):
    """Inside 1e-6 (relative, or m on positions) is feasible; well beyond it is not."""
    rng = np.random.default_rng(9)
    sc, (traj, delta, comm, sense), _ = _base(rng, random_scenario, num_uavs=2, num_bs=2, num_slots=4)
    sc = sc.with_overrides(mi_min_bits=0.0)
    ok = (traj.copy(), delta.copy(), comm.copy(), sense.copy())
    ok[0][0, 0, 0] += 5e-7
    ok[2][1, 0] *= 1 + 5e-7
    assert _violations(sc, ok) == set()
    bad = (traj.copy(), delta.copy(), comm.copy(), sense.copy())
    bad[0][0, 0, 0] += 5e-6
    bad[2][1, 0] *= 1 + 5e-6
    assert _violations(sc, bad) == {("start", 0, 0), ("comm_power", 1, 0)}
