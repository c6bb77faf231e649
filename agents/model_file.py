"""Trained models loaded without running code from the file.

SB3's ``PPO.load`` unpickles the ``data`` member of ``model.zip`` (cloudpickle), so a crafted
file runs code while it loads. This loader never unpickles anything but tensors:

1. the zip is read with :mod:`zipfile` (every member's CRC checked: a truncated or corrupt
   file is refused);
2. ``policy.pth`` (and ``policy.optimizer.pth`` for training) are read with
   ``torch.load(..., weights_only=True)``: tensors and plain containers only;
3. from ``data`` (JSON) only plain numbers are read (``num_timesteps``, ``_n_updates``); its
   pickled entries are ignored;
4. the policy is rebuilt from the run's own ``config.json`` (``coisac train`` writes it beside
   ``model.zip``; checkpoints use the one of the folder above): the algorithm, the
   hyperparameters (network sizes, activation), the env options and the scenario, whose K
   and M give the observation and action sizes (:func:`expected_sizes`);
5. the weights must have exactly the shapes of that policy, and the policy is checked
   against the scenario it will run on (:meth:`LearnedModel.check_scenario`).

Every failure is an :class:`~coisac_env.errors.InputError` naming the file and what is wrong.
SB3's own loader (:func:`agents.ppo.load_ppo`) is used only when asked for explicitly
(``--trust-model``): it accepts any SB3 model file, and runs any code in it.
"""

from __future__ import annotations

import io
import json
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coisac_env.errors import InputError
from coisac_env.scenario import Scenario

__all__ = ["ALGOS", "LearnedModel", "ModelFile", "expected_sizes", "find_run_config", "load_model", "read_model_file",
           "read_run_config", "resume_model", "resume_set_model", "legacy_algo", "MAPPO_CRITIC"]  # fmt: skip

ALGOS = ("ppo", "ippo", "mappo")
#: What MAPPO's value net reads, as ``config.json`` records it (``"critic": "state"``). A run
#: folder with ``"algo": "mappo"`` and no such entry is of the time when ``mappo`` named the
#: parameter-shared PPO with a local critic: it loads (and resumes) as ``ippo``.
MAPPO_CRITIC = "state"
#: Members a model.zip may hold that this loader reads (others are ignored, never executed).
POLICY_MEMBER, OPTIMIZER_MEMBER, DATA_MEMBER = "policy.pth", "policy.optimizer.pth", "data"
#: A model file larger than this, or unpacking to more, is refused before it is read (ours are
#: about 0.5 MB).
MAX_MODEL_BYTES = 512 * 1024 * 1024


@dataclass
class ModelFile:
    """What :func:`read_model_file` takes from a ``model.zip``.

    Attributes:
        path: the file.
        policy: the policy's state dict (name -> tensor).
        optimizer: the optimizer's state dict, or None when the file has none.
        num_timesteps: env steps the model was trained for (0 when ``data`` does not say).
        n_updates: gradient updates so far (0 when ``data`` does not say).
    """

    path: Path
    policy: dict[str, Any]
    optimizer: dict[str, Any] | None
    num_timesteps: int = 0
    n_updates: int = 0


def _weights(blob: bytes, where: str) -> Any:
    import torch

    try:
        return torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 -- any failure to read untrusted bytes is bad input
        raise InputError(f"{where}: not a weights-only tensor file ({_first_line(exc)})") from None


def _count(data: dict[str, Any], key: str, where: str) -> int:
    value = data.get(key, 0)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise InputError(f"{where}: data.{key} must be an integer >= 0, got {value!r}")
    return value


