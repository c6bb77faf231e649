"""The one-step rate ascent (coisac_env/ascent.py; the heuristic agents/ascent.py) and the set policy's residual."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from agents.ascent import PLAIN_RULE, AscentPolicy, AscentRule, ascent_next, ascent_trajectory, ascent_velocities
from agents.heuristics import GreedyPolicy
from agents.set_policy import (
    PRIOR_RULE,
    ScenarioSampler,
    SetLayout,
    SetNet,
    SetPolicy,
    SetVecEnv,
    check_set_env_options,
    prior_actions,
    set_demonstrations,
)
from coisac_env.errors import InputError
from coisac_env.plan import Plan
from coisac_env.scenario import get_scenario
from coisac_env.sim import Simulator

BASE = get_scenario("paper-1")
SAMPLER = ScenarioSampler(BASE)


@pytest.mark.parametrize(("seed", "refine"), [(0, False), (3, False), (5, False), (8, True), (11, True)])
def test_trajectory_keeps_start_end_speed_and_separation(seed, refine):
    sc = SAMPLER.draw_seeded(seed)
    traj = ascent_trajectory(sc, AscentRule(refine=refine))
    np.testing.assert_array_equal(traj[0], sc.start_xy)
    np.testing.assert_array_equal(traj[-1], sc.end_xy)
    steps = np.linalg.norm(np.diff(traj, axis=0), axis=-1)
    assert steps.max() <= sc.max_step_m * (1 + 1e-9)
    gaps = [math.dist(traj[n, i], traj[n, j]) for n in range(sc.num_slots)
            for i in range(sc.num_uavs) for j in range(i)]  # fmt: skip
    assert min(gaps) >= sc.d_min_m * (1 - 1e-9)  # equal altitudes: horizontal distance is the 3-D one


def _single_uav(bs):
    return BASE.with_overrides(start_m=[[0.0, 0.0]], end_m=[[500.0, 0.0]], altitude_m=[80.0], bs_positions_m=bs)


def test_one_uav_move_is_the_brute_force_argmax_of_the_closed_form_score():
    # K = 1: no interference, each BS gives the UAV its whole budget, so
    # log2(1 + gamma) = log2(1 + P Np beta0 sum_m 1 / (H^2 + ||q - v_m||^2) / sigma^2)
    sc = _single_uav([[150.0, 60.0], [320.0, -90.0]])
    # weak pull: the rate's toward the other BS wins (the plain candidates: no refine, no screen)
    rule = replace(PLAIN_RULE, attraction=0.1, slack=1.0)
    pos = np.array([[250.0, -60.0]])
    got = ascent_next(sc, pos, 3, rule)
    step = sc.max_step_m * (1 - 1e-6)
    target = np.array(sc.bs_xy[0])  # the UAV's BS: the shorter detour start -> BS -> end
    ang = np.linspace(0.0, 2 * np.pi, rule.directions, endpoint=False)
    best, best_score = None, -np.inf
    np_ = sc.array.num_elements
    toward = [pos[0] + step * (p - pos[0]) / math.dist(p, pos[0]) for p in (target, np.array(sc.end_xy[0]))]
    moves = [pos[0] + s * step * np.array([math.cos(a), math.sin(a)]) for s in rule.scales for a in ang]
    for c in [*moves, pos[0], *toward]:  # headings x lengths, hovering, greedy's step, the step to the end
        snr = sum(sc.p_comm_max_w * np_ * sc.beta0 / (80.0**2 + math.dist(c, v) ** 2) for v in sc.bs_xy)
        score = math.log2(1 + snr / sc.noise_uav_w) - rule.attraction * max(0.0, math.dist(c, target) / step - 1.0)
        if score > best_score:
            best, best_score = c, score
    np.testing.assert_allclose(got[0], best, atol=1e-9)
    assert math.dist(best, sc.bs_xy[1]) < math.dist(pos[0], sc.bs_xy[1]) - 10.0  # toward the other BS


def _reference_next(sc, pos, slot, rule):
    """The rule written out plainly: every candidate scored by the physics' channel_gains and the
    allocator's ascent, one at a time (the compiled sweeps must choose the same positions)."""
    from coisac_env.allocation import ascend_comm_power, optimize_comm_power
    from coisac_env.ascent import _targets
    from coisac_env.physics.comm import channel_gains

    k, step = sc.num_uavs, sc.max_step_m * (1 - 1e-6)
    left = sc.num_slots - 2 - slot
    reach2, end, tgt = (left * step * (1 + 1e-12)) ** 2, np.asarray(sc.end_xy), _targets(sc, rule.spare)

    def toward(p, q):
        d = math.dist(p, q)
        return np.array(q, dtype=float) if d <= step else p + (q - p) * (step / d)

    def backup(p, e, moves):
        d = math.dist(p, e)
        return [p + (e - p) * (min(t * step, d) / max(d, 1e-300)) for t in range(moves + 1)]

    straight = [toward(pos[i], end[i]) for i in range(k)]
    nxt = np.array([toward(pos[i], tgt[i]) for i in range(k)])
    for i in range(k):
        if np.sum((nxt[i] - end[i]) ** 2) > reach2:
            nxt[i] = straight[i]
    ahead = min(left, rule.lookahead)
    eta0 = optimize_comm_power(channel_gains(nxt[None, None], sc)[:, 0], sc.p_comm_max_w, sc.noise_uav_w)[0][0]
    ang = np.linspace(0.0, 2 * np.pi, rule.directions, endpoint=False)
    offsets = [s * step * np.array([math.cos(a), math.sin(a)]) for s in rule.scales for a in ang] + [np.zeros(2)]
    d2 = sc.d_min_m**2 * (1 + 1e-6)

    def admissible(i, cands, keep_last):  # (closest squared distance, position) of those in reach
        found = []
        for j, c in enumerate(cands):
            if np.sum((c - end[i]) ** 2) > reach2 and not (keep_last and j == len(cands) - 1):
                continue
            mine = backup(c, end[i], ahead)
            closest = np.inf
            for o in range(k):
                if o != i:
                    theirs = backup(nxt[o], end[o], ahead)
                    near = min(np.sum((a - b) ** 2) for a, b in zip(mine, theirs, strict=True))
                    closest = min(closest, near + (sc.altitudes[i] - sc.altitudes[o]) ** 2)
            found.append((closest, c))
        return found

    def best_of(i, cands):  # screened at eta0 (the first of equal scores), then ascended
        def scores(cs, iterations):
            out = []
            for c in cs:
                state = nxt.copy()
                state[i] = c
                gains = channel_gains(state[None, None], sc)[:, 0]
                rate = ascend_comm_power(gains, sc.p_comm_max_w, sc.noise_uav_w, eta0[None], iterations)[1][0]
                out.append(rate - rule.attraction * max(0.0, math.dist(c, tgt[i]) / step - rule.slack))
            return out

        if 0 < rule.screen < len(cands):
            first = scores(cands, 0)
            keep = sorted(sorted(range(len(cands)), key=lambda j: -first[j])[: rule.screen])
            cands = [cands[j] for j in keep]
        got = scores(cands, rule.iterations)
        j = int(np.argmax(got))
        return cands[j], got[j]

    seen = [None] * k
    for _ in range(rule.passes):
        for i in range(k):
            others = np.delete(nxt, i, axis=0)
            if seen[i] is not None and np.array_equal(seen[i], others):
                continue
            seen[i] = others
            found = admissible(i, [pos[i] + o for o in offsets] + [nxt[i], straight[i]], True)
            ok = []  # one of each position (the first guess and the straight step often repeat one)
            for d, c in found:
                if d >= d2 and not any(np.array_equal(c, o) for o in ok):
                    ok.append(c)
            if not ok:
                nxt[i] = max(found, key=lambda f: f[0])[1]
                continue
            best, value = best_of(i, ok)
            length = math.dist(best, pos[i])
            if rule.refine and length > 0:  # the headings halfway to the neighbours, at its length and half
                heading = math.atan2(best[1] - pos[i][1], best[0] - pos[i][0])
                units = [np.array([math.cos(heading + h * math.pi / rule.directions),
                                   math.sin(heading + h * math.pi / rule.directions)]) for h in (-1, 1)]  # fmt: skip
                more = [c for d, c in admissible(i, [pos[i] + u * f * length for f in (1, 0.5) for u in units], False)
                        if d >= d2]  # fmt: skip
                if more:
                    other, other_value = best_of(i, more)
                    best = other if other_value > value else best
            nxt[i] = best
    return nxt


