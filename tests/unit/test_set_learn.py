"""The set policy's compiled forward pass, its behaviour cloning from plans of many scenarios, and
the disjoint training / held-out scenario seeds (agents/set_policy.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.set_policy import (
    HELDOUT_SEED0,
    CompiledSetNet,
    ScenarioSampler,
    SetLayout,
    SetNet,
    SetPolicy,
    SetVecEnv,
    make_set_ppo,
    pretrain_set,
    read_set_plans,
    set_demonstrations,
    set_features,
)
from coisac_env.errors import InputError
from coisac_env.plan import write_plan
from coisac_env.scenario import get_scenario
from coisac_env.sim import Simulator

BASE = get_scenario("paper-1")


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(1)
    n = SetNet()
    with torch.no_grad():  # larger heads than the near-zero initialization: real outputs to compare
        for p in (n.head_v.weight, n.head_d.weight):
            p.normal_(0, 0.5)
    return n.eval()


@pytest.mark.parametrize(("k", "m"), [(1, 1), (2, 3), (3, 2), (4, 4)])
def test_compiled_forward_equals_torch(net, k, m):
    g = torch.Generator().manual_seed(k * 10 + m)
    uav, bs, glob = torch.rand(5, k, 6, generator=g), torch.rand(5, m, 2, generator=g), torch.rand(5, 4, generator=g)
    uav[..., :2] *= 0.1  # some UAV pairs inside the separation feature's clip range
    ref = net.double()
    with torch.no_grad():
        ones_u, ones_b = torch.ones(5, k).double(), torch.ones(5, m).double()
        vel, delta, _ = ref(uav.double(), bs.double(), glob.double(), ones_u, ones_b)
    net.float()
    got_v, got_d = CompiledSetNet(net)(uav.numpy(), bs.numpy(), glob.numpy())
    assert np.abs(vel.numpy()).max() > 0.05 and np.abs(delta.numpy()).max() > 0.05
    np.testing.assert_allclose(got_v, vel.numpy(), atol=1e-6, rtol=0)
    np.testing.assert_allclose(got_d, delta.numpy(), atol=1e-6, rtol=0)


def test_compiled_tanh_equals_numpy_to_rounding():
    from agents._set_kernels import _tanh

    x = np.concatenate([np.linspace(-25, 25, 20001), np.geomspace(1e-300, 1e-3, 500), [0.0, 19.99, 20.01, 1e300]])
    x = np.concatenate([x, -x])
    got = np.array([_tanh(v) for v in x])
    np.testing.assert_allclose(got, np.tanh(x), rtol=4e-16, atol=0)
    assert np.all(np.signbit(got) == np.signbit(x))  # odd, signed zeros included
    assert _tanh(np.inf) == 1.0 and _tanh(-np.inf) == -1.0 and np.isnan(_tanh(np.nan))


def test_policy_actions_on_a_simulator_equal_the_torch_network(net):
    sc = ScenarioSampler(BASE, k=(3,), m=(4,)).draw_seeded(7)
    sim = Simulator(sc, mi_shield=True)
    for _ in range(5):
        sim.step(np.full((1, 3, 2), 3.0), np.array([0.3]))
    v, d = SetPolicy(net).actions(sim)
    with torch.no_grad():
        uav, bs, glob = (torch.as_tensor(x) for x in set_features(sim))
        vel, delta, _ = net(uav, bs, glob, torch.ones(1, 3), torch.ones(1, 4))
    ref = np.clip(vel.numpy().astype(float), -1, 1)
    ref = ref / np.maximum(np.linalg.norm(ref, axis=-1, keepdims=True), 1.0) * sc.v_max_mps
    np.testing.assert_allclose(v, ref, atol=1e-4)
    np.testing.assert_allclose(d, 0.5 * (np.clip(delta.numpy(), -1, 1) + 1), atol=1e-6)


def test_training_draws_never_reach_the_held_out_seeds(monkeypatch):
    seen = []
    sampler = ScenarioSampler(BASE)
    original = ScenarioSampler.draw_seeded

    def spy(self, seed):
        seen.append(seed)
        return original(self, seed)

    monkeypatch.setattr(ScenarioSampler, "draw_seeded", spy)
    env = SetVecEnv(3, BASE, sampler)
    env.seed(5)
    env.reset()
    for _ in range(BASE.num_slots + 1):
        env.step(np.zeros((3, 9), dtype=np.float32))
    assert len(seen) >= 9 and all(0 <= s < HELDOUT_SEED0 for s in seen)
    # the same seed is the same scenario; a held-out seed is another one
    assert sampler.draw_seeded(seen[0]) == original(sampler, seen[0])
    assert sampler.draw_seeded(HELDOUT_SEED0) != sampler.draw_seeded(seen[0])


def _plan(sc):
    """A feasible plan of ``sc``: the greedy heuristic's episode."""
    from agents.heuristics import GreedyPolicy
    from agents.rollout import run_episode

    return run_episode(GreedyPolicy(), sc, 0, {"mi_shield": True})[0]


def test_cloning_fits_plans_of_several_sizes(tmp_path):
    sampler = ScenarioSampler(BASE)
    plans = [_plan(sampler.draw_seeded(s)) for s in (0, 1, 2)]
    layout = SetLayout(4, 4)
    demo = set_demonstrations(plans, layout, {"mi_shield": True}, noisy_replays=1, noise=0.1, seed=0)
    n = sum(p.scenario.num_slots for p in plans)
    assert demo.obs.shape == (2 * n, layout.size) and demo.actions.shape == (2 * n, 9)
    # the clean replay of a plan's own actions gives the plan back (the env's allocator: close)
    for plan_rate, replay_rate in zip(demo.plan_sum_rate, demo.replayed_sum_rate, strict=True):
        assert replay_rate == pytest.approx(plan_rate, rel=0.02)
    # padding UAVs' targets are zero
    k0 = plans[0].scenario.num_uavs
    assert np.all(demo.actions[: plans[0].scenario.num_slots, 2 * k0 : 8] == 0)
    env = SetVecEnv(2, BASE, ScenarioSampler(BASE), layout)
    model = make_set_ppo(env, seed=0, hp={"n_steps": 40, "batch_size": 40})
    stats = pretrain_set(model.policy, demo, epochs=30, seed=0)
    assert stats["action_mse_after"] < 0.5 * stats["action_mse_before"]
    assert stats["value_mse_after"] < stats["value_mse_before"]


def test_read_set_plans_checks_the_padding(tmp_path):
    plan = _plan(ScenarioSampler(BASE, k=(4,), m=(3,)).draw_seeded(3))
    path = tmp_path / "p.json"
    write_plan(path, plan)
    assert read_set_plans([str(path)], SetLayout(4, 3))[0].scenario.num_uavs == 4
    with pytest.raises(InputError, match="K=4, M=3"):
        read_set_plans([str(path)], SetLayout(3, 4))
    with pytest.raises(InputError, match="at least one"):
        read_set_plans([], SetLayout(4, 4))
