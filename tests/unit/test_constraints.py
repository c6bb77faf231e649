"""check_constraints by hand: each constraint of (P1), its amount, the order and the tolerances."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from reference_model import reference_constraints, violation_keys

from coisac_env.physics import CONSTRAINTS, NON_FINITE, Violation, check_constraints, evaluate
from coisac_env.plan import straight_plan
from coisac_env.scenario import get_scenario


@pytest.fixture(scope="module")
def sc():
    """paper-2 on 5 slots (tau = 8 s, V_max tau = 200 m), 2 x 2 codebook, small MI budget."""
    return get_scenario("paper-2", num_slots=5, mi_min_bits=1.0, **{"codebook.q": 2, "codebook.l": 2})


@pytest.fixture
def arrays(sc):
    plan = straight_plan(sc)
    assert plan.evaluate().feasible
    return [np.array(a, dtype=float) for a in (plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power)]


def check(sc, arrays, mi=None):
    traj, delta, comm, sense = arrays
    flat = sense.reshape(sc.num_slots, sc.num_bs, sc.num_beams)
    if mi is None:
        mi = evaluate(sc, traj, delta, comm, sense, check=False).radar_mi
    got = check_constraints(sc, traj, delta, comm, flat, mi)
    ref = reference_constraints(sc, traj, delta, comm, sense, mi)
    assert set(violation_keys(got)) == set(ref)
    for key, amount in violation_keys(got).items():
        assert amount == pytest.approx(ref[key], rel=1e-12, abs=1e-12)
    return got


def test_constraint_names_follow_model_md():
    assert CONSTRAINTS == ("start", "end", "speed", "separation", "comm_power", "sensing_energy", "delta", "radar_mi")


def test_feasible_plan_has_no_violations(sc, arrays):
    assert check(sc, arrays) == []


def test_each_constraint_with_its_amount(sc, arrays):
    traj, delta, comm, sense = arrays
    traj[0, 1] += [3.0, 4.0]  # start off by 5 m
    traj[-1, 2] += [0.0, -0.25]  # end off by 0.25 m
    traj[2, 0] += [0.0, 260.0]  # sideways at slot 2: moves 1->2 and 2->3 of sqrt(125^2 + 260^2) m (cap 200 m)
    comm[1, 2, 0] += 4.0  # BS 2 in slot 1: 14 W for a 10 W budget
    delta[4] = 0.8
    sense[4, 0] *= 3.0  # energy 3 x 0.8 x Q L P^s at BS 0 in slot 4
    delta[3] = 1.25
    sense[3] *= 0.5  # keep slot 3's energy within budget
    got = check(sc, arrays, mi=0.75)
    by_kind = {}
    for v in got:
        by_kind.setdefault(v.constraint, []).append(v)
    # The order is MODEL.md's.
    order = [CONSTRAINTS.index(v.constraint) for v in got]
    assert order == sorted(order)
    assert [(v.slot, v.uav, v.bs) for v in by_kind["start"]] == [(0, 1, None)]
    assert by_kind["start"][0].amount == pytest.approx(5.0)
    assert [(v.slot, v.uav, v.bs) for v in by_kind["end"]] == [(4, 2, None)]
    assert by_kind["end"][0].amount == pytest.approx(0.25)
    speed = {(v.slot, v.uav): v.amount for v in by_kind["speed"]}
    step = np.hypot(125.0, 260.0)
    assert speed == {(1, 0): pytest.approx(step - 200.0), (2, 0): pytest.approx(step - 200.0)}
    assert "separation" not in by_kind
    assert [(v.slot, v.uav, v.bs, v.amount) for v in by_kind["comm_power"]] == [(1, None, 2, pytest.approx(4.0))]
    d = delta[4]
    energy_w = 3.0 * d * sc.p_sense_max_w  # average sensing power (W) delta * sum_b eta / (Q L)
    se = by_kind["sensing_energy"]
    assert [(v.slot, v.uav, v.bs) for v in se] == [(4, None, 0)]
    assert se[0].amount == pytest.approx(energy_w - sc.p_sense_max_w)
    assert [(v.slot, v.amount) for v in by_kind["delta"]] == [(3, pytest.approx(0.25))]
    assert [(v.slot, v.uav, v.bs, v.amount) for v in by_kind["radar_mi"]] == [(None, None, None, pytest.approx(0.25))]


def test_separation_pairs_and_altitudes(arrays):
    sc = get_scenario("paper-2", num_slots=5, altitude_m=[80, 80, 95], mi_min_bits=0.0, v_max_mps=1e3)
    sc = sc.with_overrides(codebook={"q": 1, "l": 2})
    traj, delta, comm, _ = arrays
    sense = np.ones((5, 3, 1, 2))
    traj[2, 0] = traj[2, 1] + [6.0, 8.0]  # UAVs 0 and 1: 10 m apart, same altitude
    traj[3, 2] = traj[3, 1] + [0.0, 0.0]  # UAVs 1 and 2: 15 m apart, vertically
    got = check(sc, [traj, delta, comm, sense])
    assert [(v.constraint, v.slot, v.uav, v.bs) for v in got] == [
        ("separation", 2, [0, 1], None),
        ("separation", 3, [1, 2], None),
    ]
    assert got[0].amount == pytest.approx(10.0) and got[1].amount == pytest.approx(5.0)
    d = got[0].to_dict()
    assert d == {"constraint": "separation", "slot": 2, "uav": [0, 1], "bs": None, "amount": pytest.approx(10.0)}


def test_negative_delta_is_a_delta_violation_only(sc, arrays):
    traj, delta, comm, sense = arrays
    delta[1] = -0.5
    sense[1] *= 100.0  # with delta < 0 no energy is spent
    got = check(sc, arrays, mi=5.0)
    assert [(v.constraint, v.slot, v.amount) for v in got] == [("delta", 1, pytest.approx(0.5))]


@pytest.mark.parametrize("inside", [True, False])
def test_tolerances(sc, arrays, inside):
    """Relative 1e-6 on budgets and speed, 1e-6 m on positions, 1e-6 on delta (MODEL.md)."""
    traj, delta, comm, sense = arrays
    f = 0.5 if inside else 3.0  # in units of the tolerance
    traj[0, 0, 0] += f * 1e-6  # start
    traj[-1, 1, 1] -= f * 1e-6  # end
    comm[0, 0] *= 1 + f * 1e-6  # load = P (1 + f 1e-6)
    scale = (1 + f * 1e-6) / delta[2]
    sense[2, 1] *= scale  # energy = Q L P (1 + f 1e-6)
    delta[4] = 1 + f * 1e-6
    sense[4] /= delta[4]
    mi = sc.mi_min_bits * (1 - f * 1e-6)
    got = check(sc, arrays, mi=mi)
    if inside:
        assert got == []
    else:
        assert [(v.constraint, v.slot) for v in got] == [
            ("start", 0),
            ("end", 4),
            ("comm_power", 0),
            ("sensing_energy", 2),
            ("delta", 4),
            ("radar_mi", None),
        ]


def test_speed_at_the_cap_is_fine_and_just_over_is_not(sc):
    n = sc.num_slots
    traj = np.zeros((n, sc.num_uavs, 2)) + sc.start_xy
    traj[:, 0, 0] = np.arange(n) * sc.max_step_m  # exactly V_max tau per move
    args = (np.full(n, 0.5), np.zeros((n, 3, 3)), np.zeros((n, 3, sc.num_beams)), 10.0)
    got = check_constraints(sc, traj, *args)
    assert "speed" not in {v.constraint for v in got}
    traj[3:, 0, 0] += 1e-3  # the move from slot 2 to 3 is 1 mm too long
    speed = [v for v in check_constraints(sc, traj, *args) if v.constraint == "speed"]
    assert [(v.slot, v.uav) for v in speed] == [(2, 0)]
    assert speed[0].amount == pytest.approx(1e-3, rel=1e-6)


def test_violation_is_frozen_and_serializable():
    v = Violation("comm_power", 3, None, 1, 0.5)
    assert v.to_dict() == {"constraint": "comm_power", "slot": 3, "uav": None, "bs": 1, "amount": 0.5}
    with pytest.raises(AttributeError):
        v.amount = 1.0  # type: ignore[misc]
    assert math.isfinite(v.amount)


# --- non-finite values are never feasible (issue 10, item 1) ----------------------------------
@pytest.mark.parametrize(
    "edit, constraint",
    [
        (lambda t, d, c, s: t.__setitem__((0, 1, 0), np.nan), "start"),
        (lambda t, d, c, s: t.__setitem__((-1, 2, 1), np.inf), "end"),
        (lambda t, d, c, s: t.__setitem__((2, 0, 0), np.nan), "speed"),
        (lambda t, d, c, s: t.__setitem__((2, 0, 0), np.nan), "separation"),
        (lambda t, d, c, s: c.__setitem__((1, 2, 0), np.nan), "comm_power"),
        (lambda t, d, c, s: c.__setitem__((1, 2, 0), np.inf), "comm_power"),
        (lambda t, d, c, s: s.__setitem__((3, 1, 0, 1), np.nan), "sensing_energy"),
        (lambda t, d, c, s: d.__setitem__(2, np.nan), "delta"),
        (lambda t, d, c, s: d.__setitem__(2, np.nan), "sensing_energy"),
    ],
)
def test_a_nan_input_is_a_violation_of_its_constraint(sc, arrays, edit, constraint):
    traj, delta, comm, sense = arrays
    assert check_constraints(sc, traj, delta, comm, sense.reshape(5, 3, 4), 10.0) == []
    edit(traj, delta, comm, sense)
    got = check_constraints(sc, traj, delta, comm, sense.reshape(5, 3, 4), 10.0)
    hits = [v for v in got if v.constraint == constraint]
    assert hits, got
    assert all(not math.isfinite(v.amount) for v in hits)
    assert all(v.to_dict()["amount"] is None for v in hits)  # strict JSON: null


@pytest.mark.parametrize("mi", [math.nan, math.inf, -math.inf])
def test_a_non_finite_mi_is_a_radar_mi_violation(sc, arrays, mi):
    traj, delta, comm, sense = arrays
    got = check_constraints(sc, traj, delta, comm, sense.reshape(5, 3, 4), mi)
    assert [(v.constraint, v.slot) for v in got] == [("radar_mi", None)]
    assert got[0].to_dict()["amount"] is None


def test_non_finite_rates_are_reported_per_slot_and_uav(sc, arrays):
    traj, delta, comm, sense = arrays
    rates = np.ones((5, 3))
    rates[1, 2], rates[4, 0] = np.nan, -np.inf
    got = check_constraints(sc, traj, delta, comm, sense.reshape(5, 3, 4), 10.0, rates)
    assert [(v.constraint, v.slot, v.uav) for v in got] == [(NON_FINITE, 1, 2), (NON_FINITE, 4, 0)]
    assert NON_FINITE not in CONSTRAINTS


def test_evaluate_never_calls_a_nan_plan_feasible(sc, arrays):
    """The evaluator itself, with NaN arrays that bypass Plan's validation (as a buggy caller could)."""
    traj, delta, comm, sense = arrays
    comm[2, 0, 1] = np.nan  # NaN power: NaN SINR, NaN rates, NaN sum rate
    ev = evaluate(sc, traj, delta, comm, sense)
    assert math.isnan(ev.sum_rate) and not ev.feasible
    kinds = {v.constraint for v in ev.violations}
    assert {"comm_power", NON_FINITE} <= kinds
    doc = ev.to_dict()
    assert doc["sum_rate"] is None and doc["feasible"] is False
    json.dumps(doc, allow_nan=False)  # strict JSON
    # Without the checks, `feasible` still refuses a non-finite figure.
    assert not evaluate(sc, traj, delta, comm, sense, check=False).feasible


