"""Bad actions and env options (issue 10): a clear InputError before anything changes.

Each bad action is tried in the middle of an episode; the episode then goes on, and its
observations, rewards and plan are compared with a run that never saw the bad call.
"""

from __future__ import annotations

import numpy as np
import pytest

import coisac_env
from coisac_env.errors import InputError
from coisac_env.gym_env import CoISACEnv
from coisac_env.parallel_env import CoISACParallelEnv
from coisac_env.scenario import get_scenario
from coisac_env.vec import SharedUAVVecEnv


def small():
    return get_scenario("paper-1", **{"num_slots": 8, "mi_min_bits": 6.0, "codebook.q": 3, "codebook.l": 4})


K = 3  # paper-1's UAVs
A = 2 * K + 1


def _nan_at(i: int, shape=(A,), value=np.nan) -> np.ndarray:
    a = np.zeros(shape, dtype=np.float32)
    a.flat[i] = value
    return a


# --- CoISAC-v0 ---------------------------------------------------------------------------------

BAD_GYM_ACTIONS = {
    "nan delta": (np.r_[np.zeros(2 * K), np.nan], r"action\[6\]: must be finite, got nan"),
    "inf velocity": (np.r_[0.0, np.inf, np.zeros(2 * K - 1)], r"action\[1\]: must be finite, got inf"),
    "-inf": (np.r_[np.zeros(4), -np.inf, 0.0, 0.0], r"action\[4\]: must be finite, got -inf"),
    "complex": (np.zeros(A, dtype=complex), "expected real numbers, got dtype complex128"),
    "strings": (np.array(["0.5"] * A), "expected real numbers, got dtype <U3"),
    "string": ("0.5", "expected real numbers"),
    "objects": (np.array([0.1] * (A - 1) + [None], dtype=object), "got dtype object"),
    "bools": (np.ones(A, dtype=bool), "got dtype bool"),
    "too long": (np.zeros(A + 1), rf"expected shape \({A},\), got shape \({A + 1},\)"),
    "batched": (np.zeros((1, A)), rf"expected shape \({A},\), got shape \(1, {A}\)"),
    "ragged": ([[0.0, 0.0], [0.0]], "action: expected an array"),
}


def _gym_run(env, actions, bad=None, at=3):
    """Rewards, observations and the episode plan of ``actions``, with every ``bad`` action tried at step ``at``."""
    obs, _ = env.reset(seed=5)
    trace = [obs]
    for n, a in enumerate(actions):
        if n == at and bad is not None:
            for action, pattern in bad:
                with pytest.raises(InputError, match=pattern):
                    env.step(action)
        obs, r, term, _, info = env.step(a)
        trace += [obs, np.array([r, info["mi_bits"], info["episode_sum_rate"]])]
        if term:
            break
    return np.concatenate([np.ravel(t) for t in trace]), env.episode_plan()


def test_bad_gym_actions_raise_and_the_episode_goes_on():
    sc = small()
    acts = np.random.default_rng(0).uniform(-1, 1, size=(sc.num_slots, A)).astype(np.float32)
    ref, ref_plan = _gym_run(CoISACEnv(scenario=sc, mi_shield=True), acts)
    got, plan = _gym_run(CoISACEnv(scenario=sc, mi_shield=True), acts, bad=list(BAD_GYM_ACTIONS.values()))
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(plan.trajectory, ref_plan.trajectory)
    np.testing.assert_array_equal(plan.delta, ref_plan.delta)
    assert np.isfinite(plan.evaluate().sum_rate)


def test_nan_delta_of_the_issue_is_refused():
    env = CoISACEnv(scenario=small())
    env.reset(seed=0)
    with pytest.raises(InputError, match=r"action\[6\]: must be finite, got nan"):
        env.step(np.r_[np.zeros(6), np.nan])
    obs, r, *_ = env.step(np.zeros(A))
    assert np.isfinite(obs).all() and np.isfinite(r)
    assert int(env.sim.slot[0]) == 1  # the refused call did not count as a step