@pytest.mark.parametrize(
    ("seed", "rule"),
    [
        (1, PLAIN_RULE),
        (6, AscentRule()),
        (10, replace(PLAIN_RULE, passes=3, attraction=1.0)),
        (3, AscentRule(screen=6)),
        (12, AscentRule(slack=0.0, spare="end")),
        (7, AscentRule()),
    ],
)
def test_compiled_sweeps_fly_what_the_plain_rule_flies(seed, rule):
    sc = SAMPLER.draw_seeded(seed)
    want = np.empty((sc.num_slots, sc.num_uavs, 2))
    want[0] = sc.start_xy
    for n in range(sc.num_slots - 2):
        want[n + 1] = _reference_next(sc, want[n], n, rule)
    want[-1] = sc.end_xy
    np.testing.assert_allclose(ascent_trajectory(sc, rule), want, rtol=0, atol=1e-9)


def test_spare_uavs_aim_at_the_bs_of_least_detour_or_at_their_end():
    from coisac_env.ascent import _targets

    sc = SAMPLER.draw_seeded(2)  # K = 4, M = 2: two UAVs without a BS of their own
    own = {}
    for i in range(sc.num_uavs):  # the assigned ones aim at their BS under either setting
        hits = [m for m in range(sc.num_bs) if np.array_equal(_targets(sc, "end")[i], sc.bs_xy[m])]
        if hits:
            own[i] = hits[0]
    assert len(own) == sc.num_bs and len(set(own.values())) == sc.num_bs
    for i in range(sc.num_uavs):
        if i in own:
            np.testing.assert_array_equal(_targets(sc, "nearest")[i], sc.bs_xy[own[i]])
            continue
        np.testing.assert_array_equal(_targets(sc, "end")[i], sc.end_xy[i])
        paths = [math.dist(sc.start_xy[i], b) + math.dist(b, sc.end_xy[i]) for b in sc.bs_xy]
        np.testing.assert_array_equal(_targets(sc, "nearest")[i], sc.bs_xy[int(np.argmin(paths))])
    with pytest.raises(ValueError, match="spare: expected one of end, nearest, got 'far'"):
        AscentRule(spare="far")
    for bad, field in [({"slack": -1.0}, "slack"), ({"passes": 0}, "passes"), ({"scales": [1.0]}, "scales"),
                       ({"refine": 1}, "refine"), ({"attraction": True}, "attraction")]:  # fmt: skip
        with pytest.raises(ValueError, match=f"^{field}: "):
            AscentRule(**bad)


