"""Same transitions as the recorded ones: every env view, bit for bit, against a fixture.

``tests/data/transitions.npz`` was written by :func:`write_fixture` at commit 2208570, before
the per-step glue of the environments was reworked (issue 12): observations, rewards,
terminations and every info entry of random-action rollouts (actions drawn in [-1.2, 1.2],
so clipping is exercised, and long enough to cross an episode end and its reset) of

* CoISAC-v0 with optimized and with uniform power (randomized start and end points),
* the PettingZoo parallel env,
* the batched VecEnv with 3 (serial kernels) and 20 (threaded kernels, a BS layout per env)
  environments, and the parameter-sharing VecEnv,

all with the separation shield off: it came later (issue 14) and changes the motion on purpose
where a proposal breaks D_min; its own tests are in tests/integration/test_safety.py.

A rollout is flattened into one float64 vector and a signature (the keys, shapes and strings
in the order met), so a change of any value, key or shape fails. Regenerate (only for an
intended change of the transitions) with::

    python -c "from tests.integration.test_transitions import write_fixture; write_fixture()"
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from coisac_env.scenario import get_scenario

FIXTURE = Path(__file__).resolve().parent.parent / "data" / "transitions.npz"
STEPS = 43  # paper-1 has N = 40: crosses one episode end


def _flatten(obj: Any, key: str, values: list[float], sig: list[str]) -> None:
    """Append obj's numbers to ``values`` and its structure to ``sig`` (dicts in sorted key order)."""
    if isinstance(obj, dict):
        sig.append(f"{key}{{")
        for k in sorted(obj):
            _flatten(obj[k], str(k), values, sig)
        sig.append("}")
    elif isinstance(obj, (list, tuple)):
        sig.append(f"{key}[{len(obj)}")
        for i, v in enumerate(obj):
            _flatten(v, str(i), values, sig)
        sig.append("]")
    elif isinstance(obj, str):
        sig.append(f"{key}={obj}")
    elif isinstance(obj, (bool, np.bool_)):
        sig.append(f"{key}:b")
        values.append(float(obj))
    else:
        a = np.asarray(obj)
        sig.append(f"{key}:{a.dtype.kind}{a.shape}")
        values.extend(a.astype(np.float64).ravel().tolist())


#: The info keys each view had when the fixture was recorded. Since then every view reports
#: CoISAC-v0's whole info (coisac_env.info; tests/integration/test_env_contracts.py checks
#: that): the added keys are left out here, the recorded ones must be as they were.
RECORDED_INFO_KEYS = {
    "parallel": {"slot", "rate_per_uav", "sum_rate", "mi_slot_bits", "mi_bits", "delta", "separation_m",
                 "mi_shortfall_bits", "episode_sum_rate"},
    "vec": {"sum_rate", "mi_slot_bits", "mi_bits", "delta", "separation_m", "mi_shortfall_bits", "episode_sum_rate",
            "rate_per_uav", "terminal_observation", "TimeLimit.truncated"},
    "shared": {"sum_rate", "delta", "agent", "terminal_observation", "TimeLimit.truncated"},
}  # fmt: skip


def _as_recorded(view: str, info: dict[str, Any]) -> dict[str, Any]:
    keys = set(RECORDED_INFO_KEYS[view])
    if view == "shared" and "terminal_observation" in info:  # then it also had these
        keys |= {"episode_sum_rate", "mi_bits"}
    return {k: v for k, v in info.items() if k in keys}