def test_integer_actions_are_real_numbers():
    sc = small()
    a, b = CoISACEnv(scenario=sc), CoISACEnv(scenario=sc)
    a.reset(seed=1)
    b.reset(seed=1)
    act = np.array([1, 0, 0, -1, 1, 1, 0])
    np.testing.assert_array_equal(a.step(act)[0], b.step(act.astype(np.float32))[0])


# --- PettingZoo ----------------------------------------------------------------------------------


def _dict(a: np.ndarray) -> dict[str, np.ndarray]:
    return {f"uav_{i}": a[2 * i : 2 * i + 2] for i in range(K)} | {"scheduler": a[2 * K :]}


def _bad_dicts(good: dict[str, np.ndarray]):
    def edit(**changes):
        d = dict(good)
        for key, value in changes.items():
            if value is None:
                d.pop(key)
            else:
                d[key] = value
        return d

    return [
        (edit(scheduler=None), "no action for agent 'scheduler'"),
        (edit(uav_1=None), "no action for agent 'uav_1'"),
        ({**good, "uav_9": np.zeros(2)}, "unknown agent 'uav_9'"),
        (edit(uav_2=np.zeros(3)), r"actions\['uav_2'\]: expected shape \(2,\), got shape \(3,\)"),
        (edit(scheduler=np.float32(0.0)), r"actions\['scheduler'\]: expected shape \(1,\), got shape \(\)"),
        (edit(uav_0=np.array(["a", "b"])), r"actions\['uav_0'\]: expected real numbers"),
        (edit(uav_1=np.array([np.nan, 0.0])), r"actions\['uav_1'\]\[0\]: must be finite, got nan"),
        (edit(scheduler=np.array([np.inf])), r"actions\['scheduler'\]\[0\]: must be finite, got inf"),
        (edit(uav_0=np.array([0.1j, 0.0])), "expected real numbers, got dtype complex128"),
        ([good], "expected a dict"),
    ]


def _par_run(env, actions, bad_at=None):
    obs, _ = env.reset(seed=2)
    trace = [obs["scheduler"]]
    for n, a in enumerate(actions):
        if not env.agents:
            break
        if n == bad_at:
            for d, pattern in _bad_dicts(_dict(a)):
                with pytest.raises(InputError, match=pattern):
                    env.step(d)
        obs, rew, *_ = env.step(_dict(a))
        trace += [obs["scheduler"], obs["uav_1"], np.array([rew["uav_0"]])]
    return np.concatenate(trace), env.episode_plan()


def test_bad_parallel_actions_raise_name_the_agent_and_the_episode_goes_on():
    sc = small()
    acts = np.random.default_rng(1).uniform(-1, 1, size=(sc.num_slots, A)).astype(np.float32)
    ref, ref_plan = _par_run(CoISACParallelEnv(scenario=sc), acts)
    got, plan = _par_run(CoISACParallelEnv(scenario=sc), acts, bad_at=4)
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(plan.delta, ref_plan.delta)
    env = CoISACParallelEnv(scenario=sc)
    env.reset(seed=0)
    while env.agents:
        env.step(_dict(np.zeros(A)))
    with pytest.raises(InputError, match="episode is over"):
        env.step(_dict(np.zeros(A)))


# --- VecEnvs -------------------------------------------------------------------------------------


def _vec_run(vec, actions, bad=None, at=2):
    vec.seed(3)
    trace = [vec.reset()]
    for t, a in enumerate(actions):
        if t == at and bad is not None:
            for action, pattern in bad:
                with pytest.raises(InputError, match=pattern):
                    vec.step(action)
        obs, rew, done, infos = vec.step(a)
        trace += [obs.ravel(), rew, done.astype(float)]
    return np.concatenate([np.ravel(t) for t in trace])