def test_last_two_slots_go_to_the_end_and_stay():
    sc = SAMPLER.draw_seeded(2)
    pos = np.array(sc.end_xy) + 10.0
    np.testing.assert_array_equal(ascent_next(sc, pos, sc.num_slots - 2), sc.end_xy)
    np.testing.assert_array_equal(ascent_next(sc, pos, sc.num_slots - 1), pos)


def test_ascent_beats_greedy_on_paper_1_and_is_feasible():
    sc = BASE.with_overrides(mi_min_bits=60.0)
    ascent, greedy = AscentPolicy().plan(sc).evaluate(), GreedyPolicy().plan(sc).evaluate()
    assert not ascent.violations
    assert ascent.sum_rate > 1.05 * greedy.sum_rate


def test_velocities_of_a_simulator_are_the_rule_for_every_env():
    sc = SAMPLER.draw_seeded(4)
    sim = Simulator(sc, n_envs=2)
    sim.step(np.zeros((2, sc.num_uavs, 2)) + np.array([5.0, 0.0]), np.zeros(2))
    vel = ascent_velocities(sim)
    for e in range(2):
        want = (ascent_next(sc, sim.pos[e], int(sim.slot[e])) - sim.pos[e]) / sc.slot_s
        np.testing.assert_allclose(vel[e], want, rtol=0, atol=1e-12)


def _zero_residual_net():
    net = SetNet()
    with torch.no_grad():
        net.head_v.weight.zero_()
        net.head_v.bias.zero_()
    return net.eval()


def test_zero_residual_set_policy_flies_the_ascent_rule():
    sc = SAMPLER.draw_seeded(6)
    policy = SetPolicy(_zero_residual_net(), env_kwargs={"mi_shield": False, "prior": "ascent"})
    plan, _ = policy.run_episode(sc)
    np.testing.assert_allclose(plan.trajectory, ascent_trajectory(sc, PRIOR_RULE), rtol=0, atol=1e-9)


def test_a_recorded_prior_rule_is_the_one_flown_and_is_checked():
    from agents.set_policy import check_prior_rule, rule_options

    sc = SAMPLER.draw_seeded(7)  # K = 4, M = 3: spare and slack both matter
    assert not np.allclose(ascent_trajectory(sc, PLAIN_RULE), ascent_trajectory(sc, PRIOR_RULE))
    opts = check_set_env_options({"prior": "ascent", "prior_rule": {"slack": 0, "spare": "end", "screen": 0,
                                                                     "refine": False}})  # fmt: skip
    assert check_prior_rule(opts["prior_rule"]) == PLAIN_RULE and opts["prior_rule"] == rule_options(PLAIN_RULE)
    assert check_set_env_options({"prior": "ascent"})["prior_rule"] == rule_options(PRIOR_RULE)  # recorded in full
    policy = SetPolicy(_zero_residual_net(), env_kwargs={"mi_shield": False, **opts})
    plan, _ = policy.run_episode(sc)
    np.testing.assert_allclose(plan.trajectory, ascent_trajectory(sc, PLAIN_RULE), rtol=0, atol=1e-9)
    env = SetVecEnv(1, sc, None, SetLayout(4, 4), mi_shield=False, prior="ascent", prior_rule=opts["prior_rule"])
    env.reset()
    env.step(np.zeros((1, 9)))
    np.testing.assert_allclose(env.sims[0].pos[0], ascent_next(sc, sc.start_xy, 0, PLAIN_RULE), rtol=0, atol=1e-9)
    for bad, field in [({"slack": -1}, "slack"), ({"spare": "far"}, "spare"), ({"directions": 0}, "directions"),
                       ({"scales": [2.0]}, "scales"), ({"refine": 1}, "refine"), ({"speed": 3}, "speed"),
                       ({"attraction": float("nan")}, "attraction")]:  # fmt: skip
        with pytest.raises(InputError, match=f"prior_rule.{field}"):
            check_set_env_options({"prior": "ascent", "prior_rule": bad})
    with pytest.raises(InputError, match="prior_rule: only with prior=ascent"):
        check_set_env_options({"prior_rule": {"slack": 0}})
    with pytest.raises(InputError, match="prior_rule: expected an object"):
        check_set_env_options({"prior": "ascent", "prior_rule": [1]})


