"""Planning on the average channel model and with an MI margin (issue 13): the expected factors
and the expected MI against Monte Carlo draws and quadrature, the planning scope against the
physics' explicit arguments, and the optimizer's plans against the draws they are made for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coisac_env.cli import main as cli_main
from coisac_env.errors import InputError
from coisac_env.physics import channel_gains, evaluate, sensing_coefficients
from coisac_env.physics.channels import carrier_ghz, expected, tgpp_uma_av
from coisac_env.physics.constraints import REL_TOL
from coisac_env.physics.geometry import slot_geometry
from coisac_env.physics.gradients import radar_terms_and_grad
from coisac_env.physics.stochastic import evaluate_draws
from coisac_env.scenario import ChannelConfig, get_scenario
from coisac_env.trajectories import greedy_trajectory
from optimizer import solve

SMALL = {"num_slots": 8, "codebook": {"q": 3, "l": 4}, "mi_min_bits": 5.0}
FAST = {"search": "none", "init": ("straight",), "max_iter": 3}


def _mc_mean(samples: np.ndarray) -> tuple[float, float]:
    return float(samples.mean()), float(samples.std(ddof=1) / math.sqrt(samples.size))


# --- expected factors and the expected MI against independent references --------------------
@pytest.mark.parametrize(("d_2d", "h", "shadowing"), [(300.0, 80.0, True), (900.0, 50.0, True), (600.0, 30.0, False)])
def test_mean_3gpp_factor_matches_monte_carlo(d_2d, h, shadowing):
    d3 = math.hypot(d_2d, h)
    n = 400_000
    loss_db, los = tgpp_uma_av.excess_loss_db(np.full(n, d3), h, 3.0, np.random.default_rng(7), shadowing)
    assert 0.0 < los.mean() < 1.0  # both LoS and NLoS links in the sample: the mixture is tested
    mean, se = _mc_mean(10.0 ** (-loss_db / 10.0))
    want = float(expected.mean_link_factor_3gpp(d3, h, 3.0, shadowing))
    assert abs(want - mean) < 4 * se, (want, mean, se)


def test_mean_3gpp_factor_above_100_m_is_the_lognormal_mean_by_hand():
    # h = 150 m: always LoS; the mean of 10^(-X/10), X ~ N(0, s^2) dB, is exp((s ln10/10)^2 / 2)
    d3, h, fc = 400.0, 150.0, 3.0
    s = 4.64 * math.exp(-0.0066 * h)
    pl_los = 28.0 + 22 * math.log10(d3) + 20 * math.log10(fc)
    fspl = 20 * math.log10(4e9 * math.pi * d3 * fc / 299_792_458.0)
    median = 10 ** (-(pl_los - fspl) / 10)
    want = median * math.exp((s * math.log(10) / 10) ** 2 / 2)
    assert expected.mean_link_factor_3gpp(d3, h, fc) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("x", [1e-3, 0.3, 1.0, 25.0, 4e3, 1e7])
def test_expected_log_of_an_exponential_echo(x):
    got = float(expected.expected_log2_1p_exponential(np.array([x]))[0])
    # Gauss-Laguerre quadrature of int e^-r log2(1 + r x) dr (accurate where log2(1 + r x) is
    # smooth on the nodes' scale: its singularity at r = -1/x far from 0)
    if x <= 1.0:
        nodes, weights = np.polynomial.laguerre.laggauss(80)
        assert got == pytest.approx(float(weights @ np.log2(1.0 + nodes * x)), rel=1e-6)
    rho = np.random.default_rng(3).exponential(1.0, 400_000)
    mean, se = _mc_mean(np.log2(1.0 + rho * x))
    assert abs(got - mean) < 4 * se + 1e-12
    assert got < math.log2(1.0 + x)  # Jensen


def test_expected_log_is_continuous_where_the_series_takes_over():
    edge = 1.0 / expected._ASYMPTOTIC_FROM
    a, b = expected.expected_log2_1p_exponential(np.array([edge * (1 - 1e-9), edge * (1 + 1e-9)]))
    assert a == pytest.approx(b, rel=1e-7)
    assert expected.expected_log2_1p_exponential(np.array([0.0]))[0] == 0.0


def _one_uav_scenario(**channel):
    """One UAV: every beam's echo comes from it, where the expected-MI formula is exact."""
    return get_scenario("paper-1", **SMALL, start_m=[[0.0, 0.0]], end_m=[[500.0, 0.0]], altitude_m=[80.0],
                        channel=channel)  # fmt: skip