def test_make_vec_refuses_bad_actions_without_reshaping():
    n, sc = 3, small()
    acts = np.random.default_rng(2).uniform(-1, 1, size=(sc.num_slots + 2, n, A)).astype(np.float32)
    bad = [
        (np.zeros(n * A), rf"expected shape \({n}, {A}\), got shape \({n * A},\)"),  # same total size
        (np.zeros((A, n)), rf"expected shape \({n}, {A}\), got shape \({A}, {n}\)"),
        (np.zeros((n, A), dtype=complex), "expected real numbers"),
        (np.full((n, A), "1"), "expected real numbers"),
        (_nan_at(A + 6, (n, A)), "actions: env 1, entry 6: must be finite, got nan"),
        (_nan_at(2 * A, (n, A), np.inf), "actions: env 2, entry 0: must be finite, got inf"),
    ]
    ref = _vec_run(coisac_env.make_vec(n, scenario=sc, mi_shield=True), acts)
    got = _vec_run(coisac_env.make_vec(n, scenario=sc, mi_shield=True), acts, bad=bad)
    np.testing.assert_array_equal(got, ref)  # crosses an auto-reset too


def test_shared_uav_vec_env_names_game_and_uav():
    g, sc = 2, small()
    acts = np.random.default_rng(3).uniform(-1, 1, size=(sc.num_slots, g * K, 3)).astype(np.float32)
    bad = [
        (np.zeros((g * K * 3,)), rf"expected shape \({g * K}, 3\)"),
        (np.zeros((g, K, 3)), rf"expected shape \({g * K}, 3\), got shape \({g}, {K}, 3\)"),
        (_nan_at(4 * 3 + 2, (g * K, 3)), r"actions: env 4 \(game 1, uav_1\), entry 2: must be finite, got nan"),
    ]
    ref = _vec_run(SharedUAVVecEnv(g, scenario=sc), acts)
    got = _vec_run(SharedUAVVecEnv(g, scenario=sc), acts, bad=bad)
    np.testing.assert_array_equal(got, ref)


def test_shared_uav_vec_env_scheduler_checks():
    sc = small()
    with pytest.raises(InputError, match="scheduler: .* got 1.5"):
        SharedUAVVecEnv(1, scheduler=1.5, scenario=sc)
    vec = SharedUAVVecEnv(1, scheduler=lambda obs: np.full(len(obs), np.nan), scenario=sc)
    vec.reset()
    with pytest.raises(InputError, match="scheduler's delta: must be finite"):
        vec.step(np.zeros((K, 2), dtype=np.float32))
    assert int(vec.sim.slot[0]) == 0


# --- env options ---------------------------------------------------------------------------------

BAD_OPTIONS = [
    ({"mi_min_bits": float("nan")}, "mi_min_bits: .*got nan"),
    ({"mi_min_bits": float("inf")}, "mi_min_bits: .*got inf"),
    ({"mi_min_bits": -1.0}, "mi_min_bits: .*got -1.0"),
    ({"mi_min_bits": "5"}, "mi_min_bits: .*got '5'"),
    ({"rate_scale": float("nan")}, "rate_scale: .*got nan"),
    ({"mi_penalty": float("inf")}, "mi_penalty: .*got inf"),
    ({"separation_penalty": True}, "separation_penalty: .*got True"),
    ({"mi_penalty": 10**400}, "mi_penalty: expected a finite number"),
    ({"power": "foo"}, "power: expected one of optimized, uniform, got 'foo'"),
    ({"replay_mode": 1}, "replay_mode: .*got 1"),
    ({"mi_shield": "yes"}, "mi_shield: expected true, false or one of off, latest, paced, got 'yes'"),
    ({"randomize": 1}, "randomize: .*got 1"),
    ({"bogus": 1}, "env option 'bogus'=1: unknown"),
]
FACTORIES = {
    "gym": lambda sc, kw: CoISACEnv(scenario=sc, **kw),
    "parallel": lambda sc, kw: CoISACParallelEnv(scenario=sc, **kw),
    "vec": lambda sc, kw: coisac_env.make_vec(2, scenario=sc, **kw),
    "shared": lambda sc, kw: SharedUAVVecEnv(1, scenario=sc, **kw),
}


@pytest.mark.parametrize("view", FACTORIES)
@pytest.mark.parametrize(("options", "pattern"), BAD_OPTIONS, ids=[str(o) for o, _ in BAD_OPTIONS])
def test_bad_env_options_raise_at_construction(view, options, pattern):
    with pytest.raises(InputError, match=pattern):
        FACTORIES[view](small(), options)