def test_a_portfolio_flies_the_best_of_its_rules_episodes():
    from agents.set_policy import PORTFOLIO, check_prior_portfolio, portfolio_rules

    sc = SAMPLER.draw_seeded(7)
    net = _zero_residual_net()
    with torch.no_grad():  # a real residual: the portfolio's episodes are the whole policy's, not the rule's
        net.head_v.weight.normal_(0, 0.05)
    variants = [{"slack": 2.0}, {"attraction": 3}, {"directions": 24}]
    policy = SetPolicy(net, env_kwargs={"mi_shield": True, "prior": "ascent", "prior_portfolio": variants})
    rules = portfolio_rules(policy.rule, variants)
    assert rules == (PRIOR_RULE, *(replace(PRIOR_RULE, **v) for v in variants))
    plan, _ = policy.run_episode(sc)
    # brute force: one policy per rule, each flying it alone
    alone = []
    for rule in rules:
        one = SetPolicy(net, env_kwargs={"mi_shield": True, "prior": "ascent", "prior_rule": rule})
        alone.append(one.run_episode(sc)[0])
    rates = [p.evaluate().sum_rate for p in alone]
    assert len(set(np.round(rates, 6))) == len(rules)  # the rules fly different missions here
    best = int(np.argmax(rates))
    assert all(p.evaluate().feasible for p in alone)
    np.testing.assert_array_equal(plan.trajectory, alone[best].trajectory)
    np.testing.assert_array_equal(plan.delta, alone[best].delta)
    assert plan.evaluate().sum_rate == max(rates)
    assert plan.extra["portfolio"]["flown"] == best
    np.testing.assert_allclose([r["sum_rate"] for r in plan.extra["portfolio"]["rules"]], rates, rtol=1e-12)
    assert 0 < policy.last_flown_cpu_s < policy.last_cpu_s
    # the option: recorded as the list of variants, checked by entry, field and value
    assert check_set_env_options({"prior": "ascent", "prior_portfolio": True})["prior_portfolio"] == [
        {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()} for d in PORTFOLIO
    ]
    assert check_set_env_options({"prior": "ascent"})["prior_portfolio"] == []
    assert check_prior_portfolio(False) == [] and check_prior_portfolio(None) == []
    assert portfolio_rules(PRIOR_RULE, None) == (PRIOR_RULE,)
    for bad, match in [([{"slack": -1}], r"prior_portfolio\[0\]\.slack"),
                       ([{}, {"speed": 1}], r"prior_portfolio\[1\]\.speed"),
                       ({"slack": 1}, "prior_portfolio: expected"), ([{"slack": 1}] * 17, "at most 16"),
                       ([3], r"prior_portfolio\[0\]: expected an object")]:  # fmt: skip
        with pytest.raises(InputError, match=match):
            check_set_env_options({"prior": "ascent", "prior_portfolio": bad})
    with pytest.raises(InputError, match="prior_portfolio: only with prior=ascent"):
        check_set_env_options({"prior_portfolio": True})
    with pytest.raises(InputError, match=r"prior_portfolio\[0\]\.screen"):
        SetPolicy(net, env_kwargs={"prior": "ascent", "prior_portfolio": [{"screen": -2}]})
    with pytest.raises(InputError, match="prior_portfolio: only with prior=ascent"):  # not silently ignored
        SetPolicy(net, env_kwargs={"mi_shield": True}).run_episode(sc, 0, {"prior_portfolio": True})