def read_model_file(path: str | Path, with_optimizer: bool = False) -> ModelFile:
    """The weights and step counts of an SB3 ``model.zip``, read without unpickling code.

    Args:
        path: the model file.
        with_optimizer: also read ``policy.optimizer.pth`` (needed to continue training).

    Raises:
        InputError: not a file, not a zip, a corrupt or truncated zip, no ``policy.pth``,
            weights that are not a plain tensor file (a pickled payload included), a state
            dict of anything but tensors, or malformed counters in ``data``.
    """
    import torch

    path = Path(path)
    where = f"model {str(path)!r}"
    if not path.is_file():
        raise InputError(f"{where}: no such file")
    if path.stat().st_size > MAX_MODEL_BYTES:
        raise InputError(f"{where}: larger than {MAX_MODEL_BYTES // 2**20} MB; not a model of this toolkit")
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            if POLICY_MEMBER not in names:
                raise InputError(f"{where}: not an SB3 model (no {POLICY_MEMBER} inside)")
            if sum(info.file_size for info in archive.infolist()) > MAX_MODEL_BYTES:  # a zip bomb, say
                raise InputError(
                    f"{where}: unpacks to more than {MAX_MODEL_BYTES // 2**20} MB; not a model of this toolkit"
                )
            broken = archive.testzip()
            if broken is not None:
                raise InputError(f"{where}: corrupt (member {broken!r} fails its checksum)")
            policy = _weights(archive.read(POLICY_MEMBER), f"{where}: {POLICY_MEMBER}")
            optimizer = None
            if with_optimizer:
                if OPTIMIZER_MEMBER not in names:
                    raise InputError(f"{where}: no {OPTIMIZER_MEMBER} (needed to continue training)")
                optimizer = _weights(archive.read(OPTIMIZER_MEMBER), f"{where}: {OPTIMIZER_MEMBER}")
            data: dict[str, Any] = {}
            if DATA_MEMBER in names:
                try:
                    data = json.loads(archive.read(DATA_MEMBER).decode("utf-8"))
                except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
                    raise InputError(f"{where}: its data member is not JSON ({exc})") from None
                if not isinstance(data, dict):
                    raise InputError(f"{where}: its data member is not a JSON object")
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, zlib.error, OSError, NotImplementedError) as exc:
        raise InputError(f"{where}: not a readable zip file ({exc})") from None
    if not isinstance(policy, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in policy.items()
    ):
        raise InputError(f"{where}: {POLICY_MEMBER} is not a state dict of tensors")
    if optimizer is not None and not (isinstance(optimizer, dict) and {"state", "param_groups"} <= set(optimizer)):
        raise InputError(f"{where}: {OPTIMIZER_MEMBER} is not an optimizer state dict")
    return ModelFile(path, policy, optimizer, _count(data, "num_timesteps", where), _count(data, "_n_updates", where))


# --- the run's configuration -------------------------------------------------------------------


def find_run_config(model_path: str | Path) -> Path | None:
    """The ``config.json`` of the run a model file belongs to (beside it, or above ``checkpoints/``)."""
    folder = Path(model_path).parent
    for candidate in (folder / "config.json", folder.parent / "config.json" if folder.name == "checkpoints" else None):
        if candidate is not None and candidate.is_file():
            return candidate
    return None


def read_run_config(path: str | Path) -> dict[str, Any]:
    """A run's ``config.json``, checked: ``algo``, ``scenario``, ``hyperparameters``, ``env_kwargs``.

    Returns:
        The dict with ``scenario`` replaced by a :class:`Scenario` and ``hyperparameters``
        completed and checked by :func:`agents.ppo.hyperparameters`.

    Raises:
        InputError: unreadable or truncated JSON, or a missing or malformed entry.
    """
    from agents.ppo import hyperparameters

    where = f"run config {str(path)!r}"
    try:
        cfg = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise InputError(f"{where}: cannot read it as JSON ({exc})") from None
    if not isinstance(cfg, dict):
        raise InputError(f"{where}: expected a JSON object")
    if cfg.get("algo") not in ALGOS:
        raise InputError(f"{where}: algo must be one of {', '.join(ALGOS)}, got {cfg.get('algo')!r}")
    cfg = legacy_algo(cfg)
    for key in ("scenario", "hyperparameters", "env_kwargs"):
        if not isinstance(cfg.get(key, {}), dict):
            raise InputError(f"{where}: {key} must be an object, got {cfg.get(key)!r}")
    if "scenario" not in cfg:
        raise InputError(f"{where}: no scenario")
    try:
        scenario = Scenario.from_dict(cfg["scenario"])
        hp = hyperparameters(**cfg.get("hyperparameters", {}))
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    return {**cfg, "scenario": scenario, "hyperparameters": hp, "env_kwargs": dict(cfg.get("env_kwargs", {}))}


def legacy_algo(cfg: dict[str, Any]) -> dict[str, Any]:
    """``cfg`` with a pre-issue-14 ``"algo": "mappo"`` (no ``"critic"`` entry: the parameter-shared
    PPO with a local critic) renamed ``ippo``; other configurations unchanged."""
    if cfg.get("algo") == "mappo" and cfg.get("critic") != MAPPO_CRITIC:
        return {**cfg, "algo": "ippo", "legacy_algo": "mappo"}
    return cfg


# --- sizes ---------------------------------------------------------------------------------------