def test_good_env_options_still_build():
    env = CoISACEnv(scenario=small(), mi_min_bits=0, rate_scale=None, mi_penalty=0, power="uniform", mi_shield=False)
    assert env.sim.mi_min_bits == 0.0 and env.mi_penalty == 0.0


# --- model files: no code runs from them ---------------------------------------------------------

SMALL_ARGS = ["--scenario", "paper-1", "--mi-min", "6", "--set", "num_slots=8", "--set", "codebook.q=3",
              "--set", "codebook.l=4"]  # fmt: skip
TINY = ["--n-envs", "2", "--hp", "n_steps=64", "--hp", "batch_size=64", "--hp", "n_epochs=1"]


class Payload:
    """A pickle that, when loaded, writes ``marker``: what a crafted model file would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return exec, (f"open({self.marker!r}, 'w').write('ran')",)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny PPO run folder (model.zip, config.json)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("COISAC_NO_PROGRESS", "1")
    from train.main import main

    out = tmp_path_factory.mktemp("safety") / "run"
    main([*SMALL_ARGS, *TINY, "--timesteps", "128", "--eval-every", "0", "--checkpoint-every", "0",
          "--out", str(out)])  # fmt: skip
    mp.undo()
    return out


def _copy_run(run, dest, model_bytes=None, config_text=None):
    import shutil

    shutil.copytree(run, dest)
    if model_bytes is not None:
        (dest / "model.zip").write_bytes(model_bytes)
    if config_text is not None:
        (dest / "config.json").write_text(config_text)
    return dest


def _rezip(src, replace: dict[str, bytes]) -> bytes:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(buf, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item, replace.get(item.filename, zin.read(item.filename)))
    return buf.getvalue()


def _evil_data(src, marker) -> bytes:
    """The model's ``data`` member with a pickled payload where SB3 keeps pickled objects."""
    import base64
    import json
    import pickle
    import zipfile

    with zipfile.ZipFile(src) as z:
        data = json.loads(z.read("data"))
    data["ep_info_buffer"] = {":serialized:": base64.b64encode(pickle.dumps(Payload(marker))).decode()}
    return _rezip(src, {"data": json.dumps(data).encode()})


def _compare(run_model, out, *extra):
    from coisac_env.cli import main as coisac

    return coisac(["compare", *SMALL_ARGS, "--policies", f"ppo={run_model}", "--episodes", "1", "--out", str(out),
                   "--no-figures", *extra])  # fmt: skip


def _one_line_error(capsys, *fragments):
    err = capsys.readouterr().err
    assert err.startswith("coisac: error:") and err.count("\n") == 1, err
    for f in fragments:
        assert f in err, err
    return err


def test_safe_loader_gives_sb3s_actions(trained):
    from agents.ppo import load_ppo
    from agents.registry import load_learned

    safe = load_learned("ppo", trained / "model.zip")
    sb3 = load_ppo(trained / "model.zip")
    assert type(safe.model).__name__ == "ActorCriticPolicy" and safe.learned.trained_for == (3, 3)
    obs = np.random.default_rng(4).uniform(-1, 1, size=(16, 27)).astype(np.float32)
    mine, theirs = safe.model.predict(obs, deterministic=True)[0], sb3.predict(obs, deterministic=True)[0]
    np.testing.assert_array_equal(mine, theirs)
    for key, value in sb3.policy.state_dict().items():
        np.testing.assert_array_equal(safe.model.state_dict()[key].numpy(), value.numpy())


def test_pickled_payload_in_data_does_not_run(trained, tmp_path, capsys):
    marker = tmp_path / "marker"
    run = _copy_run(trained, tmp_path / "evil", _evil_data(trained / "model.zip", marker))
    assert _compare(run / "model.zip", tmp_path / "res") == 0  # the weights are fine: the payload is ignored
    assert not marker.exists()
    capsys.readouterr()
    # the dangerous path really unpickles: the payload runs (the reason --trust-model is opt-in)
    assert _compare(run / "model.zip", tmp_path / "res2", "--trust-model") == 0
    assert marker.read_text() == "ran"