def test_a_portfolio_ranks_the_budget_first_and_skips_an_episode_with_a_violation(monkeypatch):
    sc = SAMPLER.draw_seeded(7)
    variants = [{"slack": 2.0}, {"attraction": 3.0}, {"directions": 24}]
    policy = SetPolicy(_zero_residual_net(), env_kwargs={"mi_shield": True, "prior": "ascent",
                                                         "prior_portfolio": variants})  # fmt: skip
    real = SetPolicy._play
    played = []

    def play(self, scenario, kw, rule, residual=True):
        plan, spent, cpu = real(self, scenario, kw, rule, residual)
        played.append(rule)
        episode = plan.extra["episode"]
        if len(played) == 1:  # the highest rate, but the budget missed
            episode.update(sum_rate=episode["sum_rate"] + 100.0, radar_mi=0.0)
        elif len(played) == 2:  # the next highest, but a jump the shields would never let through
            episode["sum_rate"] += 50.0
            plan.trajectory[5] += 3 * scenario.max_step_m
        elif len(played) == 4:  # a NaN rate: never flown
            episode["sum_rate"] = float("nan")
        return plan, spent, cpu

    monkeypatch.setattr(SetPolicy, "_play", play)
    plan, _ = policy.run_episode(sc)
    first, second, third, fourth = plan.extra["portfolio"]["rules"]
    assert not first["budget_met"] and second["budget_met"] and third["budget_met"] and not fourth["budget_met"]
    assert second["violations"] > 0 and third["violations"] == 0 and "violations" not in first  # evaluated in order
    assert plan.extra["portfolio"]["flown"] == 2 and len(played) == 4
    assert not plan.evaluate().violations


def test_a_portfolio_breaks_ties_to_the_earlier_rule_and_says_when_no_episode_is_clean(monkeypatch):
    sc = SAMPLER.draw_seeded(7)
    variants = [{"slack": 2.0}, {"attraction": 3.0}]
    policy = SetPolicy(
        _zero_residual_net(), env_kwargs={"mi_shield": True, "prior": "ascent", "prior_portfolio": variants}
    )
    real = SetPolicy._play

    def same_totals(self, scenario, kw, rule, residual=True):  # every rule the same rate: the run's rule wins
        plan, spent, cpu = real(self, scenario, kw, rule, residual)
        plan.extra["episode"]["sum_rate"] = 1000.0
        return plan, spent, cpu

    monkeypatch.setattr(SetPolicy, "_play", same_totals)
    plan, _ = policy.run_episode(sc)
    assert plan.extra["portfolio"]["flown"] == 0 and plan.extra["portfolio"]["clean"]

    def all_jump(self, scenario, kw, rule, residual=True):  # every episode with a violation: the best-ranked
        plan, spent, cpu = real(self, scenario, kw, rule, residual)
        plan.trajectory[5] += 3 * scenario.max_step_m
        plan.extra["episode"]["sum_rate"] = {0.0: 1.0, 2.0: 3.0}.get(rule.slack, 2.0)
        return plan, spent, cpu

    monkeypatch.setattr(SetPolicy, "_play", all_jump)
    plan, _ = policy.run_episode(sc)
    assert plan.extra["portfolio"]["flown"] == 1 and not plan.extra["portfolio"]["clean"]
    assert all(r["violations"] > 0 for r in plan.extra["portfolio"]["rules"])


def test_a_portfolio_per_call_and_its_checks():
    from agents.set_policy import portfolio_rules

    sc = SAMPLER.draw_seeded(7)
    net = _zero_residual_net()
    policy = SetPolicy(net, env_kwargs={"mi_shield": True, "prior": "ascent"})
    # per call: another rule and a portfolio of variants of it (a variant equal to it is played once)
    plan, _ = policy.run_episode(
        sc, 0, {"prior_rule": {"slack": 0.0}, "prior_portfolio": [{"slack": 0.0}, {"slack": 2.0}]}
    )
    assert [r["rule"]["slack"] for r in plan.extra["portfolio"]["rules"]] == [0.0, 2.0]
    alone, _ = policy.run_episode(sc, 0, {"prior_rule": {"slack": 0.0}})
    np.testing.assert_allclose(alone.trajectory, ascent_trajectory(sc, replace(PRIOR_RULE, slack=0.0)), atol=1e-9)
    assert portfolio_rules(PRIOR_RULE, [{}, {"screen": 12}, {"slack": 2.0}, {"slack": 2}]) == (
        PRIOR_RULE,
        replace(PRIOR_RULE, slack=2.0),
    )
    with pytest.raises(InputError, match="prior: the policy's is 'ascent'"):  # the network is a residual over it
        policy.run_episode(sc, 0, {"prior": "none"})
    # with prior=none only "off" passes (0 is not false)
    for off in (None, False, []):
        check_set_env_options({"prior_portfolio": off})
    for bad in ({"prior_portfolio": 0}, {"prior_portfolio": [{}]}, {"prior_rule": False}, {"prior_rule": []}):
        with pytest.raises(InputError, match="only with prior=ascent"):
            check_set_env_options(bad)
    with pytest.raises(InputError, match="prior_portfolio: expected"):
        check_set_env_options({"prior": "ascent", "prior_portfolio": 1})