def _spaces(algo: str, scenario: Scenario, env_kwargs: dict[str, Any]):
    """(observation space, action space) of ``algo``'s policy on ``scenario``."""
    from gymnasium import spaces

    from coisac_env.gym_env import ObservationLayout
    from coisac_env.parallel_env import local_observation_space

    k = scenario.num_uavs
    if algo == "ppo":
        layout = ObservationLayout(scenario)
        return spaces.Box(layout.low, layout.high, dtype=np.float32), spaces.Box(-1.0, 1.0, (2 * k + 1,), np.float32)
    vote = env_kwargs.get("scheduler", "vote") == "vote"
    if algo == "mappo":
        from agents.mappo import mappo_spaces

        return mappo_spaces(scenario, vote=vote)
    base = local_observation_space(scenario)
    low = np.concatenate([base.low, np.zeros(k, dtype=np.float32)])
    high = np.concatenate([base.high, np.ones(k, dtype=np.float32)])
    return spaces.Box(low, high, dtype=np.float32), spaces.Box(-1.0, 1.0, (3 if vote else 2,), np.float32)


def expected_sizes(algo: str, scenario: Scenario, env_kwargs: dict[str, Any] | None = None) -> tuple[int, int]:
    """(observation size, action size) of ``algo``'s policy on ``scenario``.

    ``ppo``: (6K + 2M + 3, 2K + 1) (CoISAC-v0's spaces); ``ippo``: (2K + 2M + 7 + K, 3), or 2
    actions when the run's ``scheduler`` is not ``"vote"``; ``mappo``: as ``ippo`` with the
    global state (6K + 2M + 3) appended to the input.
    """
    obs, act = _spaces(algo, scenario, dict(env_kwargs or {}))
    return int(obs.shape[0]), int(act.shape[0])


@dataclass
class LearnedModel:
    """A loaded policy and what it was trained for.

    Attributes:
        algo: ``ppo``, ``ippo`` or ``mappo``.
        arch: ``mlp``, or ``set`` (``coisac train --arch set``: ``model`` is then a
            :class:`agents.set_policy.SetActorCriticPolicy`, or SB3's PPO of one when trusted).
        model: anything with SB3's ``predict(obs, deterministic=True)`` (an SB3
            ``ActorCriticPolicy`` from the safe loader, a whole PPO from SB3's loader).
        obs_size, action_size: the sizes the policy takes and gives.
        trained_for: (K, M) of the run's scenario, or None when unknown (SB3's loader
            without a config.json).
        env_kwargs: the run's env options (without ``vec`` and ``randomize``).
    """

    algo: str
    model: Any
    obs_size: int
    action_size: int
    trained_for: tuple[int, int] | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    arch: str = "mlp"

    def check_scenario(self, scenario: Scenario, name: str = "policy") -> None:
        """Raise :class:`InputError` unless the policy fits ``scenario`` (same K and M, same sizes);
        a ``set`` policy (:mod:`agents.set_policy`) fits every scenario."""
        if self.arch == "set":
            return
        k, m = scenario.num_uavs, scenario.num_bs
        obs, act = expected_sizes(self.algo, scenario, self.env_kwargs)
        if (self.trained_for or (k, m)) != (k, m) or (self.obs_size, self.action_size) != (obs, act):
            trained = f"K={self.trained_for[0]}, M={self.trained_for[1]}, " if self.trained_for else ""
            raise InputError(
                f"policy {name}: trained for {trained}observation size {self.obs_size}, action size "
                f"{self.action_size}; the scenario has K={k}, M={m} (observation size {obs}, action size {act})"
            )


def _policy_kwargs(hp: dict[str, Any]) -> dict[str, Any]:
    from agents.ppo import _sb3_kwargs

    return _sb3_kwargs(hp)["policy_kwargs"]


def _check_shapes(state: dict[str, Any], fresh: dict[str, Any], where: str, algo: str, sc: Scenario) -> None:
    missing = sorted(set(fresh) - set(state))
    extra = sorted(set(state) - set(fresh))
    if missing or extra:
        raise InputError(f"{where}: its weights are not those of the run's {algo} policy "
                         f"(missing {missing[:3]}, unexpected {extra[:3]})")  # fmt: skip
    for key, tensor in fresh.items():
        if tuple(state[key].shape) != tuple(tensor.shape):
            raise InputError(
                f"{where}: weight {key} has shape {tuple(state[key].shape)}, the run's config.json "
                f"(K={sc.num_uavs}, M={sc.num_bs}) gives {tuple(tensor.shape)}"
            )
        if not bool(state[key].isfinite().all()):
            raise InputError(f"{where}: weight {key} holds NaN or infinite values")


def _env_kwargs(cfg: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in cfg.get("env_kwargs", {}).items() if k not in ("vec", "randomize")}