def test_pickled_payload_in_weights_is_refused(trained, tmp_path, capsys):
    import io

    import torch

    marker = tmp_path / "marker"
    blob = io.BytesIO()
    torch.save({"mlp_extractor.policy_net.0.weight": Payload(marker)}, blob)
    run = _copy_run(trained, tmp_path / "evil", _rezip(trained / "model.zip", {"policy.pth": blob.getvalue()}))
    assert _compare(run / "model.zip", tmp_path / "res") == 2
    _one_line_error(capsys, "policy.pth: not a weights-only tensor file")
    assert not marker.exists() and not (tmp_path / "res").exists()


def test_resume_from_a_malicious_checkpoint_runs_nothing(trained, tmp_path, capsys):
    from coisac_env.cli import main as coisac

    marker = tmp_path / "marker"
    run = _copy_run(trained, tmp_path / "evil", _evil_data(trained / "model.zip", marker))
    status = coisac(["train", *SMALL_ARGS, *TINY, "--timesteps", "256", "--eval-every", "0", "--checkpoint-every",
                     "0", "--out", str(run), "--resume"])  # fmt: skip
    assert status == 0 and not marker.exists()
    assert "trained 256 steps" in capsys.readouterr().out
    run = _copy_run(trained, tmp_path / "evil2", _evil_data(trained / "model.zip", marker))
    status = coisac(["train", *SMALL_ARGS, *TINY, "--timesteps", "256", "--eval-every", "0", "--checkpoint-every",
                     "0", "--out", str(run), "--resume", "--trust-model"])  # fmt: skip
    assert status == 0 and marker.read_text() == "ran"  # SB3's loader: what --trust-model warns about


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda b: b"this is not a zip file\n", "not a readable zip file"),
        (lambda b: b[: len(b) // 2], "not a readable zip file"),
        (lambda b: b[:2000] + bytes(x ^ 0xFF for x in b[2000:2400]) + b[2400:], "model"),
    ],
    ids=["not-a-zip", "truncated", "corrupt"],
)
def test_damaged_model_files_are_one_line_errors(trained, tmp_path, capsys, damage, message):
    from coisac_env.cli import main as coisac

    good = (trained / "model.zip").read_bytes()
    run = _copy_run(trained, tmp_path / "bad", damage(good))
    assert _compare(run / "model.zip", tmp_path / "res") == 2
    _one_line_error(capsys, message)
    status = coisac(["train", *SMALL_ARGS, *TINY, "--timesteps", "256", "--out", str(run), "--resume"])
    assert status == 2
    _one_line_error(capsys, "model")


def test_model_without_its_run_config_needs_trust(trained, tmp_path, capsys):
    import shutil

    (tmp_path / "loose").mkdir()
    shutil.copy(trained / "model.zip", tmp_path / "loose" / "model.zip")
    assert _compare(tmp_path / "loose" / "model.zip", tmp_path / "res") == 2
    _one_line_error(capsys, "no config.json", "--trust-model")
    assert _compare(tmp_path / "loose" / "model.zip", tmp_path / "res", "--trust-model") == 0


def test_policy_for_other_sizes_names_them(trained, tmp_path, capsys):
    from coisac_env.cli import main as coisac

    status = coisac(["compare", *SMALL_ARGS, "--set", "bs_positions_m=[[0,0],[250,100]]", "--policies",
                     f"ppo={trained / 'model.zip'}", "--episodes", "1", "--out", str(tmp_path / "res")])  # fmt: skip
    assert status == 2
    _one_line_error(capsys, "trained for K=3, M=3, observation size 27, action size 7",
                    "the scenario has K=3, M=2 (observation size 25, action size 7)")  # fmt: skip
    assert not (tmp_path / "res").exists()