def _actions(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    return rng.uniform(-1.2, 1.2, size=shape).astype(np.float32)


def rollout(name: str) -> tuple[np.ndarray, str]:
    """The flattened rollout of configuration ``name`` (see the module docstring)."""
    import coisac_env
    from coisac_env.gym_env import CoISACEnv
    from coisac_env.parallel_env import CoISACParallelEnv
    from coisac_env.sim import Randomizer
    from coisac_env.vec import SharedUAVVecEnv

    values: list[float] = []
    sig: list[str] = []
    rng = np.random.default_rng(sum(map(ord, name)))
    if name.startswith("single"):
        kwargs = {"power": "optimized"} if name == "single_optimized" else {"power": "uniform", "randomize": True}
        env = CoISACEnv(**kwargs)
        env.sim.separation_shield = False  # recorded before the separation shield existed
        _flatten(env.reset(seed=5), "reset", values, sig)
        for _ in range(STEPS):
            out = env.step(_actions(rng, env.action_space.shape))
            _flatten(out, "step", values, sig)
            if out[2]:
                _flatten(env.reset(), "reset", values, sig)
    elif name == "parallel":
        env = CoISACParallelEnv()
        env.sim.separation_shield = False
        _flatten(env.reset(seed=7), "reset", values, sig)
        for _ in range(STEPS):
            acts = {a: _actions(rng, env.action_space(a).shape) for a in env.agents}
            out = env.step(acts)
            out = (*out[:4], {a: _as_recorded("parallel", i) for a, i in out[4].items()})
            _flatten(out, "step", values, sig)
            _flatten(env.state(), "state", values, sig)
            if not env.agents:
                _flatten(env.reset(), "reset", values, sig)
    else:
        if name == "vec3_uniform":
            vec = coisac_env.make_vec(3, power="uniform")
        elif name == "vec20_randomized":
            vec = coisac_env.make_vec(20, randomize=Randomizer(bs=True))
        else:
            vec = SharedUAVVecEnv(n_games=4)
        vec.sim.separation_shield = False
        vec.seed(3)
        _flatten(vec.reset(), "reset", values, sig)
        view = "shared" if name == "shared" else "vec"
        for _ in range(STEPS):
            out = vec.step(_actions(rng, (vec.num_envs, *vec.action_space.shape)))
            out = (*out[:3], [_as_recorded(view, i) for i in out[3]])
            _flatten(out, "step", values, sig)
    return np.asarray(values, dtype=np.float64), "|".join(sig)


CONFIGS = ("single_optimized", "single_uniform_randomized", "parallel", "vec3_uniform", "vec20_randomized", "shared")


def write_fixture(path: Path = FIXTURE) -> None:
    """Record every configuration into ``path`` (values and signatures)."""
    data = {}
    for name in CONFIGS:
        values, sig = rollout(name)
        data[f"{name}.values"] = values
        data[f"{name}.sig"] = np.array(sig)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **data)
    tmp.replace(path)


#: Info entries (and the rewards) computed from the rates and the MI, which the one-call step
#: sums in another order than numpy (and takes log2 from libm): equal to this relative tolerance.
RATE_KEYS = ("rate_per_uav", "sum_rate", "mi_slot_bits", "mi_bits", "mi_remaining_bits", "episode_sum_rate",
             "mi_shortfall_bits")  # fmt: skip
RTOL = 1e-12


def value_paths(sig: str) -> list[str]:
    """The path (keys from the outside in, joined by /) of every value of a flattened rollout."""
    stack: list[str] = []
    paths: list[str] = []
    for tok in sig.split("|"):
        if tok.endswith("{") or ("[" in tok and ":" not in tok and "=" not in tok):
            stack.append(tok.rstrip("{").split("[")[0])
        elif tok in ("}", "]"):
            stack.pop()
        elif "=" in tok:
            continue
        elif tok.endswith(":b"):
            paths.append("/".join([*stack, tok[:-2]]))
        else:
            key, _, shape = tok.partition(":")
            count = int(np.prod(eval(shape[1:]))) if shape[1:] != "()" else 1  # shape as recorded: a tuple
            paths.extend(["/".join([*stack, key])] * count)
    return paths


def _kind(path: str) -> str:
    """``rate`` (relative tolerance), ``obs`` (float32 observations: one float32 ulp) or ``exact``."""
    parts = path.split("/")
    if any(p in RATE_KEYS for p in parts):
        return "rate"
    if len(parts) >= 2 and parts[0] == "step" and parts[1] == "1":  # rewards (gym, VecEnv, or the per-agent dict)
        return "rate"
    if parts[0] == "state" or (len(parts) >= 2 and parts[0] in ("step", "reset") and parts[1] == "0"):
        return "obs"
    if parts[0] == "reset" and len(parts) == 1:  # VecEnv.reset(): the observations only
        return "obs"
    return "exact"