def load_model(path: str | Path, name: str = "policy", trust: bool = False) -> LearnedModel:
    """A trained model for evaluation (deterministic actions), rebuilt without running its code.

    Args:
        path: ``model.zip``, ``best_model.zip`` or ``checkpoints/model_<steps>.zip`` of a run.
        name: the policy's label, in messages (and, with ``trust`` and no config.json, the
            algorithm: see :func:`_guess_algo`).
        trust: use SB3's own loader, which unpickles the file and so runs any code in it
            (only for files you made yourself; then a config.json is optional).

    Raises:
        InputError: no config.json for the safe path, or any fault :func:`read_model_file`,
            :func:`read_run_config` or the shape checks find.
    """
    path = Path(path)
    cfg_path = find_run_config(path)
    if trust:
        return _load_trusted(path, name, read_run_config(cfg_path) if cfg_path else None)
    if cfg_path is None:
        raise InputError(
            f"policy {name}: no config.json beside {str(path)!r} (the run folder's): the safe loader rebuilds the "
            "policy from it; --trust-model loads the file with SB3's unpickler instead, which runs any code in it"
        )
    cfg = read_run_config(cfg_path)
    mf = read_model_file(path)
    if cfg.get("arch", "mlp") == "set":
        return _load_set(path, name, cfg, mf)
    from stable_baselines3.common.policies import ActorCriticPolicy

    sc, algo, env_kwargs = cfg["scenario"], cfg["algo"], _env_kwargs(cfg)
    obs_space, act_space = _spaces(algo, sc, env_kwargs)
    kwargs = _policy_kwargs(cfg["hyperparameters"])
    if algo == "mappo":
        from agents.mappo import CentralCriticPolicy, actor_dim

        policy = CentralCriticPolicy(obs_space, act_space, lambda _: 0.0, actor_dim=actor_dim(sc), **kwargs)
    else:
        policy = ActorCriticPolicy(obs_space, act_space, lambda _: 0.0, **kwargs)
    _check_shapes(mf.policy, policy.state_dict(), f"policy {name}: {str(path)!r}", algo, sc)
    policy.load_state_dict(mf.policy, strict=True)
    policy.set_training_mode(False)
    return LearnedModel(algo, policy, int(obs_space.shape[0]), int(act_space.shape[0]), (sc.num_uavs, sc.num_bs),
                        env_kwargs)  # fmt: skip


def _set_env_kwargs(cfg: dict[str, Any], where: str) -> dict[str, Any]:
    """The run's env options of ``--arch set``, checked (:func:`agents.set_policy.check_set_env_options`)."""
    from agents.set_policy import check_set_env_options

    if cfg.get("algo") != "ppo":
        raise InputError(f"{where}: --arch set runs are ppo runs, the config.json says {cfg.get('algo')!r}")
    try:
        return check_set_env_options(cfg.get("env_kwargs", {}))
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


def _set_decision_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The env options a set policy's episodes keep from its run (the shield, the allocator, the prior,
    its rule, portfolio and fallback)."""
    keep = ("mi_shield", "power", "prior", "prior_rule", "prior_portfolio", "prior_fallback")
    return {k: v for k, v in env_kwargs.items() if k in keep}


def _load_set(path: Path, name: str, cfg: dict[str, Any], mf: ModelFile) -> LearnedModel:
    """A ``--arch set`` model: :func:`agents.set_policy.build_set_policy` of the run's config
    (the padding from its ``randomize`` sizes), given the file's weights after the shape checks."""
    from agents.set_policy import build_set_policy

    where = f"policy {name}: {str(path)!r}"
    sc = cfg["scenario"]
    env_kwargs = _set_env_kwargs(cfg, where)
    policy = build_set_policy(sc, env_kwargs, cfg["hyperparameters"])
    _check_shapes(mf.policy, policy.state_dict(), where, "set", sc)
    policy.load_state_dict(mf.policy, strict=True)
    policy.set_training_mode(False)
    obs, act = policy.observation_space.shape[0], policy.action_space.shape[0]
    return LearnedModel("ppo", policy, int(obs), int(act), None, _set_decision_kwargs(env_kwargs), arch="set")


def resume_set_model(path: str | Path, env: Any, scenario: Scenario, env_kwargs: dict[str, Any], hp: dict[str, Any],
                     seed: int, trust: bool = False):  # fmt: skip
    """A ``--arch set`` PPO on ``env`` continuing from a checkpoint, as :func:`resume_model`
    (no unpickling unless ``trust``): :func:`agents.set_policy.make_set_ppo` of the run's
    configuration, given the file's policy and optimizer weights and step counts.

    Raises:
        InputError: as :func:`read_model_file`, or weights of other shapes than the run's policy.
    """
    from agents.set_policy import make_set_ppo, set_sizes, set_unit

    path = Path(path)
    if trust:
        return _load_trusted_ppo(path, env)
    mf = read_model_file(path, with_optimizer=True)
    model = make_set_ppo(env, seed, *set_sizes(scenario, env_kwargs), hp=hp, d_min_over_l=set_unit(scenario))
    return _restore(model, mf, path, "set", scenario)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return (text.splitlines()[0] if text else type(exc).__name__)[:200]


