"""Channel and sensing models: the 3GPP formulas against hand-computed values, Rician draws
against their distribution, zero CSI error and no fluctuation against the paper's model, and
the stochastic evaluation's seeding and intervals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coisac_env.errors import InputError
from coisac_env.physics import channel_gains, evaluate, sensing_coefficients
from coisac_env.physics.channels import ChannelDraw, carrier_ghz, draw_channel, fading, tgpp_uma_av
from coisac_env.physics.stochastic import evaluate_draws, mean_interval
from coisac_env.scenario import ChannelConfig, get_scenario
from coisac_env.trajectories import greedy_trajectory

SMALL = {"num_slots": 8, "codebook": {"q": 3, "l": 4}, "mi_min_bits": 5.0}


# --- 3GPP TR 36.777 Annex B, UMa-AV: values worked out by hand from Tables B-1 to B-3 ---------
def test_los_probability_by_hand():
    # h = 80 m: p1 = 4300 log10 80 - 3800 = 4383.2869, d1 = 460 log10 80 - 700 = 175.4214 m
    assert tgpp_uma_av.los_probability(100.0, 80.0) == 1.0  # d_2D <= d1
    assert tgpp_uma_av.los_probability(175.0, 80.0) == 1.0
    assert tgpp_uma_av.los_probability(300.0, 80.0) == pytest.approx(0.9725295116, rel=1e-9)
    assert tgpp_uma_av.los_probability(1000.0, 80.0) == pytest.approx(0.8317969892, rel=1e-9)
    # h = 50 m: p1 = 3505.5710, d1 = 81.5262 m
    assert tgpp_uma_av.los_probability(400.0, 50.0) == pytest.approx(0.9141435113, rel=1e-9)
    # above 100 m: always LoS
    assert tgpp_uma_av.los_probability(5000.0, 150.0) == 1.0
    # d1 floors at 18 m (460 log10 h - 700 < 18 for h below about 36.5 m)
    h = 30.0
    p1 = 4300 * math.log10(h) - 3800
    assert tgpp_uma_av.los_probability(200.0, h) == pytest.approx(18 / 200 + math.exp(-200 / p1) * (1 - 18 / 200))


def test_path_loss_by_hand():
    assert tgpp_uma_av.path_loss_los_db(100.0, 2.0) == pytest.approx(78.0205999133, abs=1e-9)
    assert tgpp_uma_av.path_loss_nlos_db(100.0, 100.0, 2.0) == pytest.approx(84.9623720993, abs=1e-9)
    assert tgpp_uma_av.free_space_loss_db(100.0, 2.0) == pytest.approx(78.4683831352, abs=1e-9)
    assert tgpp_uma_av.shadowing_std_db(80.0, True) == pytest.approx(2.7365947793, abs=1e-9)
    assert tgpp_uma_av.shadowing_std_db(80.0, False) == 6.0


def test_heights_outside_the_model_are_refused():
    sc = get_scenario("paper-1", **SMALL, altitude_m=20.0, channel={"model": "3gpp-uma-av"})
    with pytest.raises(InputError, match=r"altitude_m = 20"):
        draw_channel(greedy_trajectory(sc), sc, np.random.default_rng(0))


def test_3gpp_draw_is_the_excess_loss_over_free_space():
    # above 100 m every link is LoS; without shadowing the factor is 10^(-(PL_LoS - FSPL)/10)
    sc = get_scenario("paper-1", **SMALL, altitude_m=150.0, channel={"model": "3gpp-uma-av", "shadowing": False})
    traj = greedy_trajectory(sc)
    draw = draw_channel(traj, sc, np.random.default_rng(1))
    dist = np.sqrt(((traj[:, None] - sc.bs_xy[None, :, None]) ** 2).sum(-1) + 150.0**2)
    fc = 299_792_458.0 / sc.array.wavelength_m / 1e9
    want = 10 ** (
        -(28.0 + 22 * np.log10(dist) + 20 * np.log10(fc) - 20 * np.log10(4 * np.pi * dist * fc * 1e9 / 299_792_458.0))
        / 10
    )
    np.testing.assert_allclose(draw.link_gain, want, rtol=1e-12)
    np.testing.assert_array_equal(draw.leg_gain, draw.link_gain)
    assert carrier_ghz(sc) == pytest.approx(2.99792458)
    # with shadowing: the dB deviations have the table's spread (LoS, 150 m)
    shadowed = sc.with_overrides(**{"channel.shadowing": True})
    draws = [draw_channel(traj, shadowed, np.random.default_rng(s)).link_gain for s in range(60)]
    many = np.concatenate([10 * np.log10(g / want).ravel() for g in draws])
    assert abs(many.mean()) < 0.1 and many.std() == pytest.approx(4.64 * math.exp(-0.0066 * 150), rel=0.05)


# --- Rician fading ------------------------------------------------------------------------------
def test_rician_draws_have_mean_one_and_the_k_factor():
    k = 10.0  # 10 dB
    p = fading.rician_power(np.full(200_000, k), np.random.default_rng(3))
    assert p.mean() == pytest.approx(1.0, abs=4 * p.std() / math.sqrt(p.size))
    # moments of a unit-mean Rician power: (E P)^2 - Var P = (K / (K + 1))^2
    los = math.sqrt(p.mean() ** 2 - p.var())
    assert los / (p.mean() - los) == pytest.approx(k, rel=0.05)
    # K = 0 is Rayleigh: an exponential power
    r = fading.rician_power(np.zeros(200_000), np.random.default_rng(4))
    assert r.var() == pytest.approx(1.0, rel=0.03)


def test_elevation_dependent_k_factor():
    k = fading.k_factor_linear(np.array([0.0, np.pi / 4, np.pi / 2]), 0.0, 20.0)
    np.testing.assert_allclose(10 * np.log10(k), [0.0, 10.0, 20.0], atol=1e-12)
    np.testing.assert_allclose(fading.k_factor_linear(np.array([0.3, 1.2]), 6.0, None), 10**0.6)


# --- imperfect CSI and target fluctuation against the paper's model ------------------------------
def test_zero_csi_error_equals_perfect_csi():
    sc = get_scenario("paper-1", **SMALL)
    traj = greedy_trajectory(sc)
    exact = channel_gains(traj, sc)
    aimed = np.broadcast_to(traj[:, None], (sc.num_slots, sc.num_bs, sc.num_uavs, 2))
    np.testing.assert_allclose(channel_gains(traj, sc, beam_traj=aimed), exact, rtol=1e-12, atol=1e-12 * exact.max())
    # a beam aimed elsewhere never gains on the desired link (MRT at the true position is the maximum)
    off = aimed + np.random.default_rng(0).normal(0, 5.0, aimed.shape)
    mis = channel_gains(traj, sc, beam_traj=off)
    k = np.arange(sc.num_uavs)
    assert np.all(mis[..., k, k] <= exact[..., k, k] * (1 + 1e-12))


def test_target_fluctuation_folds_into_the_coefficients():
    sc = get_scenario("paper-1", **SMALL)
    traj = greedy_trajectory(sc)
    base = sensing_coefficients(traj, sc)
    ones = sensing_coefficients(traj, sc, target_gain=np.ones((sc.num_slots, sc.num_uavs)))
    np.testing.assert_array_equal(ones.signal, base.signal)  # bitwise: sqrt(1) = 1
    rho = np.random.default_rng(2).exponential(size=(sc.num_slots, sc.num_uavs))
    sw1 = sensing_coefficients(traj, sc, target_gain=rho)
    sw2 = sensing_coefficients(traj, sc, target_gain=np.repeat(rho[..., None], sc.num_beams, axis=-1))
    np.testing.assert_allclose(sw2.signal, sw1.signal, rtol=1e-12)
    np.testing.assert_allclose(sw2.cross, sw1.cross, rtol=1e-12, atol=1e-14 * sw1.cross.max())
    # brute force over the paper's sum: a_mb = g sum_k rho_k beta-legs S_mkb^2
    from coisac_env.physics.geometry import slot_geometry
    from coisac_env.physics.sensing import beam_gains

    geo = slot_geometry(traj, sc)
    s = beam_gains(geo.phi, geo.omega, sc)
    want = np.zeros_like(base.signal)
    for n in range(sc.num_slots):
        for m in range(sc.num_bs):
            for k in range(sc.num_uavs):
                want[n, m] += sc.radar_ref_gain * rho[n, k] * s[n, m, k] ** 2 / geo.dist[n, m, k] ** 4
    np.testing.assert_allclose(sw1.signal, want, rtol=1e-10)


# --- stochastic evaluation -------------------------------------------------------------------
def _plan(sc):
    from coisac_env.plan import straight_plan

    return straight_plan(sc)


def test_paper_model_draws_equal_the_deterministic_evaluation():
    sc = get_scenario("paper-1", **SMALL)
    p = _plan(sc)
    ev = evaluate(sc, p.trajectory, p.delta, p.comm_power, p.sensing_power)
    res = evaluate_draws(sc, p.trajectory, p.delta, p.comm_power, p.sensing_power, draws=5, seed=7)
    np.testing.assert_array_equal(res.sum_rate, np.full(5, ev.sum_rate))
    np.testing.assert_array_equal(res.radar_mi, np.full(5, ev.radar_mi))
    assert not sc.channel.random and ChannelConfig(swerling=1).random
    assert draw_channel(p.trajectory, sc, np.random.default_rng(0)) == ChannelDraw()


@pytest.mark.parametrize("channel", [{"model": "rician", "k_factor_db": 3.0}, {"model": "3gpp-uma-av"},
                                     {"csi_error_m": 4.0}, {"swerling": 2}])  # fmt: skip
def test_same_seed_same_numbers_more_draws_narrower(channel):
    sc = get_scenario("paper-1", **SMALL, channel=channel)
    p = _plan(sc)
    args = (sc, p.trajectory, p.delta, p.comm_power, p.sensing_power)
    a = evaluate_draws(*args, draws=40, seed=11)
    b = evaluate_draws(*args, draws=40, seed=11)
    np.testing.assert_array_equal(a.sum_rate, b.sum_rate)
    np.testing.assert_array_equal(a.radar_mi, b.radar_mi)
    more = evaluate_draws(*args, draws=400, seed=11)
    np.testing.assert_array_equal(more.sum_rate[:40], a.sum_rate)  # the same sequence, extended
    varied = "sum_rate" if "swerling" not in channel else "radar_mi"
    assert mean_interval(getattr(more, varied))[1] < mean_interval(getattr(a, varied))[1]
    assert evaluate_draws(*args, draws=40, seed=12).to_dict() != a.to_dict()
    d = more.to_dict()
    assert d["draws"] == 400 and 0.0 <= d["budget_met_probability"] <= 1.0


def test_fluctuating_target_lowers_the_mean_mi():
    """Jensen: the MI is concave in the echo power, so a mean-one fluctuation costs MI on average."""
    sc = get_scenario("paper-1", **SMALL)
    p = _plan(sc)
    nominal = evaluate(sc, p.trajectory, p.delta, p.comm_power, p.sensing_power).radar_mi
    for sw in (1, 2):
        r = evaluate_draws(sc.with_overrides(channel={"swerling": sw}), p.trajectory, p.delta, p.comm_power,
                           p.sensing_power, draws=200, seed=0)  # fmt: skip
        mean, ci = mean_interval(r.radar_mi)
        assert mean + ci < nominal


def test_channel_config_validation():
    with pytest.raises(InputError, match="channel.model"):
        ChannelConfig(model="nosuch")
    with pytest.raises(InputError, match="channel.swerling"):
        ChannelConfig(swerling=3)
    with pytest.raises(InputError, match="channel.csi_error_m"):
        ChannelConfig(csi_error_m=-1.0)
    with pytest.raises(InputError, match="channel.shadowing"):
        ChannelConfig(shadowing="yes")
    sc = get_scenario("paper-1")
    assert "channel" not in sc.to_dict()  # the paper's files are MODEL.md's exactly
    r = sc.with_overrides(**{"channel.model": "rician", "channel.k_factor_db": 6.0})
    assert r.to_dict()["channel"]["model"] == "rician" and type(sc).from_dict(r.to_dict()) == r


def test_cli_evaluate_draws(tmp_path, capsys):
    import json

    from coisac_env.cli import main
    from coisac_env.plan import write_plan

    sc = get_scenario("paper-1", **SMALL)
    path = tmp_path / "p.json"
    write_plan(path, _plan(sc))
    args = ["evaluate", str(path), "--json", "--channel", "model=rician", "--draws", "20", "--seed", "3"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["stochastic"]["draws"] == 20 and out["stochastic"]["channel"]["model"] == "rician"
    assert out["sum_rate"] > out["stochastic"]["sum_rate_mean"] - 10 * out["stochastic"]["sum_rate_std"]
    rician = tmp_path / "rician.json"
    write_plan(rician, _plan(sc.with_overrides(**{"channel.model": "rician"})))
    assert main(["evaluate", str(rician), "--json"]) == 0  # a random channel in the file: draws by default
    assert json.loads(capsys.readouterr().out)["stochastic"]["draws"] == 200
    assert main(["evaluate", str(path), "--draws", "0"]) == 2
    assert main(["evaluate", str(path), "--channel", "model=nosuch"]) == 2
    assert "channel.model" in capsys.readouterr().err


# --- the two-step draw the environments use (draw_variates, then apply_variates) -------------

SPLIT_CHANNELS = [
    {"model": "rician", "k_factor_db": 4.0, "k_factor_90_db": 12.0},
    {"model": "3gpp-uma-av"},
    {"model": "3gpp-uma-av", "shadowing": False, "csi_error_m": 2.0},
    {"model": "rician", "swerling": 1},
    {"swerling": 2, "csi_error_m": 1.0},
]


def _one_step_draw(traj, sc, rng):
    """draw_channel as it was written before the split (commit ad8e4ae), the reference."""
    from coisac_env.physics.geometry import slot_geometry

    cfg = sc.channel
    geo = slot_geometry(traj, sc)
    alt = sc.altitudes
    link = leg = None
    if cfg.model == "rician":
        elevation = np.arcsin(np.clip(alt / geo.dist, 0.0, 1.0))
        k = fading.k_factor_linear(elevation, cfg.k_factor_db, cfg.k_factor_90_db)
        los, scatter = np.sqrt(k / (k + 1.0)), np.sqrt(0.5 / (k + 1.0))
        re = los + scatter * rng.standard_normal(k.shape)
        im = scatter * rng.standard_normal(k.shape)
        link = re * re + im * im
    elif cfg.model == "3gpp-uma-av":
        d = geo.dist
        h = np.broadcast_to(alt, d.shape)
        d_2d = np.sqrt(np.maximum(d * d - h * h, 0.0))
        los = rng.random(d.shape) < tgpp_uma_av.los_probability(d_2d, h)
        fc = carrier_ghz(sc)
        pl = np.where(los, tgpp_uma_av.path_loss_los_db(d, fc), tgpp_uma_av.path_loss_nlos_db(d, h, fc))
        if cfg.shadowing:
            pl = pl + tgpp_uma_av.shadowing_std_db(h, los) * rng.standard_normal(d.shape)
        link = leg = 10.0 ** (-(pl - tgpp_uma_av.free_space_loss_db(d, fc)) / 10.0)
    beams = None
    if cfg.csi_error_m > 0:
        shape = (*traj.shape[:-2], sc.num_bs, *traj.shape[-2:])
        beams = traj[..., None, :, :] + cfg.csi_error_m * rng.standard_normal(shape)
    rcs = None
    if cfg.swerling == 1:
        rcs = rng.exponential(1.0, size=(*traj.shape[:-2], sc.num_uavs))
    elif cfg.swerling == 2:
        rcs = rng.exponential(1.0, size=(*traj.shape[:-2], sc.num_uavs, sc.num_beams))
    return ChannelDraw(link, leg, rcs, beams)


@pytest.mark.parametrize("channel", SPLIT_CHANNELS)
def test_two_step_draw_equals_the_one_step_draw(channel):
    sc = get_scenario("paper-1", **SMALL).with_overrides(channel=channel)
    traj = greedy_trajectory(sc)
    got = draw_channel(traj, sc, np.random.default_rng(17))
    want = _one_step_draw(traj, sc, np.random.default_rng(17))
    for a, b in zip(got, want, strict=True):
        assert (a is None) == (b is None)
        if b is not None:
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("channel", SPLIT_CHANNELS)
def test_slot_n_of_a_draw_depends_only_on_slot_n(channel):
    """What the envs rely on: the variates of slot n applied at slot n's positions alone give
    slot n of the whole trajectory's draw."""
    from coisac_env.physics.channels import apply_variates, draw_variates

    sc = get_scenario("paper-1", **SMALL).with_overrides(channel=channel)
    traj = greedy_trajectory(sc)
    v = draw_variates((sc.num_slots,), sc, np.random.default_rng(3))
    whole = apply_variates(v, traj, sc)
    for n in (0, 3, sc.num_slots - 1):
        part = apply_variates(type(v)(*(None if a is None else a[n : n + 1] for a in v)), traj[n : n + 1], sc)
        for a, b in zip(part, whole, strict=True):
            if b is not None:
                np.testing.assert_allclose(a[0], b[n], rtol=1e-15, atol=0)