def test_a_fallback_also_flies_each_rule_with_the_prior_alone_and_keeps_the_best():
    from agents.set_policy import check_prior_fallback

    sc = SAMPLER.draw_seeded(7)
    net = SetNet(residual=True)
    with torch.no_grad():  # a real residual, on both heads
        net.head_v.weight.normal_(0, 0.05)
        net.head_d.bias.fill_(0.3)
    variants = [{"slack": 2.0}]
    policy = SetPolicy(net, env_kwargs={"mi_shield": True, "prior": "ascent", "prior_portfolio": variants,
                                        "prior_fallback": True})  # fmt: skip
    plan, _ = policy.run_episode(sc)
    # brute force: the residual under each rule, then the prior alone (an all-zero residual) under each
    rules = (PRIOR_RULE, replace(PRIOR_RULE, slack=2.0))
    alone = [SetPolicy(n, env_kwargs={"mi_shield": True, "prior": "ascent", "prior_rule": rule}).run_episode(sc)[0]
             for n in (net, SetNet(residual=True)) for rule in rules]  # fmt: skip
    rates = [p.evaluate().sum_rate for p in alone]
    assert len(set(np.round(rates, 6))) == 4  # four different missions
    np.testing.assert_allclose(alone[2].trajectory, ascent_trajectory(sc, PRIOR_RULE), atol=1e-9)  # the prior itself
    best = int(np.argmax(rates))
    record = plan.extra["portfolio"]
    assert record["flown"] == best and [r["residual"] for r in record["rules"]] == [True, True, False, False]
    np.testing.assert_allclose([r["sum_rate"] for r in record["rules"]], rates, rtol=1e-12)
    np.testing.assert_array_equal(plan.trajectory, alone[best].trajectory)
    np.testing.assert_array_equal(plan.delta, alone[best].delta)
    assert plan.evaluate().sum_rate >= max(rates[2:])  # never below the prior's episodes
    # one rule: two episodes; an all-zero network: nothing played twice
    one, _ = policy.run_episode(sc, 0, {"prior_portfolio": False})
    assert [r["residual"] for r in one.extra["portfolio"]["rules"]] == [True, False]
    assert one.evaluate().sum_rate == max(rates[0], rates[2])
    silent = SetPolicy(SetNet(residual=True), env_kwargs={"mi_shield": True, "prior": "ascent", "prior_fallback": True})
    assert silent.forward.silent and not policy.forward.silent
    quiet, _ = silent.run_episode(sc)
    assert "portfolio" not in quiet.extra
    np.testing.assert_array_equal(quiet.trajectory, alone[2].trajectory)
    # the option: a bool, only with prior=ascent
    assert check_set_env_options({"prior": "ascent", "prior_fallback": True})["prior_fallback"] is True
    assert check_set_env_options({"prior": "ascent"})["prior_fallback"] is False
    assert check_prior_fallback(None) is False and "prior_fallback" not in check_set_env_options({})
    check_set_env_options({"prior_fallback": False})
    for bad in ("true", 1, [True]):
        with pytest.raises(InputError, match="prior_fallback: expected true or false, got"):
            check_set_env_options({"prior": "ascent", "prior_fallback": bad})
    with pytest.raises(InputError, match="prior_fallback: only with prior=ascent"):
        check_set_env_options({"prior_fallback": True})
    with pytest.raises(InputError, match="prior_fallback: only with prior=ascent"):  # not silently ignored
        SetPolicy(net, env_kwargs={"mi_shield": True}).run_episode(sc, 0, {"prior_fallback": True})
    with pytest.raises(InputError, match="prior_fallback: expected"):
        SetPolicy(net, env_kwargs={"prior": "ascent", "prior_fallback": "yes"})


def test_a_fallback_tie_goes_to_the_residual_and_each_outcome_names_its_rule(monkeypatch):
    sc = SAMPLER.draw_seeded(7)
    net = SetNet(residual=True)
    with torch.no_grad():
        net.head_v.weight.normal_(0, 0.05)
    policy = SetPolicy(net, env_kwargs={"mi_shield": True, "prior": "ascent", "prior_portfolio": [{"slack": 2.0}],
                                        "prior_fallback": True})  # fmt: skip
    real = SetPolicy._play
    rates = iter([900.0, 1000.0, 1000.0, 1000.0])  # rule 1 with the residual ties the prior alone under both rules

    def play(self, scenario, kw, rule, residual=True):
        plan, spent, cpu = real(self, scenario, kw, rule, residual)
        plan.extra["episode"]["sum_rate"] = next(rates)
        return plan, spent, cpu

    monkeypatch.setattr(SetPolicy, "_play", play)
    plan, _ = policy.run_episode(sc)
    record = plan.extra["portfolio"]
    assert record["flown"] == 1 and record["rules"][1]["residual"]
    assert [r["rule_index"] for r in record["rules"]] == [0, 1, 0, 1]
    assert [r["rule"]["slack"] for r in record["rules"]] == [1.0, 2.0, 1.0, 2.0]
    with pytest.raises(InputError, match="prior_fallback: only with prior=ascent"):  # at construction
        SetPolicy(net, env_kwargs={"mi_shield": True, "prior_fallback": True})