@pytest.mark.parametrize("name", CONFIGS)
def test_transitions_equal_the_recorded_ones(name):
    """Exact except where the one-call step sums the rates and the MI in another order: those
    entries (and the rewards) to rtol 1e-12, the float32 observations (which carry the MI
    fraction and the last rates) to one float32 ulp. Positions, deltas, shields, separations
    and terminations exactly."""
    ref = np.load(FIXTURE)
    values, sig = rollout(name)
    assert sig == str(ref[f"{name}.sig"])
    want = ref[f"{name}.values"]
    assert values.shape == want.shape
    kinds = np.array([_kind(p) for p in value_paths(sig)])
    assert kinds.shape == values.shape
    assert (kinds == "rate").any() and (kinds == "exact").any() and (kinds == "obs").any()
    exact, rate, obs = kinds == "exact", kinds == "rate", kinds == "obs"
    np.testing.assert_array_equal(values[exact], want[exact])
    np.testing.assert_allclose(values[rate], want[rate], rtol=RTOL, atol=0)
    ulp = np.spacing(np.abs(want[obs]).astype(np.float32)).astype(np.float64)
    assert np.all(np.abs(values[obs] - want[obs]) <= ulp)
    assert np.mean(values[obs] == want[obs]) > 0.99  # almost every observation entry bit for bit


@pytest.mark.parametrize("n_envs, power", [(1, "optimized"), (3, "uniform"), (15, "optimized"), (70, "uniform")])
def test_one_call_step_equals_the_python_path(n_envs, power, monkeypatch):
    """The compiled one-call step (Simulator._step_fused) against the functions of
    coisac_env.physics and coisac_env.allocation it stands for, over an episode with random
    actions and a BS layout per environment (one thread: where the one-call step runs), with
    the separation shield on: motion, deltas, powers, shields and separations bit for bit, the
    rates and the MI to rtol 1e-12 (another summation order)."""
    from coisac_env import _kernel_calls
    from coisac_env.sim import Randomizer, Simulator

    sims = [Simulator(get_scenario("paper-1"), n_envs, power=power, randomizer=Randomizer(bs=True)) for _ in (0, 1)]
    monkeypatch.setattr(sims[1], "_fused_ok", lambda: False)  # the Python path
    for sim in sims:
        sim.reset(rngs=[np.random.default_rng(g) for g in range(n_envs)])
    rng = np.random.default_rng(n_envs)
    rate_fields = {"rate_per_uav", "sum_rate", "mi_bits"}
    with _kernel_calls.serial():
        assert sims[0]._fused_ok()
        for n in range(sims[0].num_slots):
            vel = rng.uniform(-40, 40, size=(n_envs, 3, 2))
            delta = rng.uniform(-0.1, 1.1, size=n_envs)
            if n % 5 == 0:
                delta[0] = np.nan  # read as 0 by both
            a, b = (sim.step(vel, delta) for sim in sims)
            for field in a._fields:
                x, y = getattr(a, field), getattr(b, field)
                assert x.dtype == y.dtype and x.shape == y.shape, field
                if field in rate_fields:
                    np.testing.assert_allclose(x, y, rtol=RTOL, atol=0, err_msg=field)
                elif field == "mi_shortfall_bits":  # a difference of two MIs: relative to the budget
                    np.testing.assert_allclose(x, y, rtol=0, atol=RTOL * sims[0].mi_min_bits, err_msg=field)
                else:
                    np.testing.assert_array_equal(x, y, err_msg=field)
            for name in ("pos", "slot", "last_delta"):
                np.testing.assert_array_equal(getattr(sims[0], name), getattr(sims[1], name))
            for name in ("mi_bits", "total_rate", "last_rate"):
                np.testing.assert_allclose(getattr(sims[0], name), getattr(sims[1], name), rtol=RTOL, atol=0)
    assert sims[0].mi_bits.min() > 0 and sims[0].total_rate.min() > 0
    for name in ("history_traj", "history_delta", "history_comm", "history_sense"):
        np.testing.assert_array_equal(getattr(sims[0], name), getattr(sims[1], name))
    for name in ("history_rate", "history_mi"):
        np.testing.assert_allclose(getattr(sims[0], name), getattr(sims[1], name), rtol=RTOL, atol=0)
    with pytest.raises(RuntimeError, match="episode is over"):
        sims[0].step(vel, delta)