def test_weights_that_contradict_the_config_are_refused(trained, tmp_path, capsys):
    import json

    cfg = json.loads((trained / "config.json").read_text())
    cfg["hyperparameters"]["policy_kwargs"]["net_arch"] = {"pi": [64], "vf": [64]}
    run = _copy_run(trained, tmp_path / "other", config_text=json.dumps(cfg))
    assert _compare(run / "model.zip", tmp_path / "res") == 2
    _one_line_error(capsys, "its weights are not those of the run's ppo policy")


# --- train's command line ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--hp", "n_steps=-5"], "--hp: n_steps: expected an integer in [2, 100000], got -5"),
        (["--hp", 'learning_rate="x"'], "--hp: learning_rate: expected a number in (0, 1], got 'x'"),
        (["--hp", "n_epochs=2.5"], "n_epochs: expected an integer"),
        (["--hp", "gama=0.9"], "unknown PPO hyperparameter 'gama'"),
        (["--hp", 'policy_kwargs={"net_arch": [64, -1]}'], "policy_kwargs.net_arch"),
        (["--hp", 'policy_kwargs={"activation_fn": "sigmoid"}'], "policy_kwargs.activation_fn"),
        (["--max-minutes", "-1"], "--max-minutes: expected a finite number >= 0"),
        (["--max-minutes", "inf"], "--max-minutes"),
        (["--env-opt", "power=foo"], "--env-opt: power: expected one of optimized, uniform, got 'foo'"),
        (["--env-opt", "bogus=1"], "--env-opt: env option 'bogus'=1: unknown"),
        (["--env-opt", "mi_penalty=NaN"], "--env-opt mi_penalty: must be finite, got nan"),  # refused when parsed
        (["--env-opt", "mi_min_bits=Infinity"], "mi_min_bits"),
        (["--env-opt", "rate_scale=NaN"], "rate_scale"),
        (["--env-opt", "vec=threads"], "vec: expected batched or dummy"),
    ],
)
def test_train_bad_options_are_one_line_errors_and_write_nothing(tmp_path, capsys, extra, message):
    from coisac_env.cli import main as coisac

    out = tmp_path / "run"
    assert coisac(["train", *SMALL_ARGS, "--timesteps", "64", "--out", str(out), *extra]) == 2
    _one_line_error(capsys, message)
    assert not out.exists()


def test_train_out_that_is_a_file(tmp_path, capsys):
    from coisac_env.cli import main as coisac

    target = tmp_path / "notes.txt"
    target.write_text("keep me")
    assert coisac(["train", *SMALL_ARGS, "--timesteps", "64", "--out", str(target)]) == 2
    _one_line_error(capsys, "exists and is not a folder")
    assert target.read_text() == "keep me"


def test_resume_without_a_checkpoint_is_an_error_and_keeps_the_run(trained, tmp_path, capsys):
    from coisac_env.cli import main as coisac

    run = _copy_run(trained, tmp_path / "run")
    (run / "model.zip").unlink()
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    assert coisac(["train", *SMALL_ARGS, *TINY, "--timesteps", "256", "--eval-every", "0", "--checkpoint-every", "0",
                   "--out", str(run), "--resume"]) == 2  # fmt: skip
    _one_line_error(capsys, "has no checkpoint", "drop --resume")
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    empty = tmp_path / "empty"
    empty.mkdir()
    assert coisac(["train", *SMALL_ARGS, "--out", str(empty), "--resume"]) == 2
    _one_line_error(capsys, "no config.json")


