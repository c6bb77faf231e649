"""The AO loop and the benchmark schemes on small scenarios; paper-size runs are marked slow."""

import json

import numpy as np
import pytest

from coisac_env.cli import main
from coisac_env.physics import best_server_mask, channel_gains, evaluate
from coisac_env.plan import Plan, read_plan, straight_line_trajectory
from coisac_env.scenario import get_scenario
from optimizer import SCHEMES, solve

SMALL = {"num_slots": 8, "codebook": {"q": 3, "l": 4}, "mi_min_bits": 5.0}


@pytest.fixture(scope="module")
def small():
    return get_scenario("paper-1", **SMALL)


@pytest.fixture(scope="module")
def results(small):
    return {name: solve(small, name, max_iter=3) for name in SCHEMES}


def _check_plan(sc, plan: Plan):
    ev = evaluate(sc, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power)
    assert ev.feasible, ev.violations
    assert ev.radar_mi >= sc.mi_min_bits
    assert plan.metrics["feasible"] is True
    assert plan.metrics["sum_rate"] == pytest.approx(ev.sum_rate, rel=1e-12)


@pytest.mark.parametrize("name", list(SCHEMES))
def test_scheme_feasible_and_monotone(small, results, name):
    res = results[name]
    assert res.status in ("converged", "max_iter")
    _check_plan(small, res.plan)
    objs = [rec.objective for rec in res.history]
    assert all(b >= a for a, b in zip(objs, objs[1:], strict=False)), objs
    assert res.plan_dict["format"] == "coisac-plan/1" and res.plan_dict["scheme"] == name
    for rec in res.history[1:]:
        for info in rec.blocks.values():
            assert {"status", "time_s", "accepted"} <= set(info)


def test_proposed_improves_on_the_start(results):
    res = results["proposed"]
    assert res.history[-1].objective > res.history[0].objective


def test_benchmark_structure(small, results):
    sc = small
    static = results["static"].plan
    np.testing.assert_allclose(static.trajectory, straight_line_trajectory(sc))
    up = results["uniform-power"].plan
    np.testing.assert_allclose(up.comm_power, sc.p_comm_max_w / sc.num_uavs)
    flat = up.sensing_power.reshape(sc.num_slots, sc.num_bs, -1)
    assert np.all(np.ptp(flat, axis=-1) == 0.0)
    assert np.all(up.delta * flat.sum(axis=-1).max(axis=-1) <= sc.num_beams * sc.p_sense_max_w * (1 + 1e-9))
    ut = results["uniform-time"].plan
    assert np.ptp(ut.delta) == 0.0
    bs = results["best-server"].plan
    mask = best_server_mask(channel_gains(bs.trajectory, sc))
    assert np.all(bs.comm_power[~mask] == 0.0)
    assert np.all((bs.comm_power > 0).sum(axis=1) <= 1)


def test_proposed_at_least_static(results):
    assert results["proposed"].plan.metrics["sum_rate"] >= results["static"].plan.metrics["sum_rate"] * (1 - 1e-3)


def test_per_uav_altitudes(small):
    sc = small.with_overrides(altitude_m=[70.0, 85.0, 100.0])
    res = solve(sc, "proposed", max_iter=2)
    _check_plan(sc, res.plan)


def test_infeasible_budget():
    sc = get_scenario("paper-1", **{**SMALL, "mi_min_bits": 1e6})
    res = solve(sc, "proposed", max_iter=2)
    assert res.status == "infeasible" and res.plan is None and res.plan_dict is None
    assert 0 < res.best_mi < 1e6


def test_unknown_option_or_scheme(small):
    from coisac_env.errors import InputError

    with pytest.raises(InputError):
        solve(small, "nope")
    with pytest.raises(InputError):
        solve(small, "proposed", bogus=1)


def test_cli_optimize(tmp_path, capsys):
    out = tmp_path / "plan.json"
    args = ["optimize", "--scenario", "paper-1", "--set", "num_slots=8", "--set", 'codebook={"q":3,"l":4}']
    assert main([*args, "--mi-min", "5", "--max-iter", "2", "--p-max", "12", "--quiet", "--out", str(out)]) == 0
    plan = read_plan(out)
    assert plan.scenario.p_comm_max_w == 12.0 and plan.scenario.p_sense_max_w == 12.0
    assert plan.evaluate().feasible
    assert json.loads(out.read_text())["metrics"]["feasible"] is True
    assert "sum rate" in capsys.readouterr().out
    assert main([*args, "--mi-min", "1e6", "--quiet", "--out", str(tmp_path / "no.json")]) == 3
    assert not (tmp_path / "no.json").exists()
    assert "infeasible" in capsys.readouterr().err
    assert main([*args, "--p-max", "-1", "--quiet"]) == 2
    assert main([*args, "--set", "bogus=1", "--quiet"]) == 2


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["paper-1", "paper-2"])
def test_paper_proposed_beats_benchmarks(preset):
    sc = get_scenario(preset, mi_min_bits=100.0)
    res = {name: solve(sc, name) for name in SCHEMES}
    best = res["proposed"].plan
    _check_plan(sc, best)
    for name, r in res.items():
        if r.plan is not None:
            _check_plan(sc, r.plan)
            assert best.metrics["sum_rate"] >= r.plan.metrics["sum_rate"] * (1 - 1e-9), name