def test_estimated_gains_at_the_true_positions_are_the_perfect_gains():
    """csi.estimated_gains (what a BS allocates on) with estimates at the true positions equals
    channel_gains bit for bit, with per-environment BS layouts too; and the mispointed gains of
    channel_gains(beam_traj=, bs_xy=) with a layout per row equal those of a scenario with that layout."""
    from coisac_env.physics.channels.csi import estimated_gains
    from coisac_env.physics.geometry import slot_geometry

    sc = get_scenario("paper-1", **SMALL)
    rng = np.random.default_rng(8)
    pos = greedy_trajectory(sc)[2:5]  # (E = 3, K, 2)
    bs = sc.bs_xy + rng.uniform(-40, 40, (3, sc.num_bs, 2))
    link = rng.uniform(0.5, 2.0, (3, sc.num_bs, sc.num_uavs))
    true = channel_gains(pos, sc, slot_geometry(pos, sc, bs), link_gain=link)
    est = np.broadcast_to(pos[:, None], (3, sc.num_bs, sc.num_uavs, 2))
    np.testing.assert_array_equal(estimated_gains(est, sc, bs, link), true)
    beams = est + rng.normal(0, 3.0, est.shape)
    batched = channel_gains(pos, sc, slot_geometry(pos, sc, bs), beam_traj=beams, bs_xy=bs)
    for e in range(3):
        sce = sc.with_overrides(bs_positions_m=bs[e].tolist())
        one = channel_gains(pos[e : e + 1], sce, beam_traj=beams[e : e + 1])
        np.testing.assert_allclose(batched[e], one[0], rtol=1e-13)
        assert not np.allclose(batched[e], true[e] / link[e][..., None])  # mispointed: not the perfect gains