def test_resume_with_a_truncated_config(trained, tmp_path, capsys):
    from coisac_env.cli import main as coisac

    text = (trained / "config.json").read_text()
    run = _copy_run(trained, tmp_path / "run", config_text=text[: len(text) // 2])
    assert coisac(["train", *SMALL_ARGS, *TINY, "--timesteps", "256", "--out", str(run), "--resume"]) == 2
    _one_line_error(capsys, "config.json", "cannot read it as JSON")


def test_resume_drops_progress_rows_past_the_checkpoint(trained, tmp_path, monkeypatch):
    import csv

    from train.main import main

    monkeypatch.setenv("COISAC_NO_PROGRESS", "1")
    run = _copy_run(trained, tmp_path / "run")
    with open(run / "progress.csv", "a") as fh:  # an interrupted run's evaluation after its last checkpoint
        fh.write("999,1,2,3,6,1,0,1,,\n")
    main([*SMALL_ARGS, *TINY, "--timesteps", "256", "--eval-every", "0", "--checkpoint-every", "0",
          "--out", str(run), "--resume"])  # fmt: skip
    with open(run / "progress.csv") as fh:
        steps = [int(r["timesteps"]) for r in csv.DictReader(fh)]
    assert steps == [128, 256]


# --- compare's labels ------------------------------------------------------------------------------


@pytest.mark.parametrize("label", ["../../../x", "a/b", "..", ".hidden", "a\\b", "x" * 65, "a..b"])
def test_compare_labels_cannot_leave_out(tmp_path, capsys, label, monkeypatch):
    from coisac_env.cli import main as coisac
    from coisac_env.plan import straight_plan, write_plan

    monkeypatch.chdir(tmp_path)
    plan = tmp_path / "P.json"
    write_plan(plan, straight_plan(small()))
    out = tmp_path / "deep" / "er" / "res"
    status = coisac(["compare", *SMALL_ARGS, "--policies", f"{label}={plan}", "--episodes", "1", "--out", str(out),
                     "--no-figures"])  # fmt: skip
    assert status == 2
    _one_line_error(capsys, "is not a plain name")
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["P.json"]


def test_compare_plain_labels_and_scenario_file_names(tmp_path, capsys):
    from coisac_env.cli import main as coisac
    from coisac_env.plan import straight_plan, write_plan

    plan = tmp_path / "P.json"
    write_plan(plan, straight_plan(small()))
    scen = tmp_path / "my scenario.json"
    scen.write_text(small().to_json())
    out = tmp_path / "res"
    assert coisac(["compare", "--scenario", str(scen), "--policies", f"fixed-1.v2={plan}", "--episodes", "1",
                   "--out", str(out), "--no-figures"]) == 0  # fmt: skip
    assert (out / "plans" / "my_scenario" / "fixed-1.v2-0.json").is_file()
    target = tmp_path / "file"
    target.write_text("x")
    capsys.readouterr()
    assert coisac(["compare", *SMALL_ARGS, "--policies", "greedy", "--out", str(target)]) == 2
    _one_line_error(capsys, "exists and is not a folder")


def test_oversized_model_is_refused_before_reading(trained, tmp_path, monkeypatch):
    import zipfile

    import agents.model_file as mf

    packed = tmp_path / "packed.zip"  # the same members, deflated: the file is smaller than its contents
    with zipfile.ZipFile(trained / "model.zip") as zin, zipfile.ZipFile(packed, "w", zipfile.ZIP_DEFLATED) as zout:
        for name in zin.namelist():
            zout.writestr(name, zin.read(name))
        unpacked = sum(i.file_size for i in zin.infolist())
    size = packed.stat().st_size
    assert size < unpacked
    monkeypatch.setattr(mf, "MAX_MODEL_BYTES", size + 1)  # the file fits, what it unpacks to does not
    with pytest.raises(InputError, match="unpacks to more than"):
        mf.read_model_file(packed)
    monkeypatch.setattr(mf, "MAX_MODEL_BYTES", size - 1)
    with pytest.raises(InputError, match="larger than"):
        mf.read_model_file(packed)
    monkeypatch.setattr(mf, "MAX_MODEL_BYTES", unpacked)
    assert mf.read_model_file(packed).num_timesteps == 128  # at the limit: read


def test_simulator_reads_a_nan_delta_as_zero():
    from coisac_env.sim import Simulator

    sc = small()
    a, b = Simulator(sc, power="uniform"), Simulator(sc, power="uniform")
    vel = np.zeros((1, K, 2))
    ra = a.step(vel, np.array([np.nan]))
    rb = b.step(vel, np.array([0.0]))
    assert ra.delta[0] == 0.0 and ra.sum_rate[0] == rb.sum_rate[0] and np.isfinite(a.mi_bits).all()
    assert a.step(vel, np.array([np.inf])).delta[0] == 1.0 and a.step(vel, np.array([-np.inf])).delta[0] == 0.0