def test_threaded_batches_take_the_python_path():
    """With two threads allowed, a batch of 16 or more runs each kernel's threaded variant."""
    from coisac_env import _kernel_calls
    from coisac_env.sim import Simulator

    sim = Simulator(get_scenario("paper-1"), 16)
    with _kernel_calls.threads(2):
        assert not sim._fused_ok()
    with _kernel_calls.serial():
        assert sim._fused_ok()
    assert Simulator(get_scenario("paper-1"), 15)._fused_ok()
    assert not Simulator(get_scenario("paper-1"), 1, mi_shield=True)._fused_ok()


def _reference_unit_mi(sim, pos, bs):
    """The latest-safe shield's unit MI as the physics functions give it (no compiled loop, no memo)."""
    from coisac_env.allocation import uniform_sensing_power
    from coisac_env.physics.geometry import slot_geometry
    from coisac_env.physics.sensing import sensing_coefficients, sensing_sinr, slot_mi

    sc = sim.scenario
    if len(pos) == 0:
        return np.zeros(0)
    geo = slot_geometry(pos, sc, bs)
    coef = sensing_coefficients(pos, sc, sim._codebook, geo)
    ones = np.ones(len(pos))
    return slot_mi(sensing_sinr(coef, uniform_sensing_power(ones, sc)), ones)


@pytest.mark.parametrize("mode", ["latest", "paced"])
def test_mi_shield_decisions_equal_the_reference(mode, monkeypatch):
    """The MI shield with the compiled, memoized unit MI (Simulator._unit_mi) and the compiled
    slot at delta = 1 (Simulator._shield_slot_at_one) takes the same decisions, bit for bit, as
    with the physics functions: three episodes of 6 environments with
    a BS layout each, random actions (two of them replayed, so the memo is hit across
    episodes), every SlotResult field and the positions compared exactly."""
    from coisac_env import _kernel_calls
    from coisac_env.sim import Randomizer, Simulator

    e = 6
    sims = [Simulator(get_scenario("paper-1"), e, mi_shield=mode, randomizer=Randomizer(bs=True)) for _ in (0, 1)]
    monkeypatch.setattr(sims[1], "_unit_mi", lambda pos, bs: _reference_unit_mi(sims[1], pos, bs))
    monkeypatch.setattr(sims[1], "_shield_slot_at_one", lambda: None)  # the physics functions' slot
    assert sims[0]._shield_slot_at_one() is not None or _kernel_calls.num_threads() > 1
    rng = np.random.default_rng(11)
    episodes = [[(rng.uniform(-40, 40, size=(e, 3, 2)), rng.uniform(0, 0.3, size=e)) for _ in range(40)]] * 2
    episodes.append([(rng.uniform(-40, 40, size=(e, 3, 2)), rng.uniform(0, 0.2, size=e)) for _ in range(40)])
    raised = 0.0
    for acts in episodes:
        for sim in sims:
            sim.reset(rngs=[np.random.default_rng(g) for g in range(e)])
        for vel, delta in acts:
            a, b = (sim.step(vel, delta) for sim in sims)
            for field in a._fields:
                np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
            np.testing.assert_array_equal(sims[0].pos, sims[1].pos)
            raised += float(a.delta_raised.sum())
    assert raised > 0  # the shield did act
    if mode == "latest":
        assert len(sims[0]._unit_memo) > 0
        np.testing.assert_array_equal(sims[0].mi_backup_bits(), sims[1].mi_backup_bits())


def test_unit_mi_memo_is_exact():
    """The compiled unit MI equals the physics functions bit for bit, fresh and from the memo."""
    from coisac_env.sim import Simulator

    sim = Simulator(get_scenario("paper-1"), 2, mi_shield=True)
    rng = np.random.default_rng(3)
    pos = rng.uniform(-300, 300, size=(25, 3, 2))
    bs = np.broadcast_to(sim.bs[0], (25, *sim.bs.shape[1:])) + rng.uniform(-20, 20, size=(25, *sim.bs.shape[1:]))
    want = _reference_unit_mi(sim, pos, bs)
    assert np.all(want > 0)
    np.testing.assert_array_equal(sim._unit_mi(pos, bs), want)
    assert len(sim._unit_memo) == 25
    both = np.concatenate([pos[:10], pos[:10] + 1.0])
    again = sim._unit_mi(both, np.concatenate([bs[:10], bs[:10]]))
    np.testing.assert_array_equal(again, np.concatenate([want[:10], _reference_unit_mi(sim, pos[:10] + 1.0, bs[:10])]))
    assert len(sim._unit_memo) == 35