def test_an_extreme_finite_delta_gives_null_figures_and_violations(sc, arrays):
    """Issue 10: delta[0] = 1e308 made `--json` print -Infinity; now null, plus the violations."""
    traj, delta, comm, sense = arrays
    delta[0] = 1e308
    ev = evaluate(sc, traj, delta, comm, sense)
    doc = ev.to_dict()
    text = json.dumps(doc, allow_nan=False)
    assert doc["feasible"] is False
    assert doc["sum_rate"] is None and doc["rate_per_slot"][0] is None  # (1 - 1e308) * rate = -inf
    assert doc["rate_per_slot"][1:] == pytest.approx(ev.rate_per_slot[1:].tolist())  # the other slots stay
    kinds = {(v["constraint"], v["slot"]) for v in json.loads(text)["violations"]}
    assert {("delta", 0), ("sensing_energy", 0), (NON_FINITE, 0)} <= kinds


def test_budget_met_is_the_checks_budget_test_for_numbers_and_arrays(sc, arrays):
    from coisac_env.physics import REL_TOL, budget_met
    from coisac_env.physics.stochastic import StochasticEvaluation

    edge = 100.0 * (1 - REL_TOL)  # the tolerance's edge: met; just below it: not
    mis = [100.0, edge, edge * (1 - 1e-12), 250.0, 0.0, math.nan, math.inf]
    want = [True, True, False, True, False, False, False]
    assert [budget_met(m, 100.0) for m in mis] == want
    assert all(type(budget_met(m, 100.0)) is bool for m in mis)
    np.testing.assert_array_equal(budget_met(np.array(mis).reshape(7, 1), 100.0), np.array(want).reshape(7, 1))
    # check_constraints reports radar_mi exactly where budget_met says no (sc's budget, 1 bit)
    traj, delta, comm, sense = arrays
    for m in (1.0, 1.0 - 0.5e-6, 1.0 - 2e-6, math.nan, math.inf):
        got = check_constraints(sc, traj, delta, comm, sense.reshape(5, 3, 4), m)
        assert any(v.constraint == "radar_mi" for v in got) == (not budget_met(m, sc.mi_min_bits))
    # the draws' budget share counts the same test (an infinite draw does not meet it)
    draws = StochasticEvaluation({}, 0, np.ones(4), np.array([1.0, 0.999, math.inf, math.nan]), 1.0)
    assert draws.budget_met_probability == 0.25