def _guess_algo(model: Any, name: str) -> str:
    """The algorithm of a model without its config.json: ``mappo`` for a centralized-critic
    network, else ``ippo`` for a label starting with ``ippo`` or ``mappo`` (a multi-agent
    model of the old naming), else ``ppo``."""
    from agents.mappo import CentralCriticPolicy

    if isinstance(getattr(model, "policy", None), CentralCriticPolicy):
        return "mappo"
    return "ippo" if name.startswith(("ippo", "mappo")) else "ppo"


def _load_trusted(path: Path, name: str, cfg: dict[str, Any] | None) -> LearnedModel:
    from agents.ppo import load_ppo

    try:
        model = load_ppo(path)
    except (ValueError, KeyError, RuntimeError, EOFError, OSError, zipfile.BadZipFile) as exc:
        raise InputError(
            f"policy {name}: {str(path)!r}: SB3 cannot load it ({str(exc).splitlines()[0][:200]})"
        ) from None
    algo = cfg["algo"] if cfg else _guess_algo(model, name)
    trained = (cfg["scenario"].num_uavs, cfg["scenario"].num_bs) if cfg else None
    obs = int(np.prod(model.observation_space.shape))
    act = int(np.prod(model.action_space.shape))
    from agents.set_policy import SetActorCriticPolicy

    if isinstance(getattr(model, "policy", None), SetActorCriticPolicy):
        kw = _set_decision_kwargs((cfg or {}).get("env_kwargs", {}))
        return LearnedModel("ppo", model, obs, act, None, kw, arch="set")
    return LearnedModel(algo, model, obs, act, trained, _env_kwargs(cfg) if cfg else {})


def resume_model(path: str | Path, env: Any, algo: str, scenario: Scenario, hp: dict[str, Any], seed: int,
                 tensorboard_log: str | Path | None, trust: bool = False):  # fmt: skip
    """A PPO on ``env`` continuing from a checkpoint: built from the run's configuration
    (``algo``, ``scenario``, ``hp``, ``seed``), then given the file's policy and optimizer
    weights and step counts (no unpickling; with ``trust``, SB3's loader, which runs any code
    in the file).

    Raises:
        InputError: as :func:`read_model_file`, or weights of other shapes than the run's policy.
    """
    from agents.ppo import make_ppo

    path = Path(path)
    if trust:
        model = _load_trusted_ppo(path, env)
        model.tensorboard_log = model.tensorboard_log and str(tensorboard_log)
        return model
    mf = read_model_file(path, with_optimizer=True)
    if algo == "mappo":
        from agents.mappo import make_mappo

        model = make_mappo(env, scenario, seed=seed, tensorboard_log=tensorboard_log, **hp)
    else:
        model = make_ppo(env, seed=seed, tensorboard_log=tensorboard_log, **hp)
    return _restore(model, mf, path, algo, scenario)


def _load_trusted_ppo(path: Path, env: Any) -> Any:
    """SB3's loader for ``--resume --trust-model`` (it unpickles: the user's own files only)."""
    from agents.ppo import load_ppo

    try:
        return load_ppo(path, env=env)
    except (ValueError, KeyError, RuntimeError, EOFError, OSError, zipfile.BadZipFile) as exc:
        raise InputError(f"--resume: {str(path)!r}: SB3 cannot load it ({str(exc).splitlines()[0][:200]})") from None


def _restore(model: Any, mf: Any, path: Any, algo: str, scenario: Any) -> Any:
    """``model`` with the checkpoint's policy, optimizer state and counters (shapes checked first)."""
    _check_shapes(mf.policy, model.policy.state_dict(), f"--resume: {str(path)!r}", algo, scenario)
    model.policy.load_state_dict(mf.policy, strict=True)
    try:
        model.policy.optimizer.load_state_dict(mf.optimizer)
    except (ValueError, KeyError, RuntimeError, TypeError, IndexError) as exc:
        raise InputError(
            f"--resume: {str(path)!r}: its optimizer state does not fit the run's policy ({exc})"
        ) from None
    model.num_timesteps = mf.num_timesteps
    model._n_updates = mf.n_updates
    return model