@pytest.mark.parametrize("swerling", [1, 2])
def test_expected_mi_is_exact_for_one_uav(swerling):
    sc = _one_uav_scenario(swerling=swerling)
    traj = greedy_trajectory(sc)
    n, m, b = sc.num_slots, sc.num_bs, sc.num_beams
    delta, eta_s = np.full(n, 0.3), np.full((n, m, b), sc.p_sense_max_w)
    eta_c = np.full((n, m, 1), sc.p_comm_max_w)
    want = expected.expected_radar_mi(sc, traj, delta, eta_s)
    draws = evaluate_draws(sc, traj, delta, eta_c, eta_s, 3000, seed=1)
    mean, se = _mc_mean(draws.radar_mi)
    assert abs(want - mean) < 4 * se, (want, mean, se)
    assert want < evaluate(sc, traj, delta, eta_c, eta_s, check=False).radar_mi  # Jensen


def test_expected_mi_for_three_uavs_errs_on_the_safe_side():
    sc = get_scenario("paper-1", **SMALL, channel={"swerling": 1})
    traj = greedy_trajectory(sc)
    n, m, b = sc.num_slots, sc.num_bs, sc.num_beams
    delta, eta_s = np.full(n, 0.3), np.full((n, m, b), sc.p_sense_max_w)
    eta_c = np.full((n, m, sc.num_uavs), sc.p_comm_max_w / 3)
    want = expected.expected_radar_mi(sc, traj, delta, eta_s)
    draws = evaluate_draws(sc, traj, delta, eta_c, eta_s, 2000, seed=2)
    mean, se = _mc_mean(draws.radar_mi)
    assert want < mean + 4 * se and want > 0.97 * mean, (want, mean, se)


# --- the planning scope is the physics' own optional arguments -------------------------------
def test_planning_scope_equals_the_explicit_factors_and_is_undone():
    sc = get_scenario("paper-1", **SMALL, channel={"model": "3gpp-uma-av"})
    traj = greedy_trajectory(sc)
    geo = slot_geometry(traj, sc)
    f = expected.mean_factors(geo.dist, sc)
    assert f.shape == geo.dist.shape and not np.allclose(f, 1.0)
    nominal_g, nominal_c = channel_gains(traj, sc), sensing_coefficients(traj, sc)
    with expected.planning_channel(sc.channel):
        inside_g, inside_c = channel_gains(traj, sc), sensing_coefficients(traj, sc)
        terms, _ = radar_terms_and_grad(traj, sc)
    np.testing.assert_array_equal(inside_g, channel_gains(traj, sc, link_gain=f))
    np.testing.assert_array_equal(inside_c.signal, sensing_coefficients(traj, sc, leg_gain=f).signal)
    # the trajectory block's per-UAV radar terms carry the same factors: X_mmb = signal, X_mjb = cross
    x = terms.sum(axis=-1)
    eye = np.eye(sc.num_bs, dtype=bool)
    np.testing.assert_allclose(np.einsum("nmmb->nmb", x), inside_c.signal, rtol=1e-10)
    np.testing.assert_allclose(np.where(eye[None, :, :, None], 0.0, x), inside_c.cross, rtol=1e-10, atol=1e-300)
    with pytest.raises(RuntimeError), expected.planning_channel(sc.channel):
        raise RuntimeError
    np.testing.assert_array_equal(channel_gains(traj, sc), nominal_g)  # scope undone, even after an error
    np.testing.assert_array_equal(sensing_coefficients(traj, sc).signal, nominal_c.signal)


@pytest.mark.parametrize("channel", [{}, {"model": "rician", "k_factor_db": 3.0}, {"swerling": 1, "csi_error_m": 2.0}])
def test_models_whose_mean_is_the_papers_leave_the_physics_bitwise(channel):
    sc = get_scenario("paper-1", **SMALL, channel=channel)
    traj = greedy_trajectory(sc)
    assert expected.mean_factors(slot_geometry(traj, sc).dist, sc) is None
    with expected.planning_channel(sc.channel):
        g, c = channel_gains(traj, sc), sensing_coefficients(traj, sc)
    np.testing.assert_array_equal(g, channel_gains(traj, sc))
    np.testing.assert_array_equal(c.cross, sensing_coefficients(traj, sc).cross)


# --- the optimizer ----------------------------------------------------------------------------
def _arrays(plan):
    return plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power