def test_first_guesses_are_the_numpy_formula_bit_for_bit():
    from coisac_env._ascent_kernels import first_guesses

    rng = np.random.default_rng(3)
    for trial in range(300):
        k = int(rng.integers(1, 6))
        scale = 10.0 ** rng.uniform(-2, 3)
        pos, tgt, end = (rng.normal(0, scale, (k, 2)) for _ in range(3))
        if trial % 10 == 0:
            tgt[0] = pos[0]  # already there
        step = float(rng.uniform(0.1, 2) * scale)
        reach = float(rng.uniform(0, 3) * scale)
        straight, nxt = np.empty((k, 2)), np.empty((k, 2))
        first_guesses(pos, tgt, end, step, reach, straight, nxt)

        def toward(q, target, step=step):
            gap = target - q
            dist = np.sqrt(np.einsum("kx,kx->k", gap, gap))
            return q + gap * (np.minimum(dist, step) / np.maximum(dist, 1e-300))[:, None]

        want_straight, want = toward(pos, end), toward(pos, tgt)
        gap = want - end
        far = np.einsum("kx,kx->k", gap, gap) > (reach * (1 + 1e-12)) ** 2
        want[far] = want_straight[far]
        np.testing.assert_array_equal(straight, want_straight)
        np.testing.assert_array_equal(nxt, want)


def test_training_evaluations_fly_the_runs_recorded_rule():
    from train.main import TrainConfig, make_policy

    opts = check_set_env_options({"prior": "ascent", "prior_rule": {"slack": 0.0, "spare": "end"},
                                  "prior_portfolio": True, "prior_fallback": True})  # fmt: skip
    cfg = TrainConfig(scenario=BASE.to_dict(), algo="ppo", arch="set", env_kwargs=opts)

    class Model:  # what make_policy reads of an SB3 model
        class policy:
            class mlp_extractor:
                net = _zero_residual_net()

    policy = make_policy(cfg, Model(), BASE)
    assert policy.rule == replace(PRIOR_RULE, slack=0.0, spare="end")
    assert len(policy.env_kwargs["prior_portfolio"]) == 7
    assert "prior_fallback" not in policy.env_kwargs  # the run's evaluations are not floored at the prior


def test_set_vec_env_adds_the_prior_to_the_actions():
    sc = SAMPLER.draw_seeded(9)
    env = SetVecEnv(1, sc, None, SetLayout(4, 4), mi_shield=False, prior="ascent")
    env.reset()
    start = env.sims[0].pos[0].copy()
    env.step(np.zeros((1, 9)))
    np.testing.assert_allclose(env.sims[0].pos[0], ascent_next(sc, start, 0, PRIOR_RULE), rtol=0, atol=1e-9)


def test_cloning_targets_are_the_residual_over_the_prior():
    sc = SAMPLER.draw_seeded(1)
    plan = GreedyPolicy().plan(sc)
    plan = Plan(plan.scenario, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power, "greedy")
    layout = SetLayout(4, 4)
    kw = {"mi_shield": True}
    plain = set_demonstrations([plan], layout, kw, noisy_replays=1, noise=0.1, seed=3)
    resid = set_demonstrations([plan], layout, {**kw, "prior": "ascent"}, noisy_replays=1, noise=0.1, seed=3)
    np.testing.assert_array_equal(plain.obs, resid.obs)  # the same states: the executed actions are the plan's
    base = prior_actions(Simulator(sc, mi_shield=True), "ascent", 4)[0]
    np.testing.assert_allclose(plain.actions[0] - resid.actions[0], base, atol=1e-6)
    assert np.abs(base).max() > 0.1


def test_prior_option_is_checked():
    with pytest.raises(InputError, match="prior"):
        check_set_env_options({"prior": "nope"})
    assert check_set_env_options({})["prior"] == "none"
    with pytest.raises(InputError, match="prior"):
        SetVecEnv(1, BASE, prior="nope")


def test_prior_delta_is_the_paced_share_of_the_capacity():
    from agents.set_policy import EFFICIENCY_POWER, PACE

    sc = SAMPLER.draw_seeded(13)
    sim = Simulator(sc, mi_shield=True)
    for _ in range(6):
        base = prior_actions(sim, "ascent", 4)[0]
        need, cap, unit = sim.mi_remaining()[0], sim.capacity_bits()[0], sim.unit_mi_bits()[0]
        left = sc.num_slots - int(sim.slot[0])
        want = min(1.0, PACE * need / cap * (unit * left / cap) ** EFFICIENCY_POWER)
        assert 0 < want < 1
        assert 0.5 * (base[-1] + 1) == pytest.approx(want, rel=1e-12)
        vel = ascent_velocities(sim, PRIOR_RULE)
        np.testing.assert_allclose(base[: 2 * sc.num_uavs].reshape(-1, 2) * sc.v_max_mps, vel[0])
        sim.step(vel, np.array([want]))
    # the budget met: no sensing asked for
    sim.mi_bits[:] = sc.mi_min_bits
    assert prior_actions(sim, "ascent", 4)[0, -1] == -1.0


def test_policy_reallocates_its_trajectory_and_is_named_in_the_registry():
    from agents.registry import parse_policies

    sc = SAMPLER.draw_seeded(15)
    optimal, constant = AscentPolicy().plan(sc), AscentPolicy(schedule="constant").plan(sc)
    np.testing.assert_array_equal(optimal.trajectory, constant.trajectory)  # the same flight
    ev_o, ev_c = optimal.evaluate(), constant.evaluate()
    assert not ev_o.violations and not ev_c.violations
    assert ev_o.sum_rate > ev_c.sum_rate  # the sensing-time block beats the constant delta
    assert np.ptp(optimal.delta) > 0.1 and np.ptp(constant.delta[:-1]) == 0
    assert isinstance(parse_policies("ascent")["ascent"], AscentPolicy)
    with pytest.raises(ValueError, match="schedule"):
        AscentPolicy(schedule="nope").plan(sc)


def test_the_portfolio_heuristic_keeps_the_best_of_its_rules_plans():
    from agents.registry import parse_policies
    from agents.set_policy import portfolio_rules

    sc = SAMPLER.draw_seeded(15)
    best = parse_policies("ascent+portfolio")["ascent+portfolio"]
    assert best.portfolio and best.name == "ascent+portfolio"
    plan = best.plan(sc)
    # brute force: each rule's plan alone
    alone = [AscentPolicy(rule=r).plan(sc) for r in portfolio_rules(PRIOR_RULE, True)]
    rates = [p.evaluate().sum_rate for p in alone]
    assert len(alone) == 8 and all(p.evaluate().feasible for p in alone)
    np.testing.assert_array_equal(plan.trajectory, alone[int(np.argmax(rates))].trajectory)
    assert plan.evaluate().sum_rate == max(rates) > rates[0]  # here a variant beats the rule
    assert plan.scheme == "ascent+portfolio"


def test_the_portfolio_heuristic_ranks_feasible_then_budget_then_a_finite_rate(monkeypatch):
    from types import SimpleNamespace

    sc = SAMPLER.draw_seeded(15)
    met, short = sc.mi_min_bits, 0.5 * sc.mi_min_bits

    def plans(*outcomes):  # (feasible, radar MI, sum rate) of the eight rules' plans, in order
        made = iter(outcomes + ((False, short, 0.0),) * (8 - len(outcomes)))

        def plan_rule(self, scenario, rule):
            feasible, mi, rate = next(made)
            ev = SimpleNamespace(feasible=feasible, radar_mi=mi, sum_rate=rate)
            return SimpleNamespace(evaluate=lambda: ev, rate=rate)

        monkeypatch.setattr(AscentPolicy, "_plan_rule", plan_rule)
        return AscentPolicy(portfolio=True).plan(sc).rate

    assert plans((False, met, 900.0), (True, met, 800.0)) == 800.0  # feasible first
    assert plans((False, short, 900.0), (False, met, 800.0)) == 800.0  # then the budget met
    assert plans((True, met, math.inf), (True, met, 800.0), (True, met, math.nan)) == 800.0  # a finite rate
    assert plans((True, met, 800.0), (True, met, 800.0)) == 800.0  # ties: the earlier rule (the same value)


def test_set_oracles_writes_ascent_plans_of_the_seeded_scenarios(tmp_path):
    from bench.set_oracles import main
    from coisac_env.plan import read_plan

    assert main(["5", "7", "--teacher", "ascent", "--out", str(tmp_path)]) == 0
    for seed in (5, 7):
        plan = read_plan(tmp_path / f"ascent-{seed}.json")
        assert plan.scenario == SAMPLER.draw_seeded(seed) and plan.scheme == "ascent"
        assert not plan.evaluate().violations
    assert not list(tmp_path.glob("oracle-*.json"))


def test_decision_time_bench_prints_every_k_and_rejects_bad_input(tmp_path, capsys):
    import json

    from bench.decision_time import main

    assert main(["--scenarios", "1", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert len(got.pop("cartpole_step_ms")) == 2 and sorted(got) == ["2", "3", "4"]
    assert all(len(v) == 1 and 0 < v[0] < 1e3 for parts in got.values() for v in parts.values())
    assert all(sorted(parts) == ["portfolio", "rule", "set+prior"] for parts in got.values())
    assert all(parts["portfolio"][0] > parts["set+prior"][0] for parts in got.values())  # eight episodes, not one
    assert main(["--scenarios", "0"]) == 2
    (tmp_path / "model.zip").write_bytes(b"not a zip")
    assert main(["--model", str(tmp_path / "model.zip"), "--scenarios", "1"]) == 2
    assert "error:" in capsys.readouterr().err