def test_nominal_plan_model_is_the_plain_oracle_bitwise():
    sc = get_scenario("paper-1", **SMALL, channel={"model": "3gpp-uma-av", "swerling": 1})
    a, b = solve(sc, **FAST), solve(sc, plan_model="nominal", budget_margin=0.0, **FAST)
    for x, y in zip(_arrays(a.plan), _arrays(b.plan), strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.planning == b.planning == {} and "planning" not in a.plan.extra["optimizer"]


def test_average_3gpp_plan_meets_the_budget_on_the_mean_channel():
    sc = get_scenario("paper-1", **SMALL, channel={"model": "3gpp-uma-av"})
    res = solve(sc, plan_model="average", **FAST)
    plan = res.plan
    rec = plan.extra["optimizer"]["planning"]
    assert rec["plan_model"] == "average" and rec["target_met"] and len(rec["steps"]) == 1
    with expected.planning_channel(sc.channel):
        mean_ev = evaluate(sc, *_arrays(plan))
    assert mean_ev.feasible and mean_ev.radar_mi >= sc.mi_min_bits * (1 - REL_TOL)
    assert rec["steps"][0]["sum_rate"] == pytest.approx(mean_ev.sum_rate, rel=1e-12)
    # the file's metrics are the paper's model's, as `coisac evaluate` prints them
    assert plan.metrics["sum_rate"] == pytest.approx(evaluate(sc, *_arrays(plan)).sum_rate, rel=1e-12)
    assert plan.scenario == sc
    # on the mean channel it is at least as good as the nominal plan judged there (when that one is feasible)
    nominal = solve(sc, **FAST).plan
    with expected.planning_channel(sc.channel):
        nom_ev = evaluate(sc, *_arrays(nominal))
    if nom_ev.feasible:
        assert mean_ev.sum_rate >= nom_ev.sum_rate * (1 - 0.02)


def test_average_swerling_plan_meets_the_budget_in_expectation():
    sc = get_scenario("paper-1", **SMALL, channel={"swerling": 1})
    nominal = solve(sc, **FAST).plan
    res = solve(sc, plan_model="average", **FAST)
    rec = res.planning
    assert rec["expected_mi"] and rec["target_met"] and len(rec["steps"]) >= 2
    assert rec["steps"][-1]["mi_min_bits"] > sc.mi_min_bits  # the loop saw a raised budget
    e_mi = expected.expected_radar_mi(sc, *(_arrays(res.plan)[i] for i in (0, 1, 3)))
    assert e_mi >= sc.mi_min_bits * (1 - REL_TOL)
    draws = evaluate_draws(sc, *_arrays(res.plan), 600, seed=5)
    mean, se = _mc_mean(draws.radar_mi)
    assert mean > sc.mi_min_bits - 3 * se  # the draws' mean MI meets the budget (the formula is safe)
    base = evaluate_draws(sc, *_arrays(nominal), 600, seed=5)
    assert draws.budget_met_probability > base.budget_met_probability
    assert res.plan.metrics["sum_rate"] <= nominal.metrics["sum_rate"] * (1 + 1e-9)  # robustness costs rate


def test_margin_plan_keeps_the_true_budget_in_its_file():
    sc = get_scenario("paper-1", **SMALL, channel={"swerling": 2})
    res = solve(sc, budget_margin=0.1, **FAST)
    plan = res.plan
    assert plan.scenario.mi_min_bits == sc.mi_min_bits
    assert plan.metrics["radar_mi"] >= 1.1 * sc.mi_min_bits * (1 - REL_TOL)
    rec = plan.extra["optimizer"]["planning"]
    assert rec["mi_target_bits"] == pytest.approx(5.5) and rec["plan_model"] == "nominal" and rec["target_met"]


@pytest.mark.parametrize("bad", [-0.1, float("nan"), True, "0.1", 11.0])
def test_bad_margin_is_refused(bad):
    with pytest.raises(InputError, match="budget_margin"):
        solve(get_scenario("paper-1", **SMALL), budget_margin=bad, **FAST)


def test_bad_plan_model_is_refused():
    with pytest.raises(InputError, match="plan_model: expected one of nominal, average, got 'mean'"):
        solve(get_scenario("paper-1", **SMALL), plan_model="mean", **FAST)


@pytest.mark.parametrize(
    ("argv", "message"),
    [(["--mi-margin", "-1"], "--mi-margin: expected a fraction in [0, 10], got -1.0"),
     (["--mi-margin", "nan"], "--mi-margin: expected a fraction"),
     (["--plan-model", "mean"], "invalid choice: 'mean'")],
)  # fmt: skip
def test_cli_bad_options_exit_2(argv, message, capsys):
    assert cli_main(["optimize", "--scenario", "paper-1", "--quiet", "--no-bound", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_carrier_is_the_arrays():
    # the expected factors use the array's carrier, c / lambda (3 GHz for the paper's 0.1 m)
    sc = get_scenario("paper-1", **SMALL, channel={"model": "3gpp-uma-av", "shadowing": False})
    assert carrier_ghz(sc) == pytest.approx(2.99792458)
    dist = slot_geometry(greedy_trajectory(sc), sc).dist
    np.testing.assert_array_equal(
        expected.mean_factors(dist, sc), expected.mean_link_factor_3gpp(dist, sc.altitudes, carrier_ghz(sc), False)
    )
    assert ChannelConfig(model="3gpp-uma-av").random


def test_robustness_bench_labels_the_plan_and_its_own_channel(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("robustness", Path(__file__).parents[2] / "bench" / "robustness.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    sc = get_scenario("paper-1", **SMALL, channel={"swerling": 2})
    plan = solve(sc, budget_margin=0.1, **FAST).plan
    path = tmp_path / "p.json"
    path.write_text(__import__("json").dumps(plan.to_dict()))
    assert bench.main([str(path), "--draws", "40", "--own"]) == 0
    rows = [r for r in capsys.readouterr().out.splitlines() if r.startswith("| proposed")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells[1] == "nominal + 10 %" and cells[2] == "swerling=2"
    draws = evaluate_draws(sc, *_arrays(plan), 40, seed=0)
    assert cells[-2] == f"{draws.budget_met_probability:.3f}"


def test_chance_target_meets_the_budget_in_the_wanted_share_of_fresh_draws():
    sc = get_scenario("paper-1", **SMALL, channel={"swerling": 1})
    res = solve(sc, mi_confidence=0.9, **FAST)
    rec = res.planning
    assert rec["target_met"] and rec["steps"][-1]["budget_met_probability"] >= 0.9
    assert rec["chance_seed"] != 0  # judged on other draws than the evaluation's default seed
    fresh = evaluate_draws(sc, *_arrays(res.plan), 400, seed=0)
    assert fresh.budget_met_probability >= 0.8  # out of sample: near the 0.9 it was calibrated for
    nominal = evaluate_draws(sc, *_arrays(solve(sc, **FAST).plan), 400, seed=0)
    assert nominal.budget_met_probability < 0.2 < fresh.budget_met_probability


@pytest.mark.parametrize("bad", [0.0, 1.0, float("nan"), True, "0.9"])
def test_bad_confidence_is_refused(bad):
    with pytest.raises(InputError, match="mi_confidence: expected a probability in"):
        solve(get_scenario("paper-1", **SMALL), mi_confidence=bad, **FAST)


def test_a_raised_budget_out_of_reach_keeps_the_previous_plan(monkeypatch):
    import optimizer as opt

    real, calls = opt._solve_once, []

    def second_out_of_reach(sc, *args):
        calls.append(sc.mi_min_bits)
        return real(sc.with_overrides(mi_min_bits=1e4) if len(calls) > 1 else sc, *args)

    monkeypatch.setattr(opt, "_solve_once", second_out_of_reach)
    sc = get_scenario("paper-1", **SMALL, channel={"swerling": 1})
    res = solve(sc, mi_confidence=0.9, **FAST)
    rec = res.planning
    assert len(calls) == 2 and calls[1] > calls[0] == sc.mi_min_bits
    assert res.plan is not None and not rec["target_met"] and rec["plan_step"] == 0
    assert rec["steps"][1]["sum_rate"] is None
    assert res.plan.metrics["radar_mi"] == pytest.approx(rec["steps"][0]["radar_mi"], rel=1e-12)


def test_average_3gpp_plan_below_the_models_heights_is_refused():
    sc = get_scenario("paper-1", **SMALL, altitude_m=20.0, channel={"model": "3gpp-uma-av"})
    with pytest.raises(InputError, match=r"altitude_m = 20"):
        solve(sc, plan_model="average", search="fast", max_iter=1)
    solve(sc, **FAST)  # the nominal plan of the same scenario is fine: the paper's model has no height range
