"""``coisac train``: PPO, IPPO or MAPPO on a scenario, optionally pretrained on plans, with everything saved.

Algorithms (``--algo``): ``ppo`` (one SB3 PPO on CoISAC-v0, all UAVs and delta in one
action), ``ippo`` (one parameter-shared policy for every UAV on its local observation, local
critic: :mod:`agents.ippo`), ``mappo`` (the same actor, centralized critic on the global
state: :mod:`agents.mappo`). ``--timesteps``, ``--eval-every``, ``--checkpoint-every`` and
every step count written (``progress.csv``, ``state.json``, checkpoint names) are env steps
(slots of one mission) for all three; a multi-agent update sees K agent samples per env step.

``--pretrain PLAN.json ...`` clones the plans' behaviour first (:mod:`agents.bc`: replay,
supervised regression of the Gaussian mean and the value), records ``bc.json`` and a
``progress.csv`` row at step 0, then PPO fine-tunes.

A run folder (``--out runs/NAME``) holds:

* ``config.json``: the full configuration (scenario object, algorithm, hyperparameters, env
  options, seeds, budgets), written before training starts;
* ``model.zip``: the final model (SB3 format); ``best_model.zip``: the evaluation with the
  highest sum rate among those meeting the MI budget with no violation (if any);
* ``checkpoints/model_<steps>.zip``: periodic checkpoints (``--resume`` continues from the
  newest one, or from ``model.zip``; with none, ``--resume`` is an error, never a silent
  restart). Models are loaded without running code from the file (:mod:`agents.model_file`:
  weights only, the policy rebuilt from ``config.json``); ``--trust-model`` selects SB3's
  unpickling loader, which runs any code in the file;
* ``progress.csv``: one row per evaluation, timesteps strictly increasing (the last row is
  the final model; a resume drops rows past its checkpoint); deterministic episodes scored by
  :meth:`Plan.evaluate`: sum rate, radar MI, budget met, violations, ratio to a reference
  plan's sum rate) and ``learning_curve.png`` drawn from it at the end;
* ``eval_plan.json``: the last evaluation's episode plan; ``tb/``: TensorBoard logs when
  tensorboard is installed; ``bc.json``: the pretraining's figures (with ``--pretrain``).

:func:`main` takes an ``argparse.Namespace`` or a list of CLI words, so tests run it in-process.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import re
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.bc import EPOCHS as BC_EPOCHS
from agents.bc import NOISE as BC_NOISE
from agents.bc import NOISY_REPLAYS as BC_REPLAYS
from agents.model_file import ALGOS
from coisac_env.errors import InputError
from coisac_env.plan import Plan, read_plan, write_json_atomic, write_plan, write_text_atomic
from coisac_env.provenance import environment
from coisac_env.scenario import Scenario, parse_pairs
from train.defaults import TRAIN_ENV_DEFAULTS

__all__ = ["TrainConfig", "main", "build_parser", "add_train_args", "train", "PROGRESS_FIELDS", "TRAIN_ENV_DEFAULTS",
           "agents_per_step", "env_options_help"]  # fmt: skip

#: What each algorithm's value net reads (recorded in config.json; see :data:`agents.model_file.MAPPO_CRITIC`).
CRITICS = {"ppo": "obs", "ippo": "local", "mappo": "state"}

PROGRESS_FIELDS = (
    "timesteps", "wall_s", "sum_rate", "radar_mi", "mi_min", "budget_met", "violations", "feasible", "ratio",
    "ep_reward_mean",
)  # fmt: skip


@dataclass
class TrainConfig:
    """Everything a run depends on (saved as ``config.json``).

    Attributes:
        scenario: the scenario object (MODEL.md form).
        scenario_name: the ``--scenario`` argument, for the record.
        algo: ``ppo`` (single agent on CoISAC-v0), ``ippo`` (one shared policy over the UAV
            agents of the parallel env, local critic) or ``mappo`` (the same with a critic on
            the global state).
        timesteps: total env steps (for every algorithm: a multi-agent step is K agent samples);
            0 with ``pretrain``: the cloned policy is evaluated and saved without PPO.
        seed: seeds the model, the envs and the evaluations.
        out: the run folder.
        n_envs: parallel envs in the training VecEnv.
        eval_every: env steps between evaluations (0: only at the end).
        eval_episodes: deterministic episodes per evaluation.
        checkpoint_every: env steps between checkpoints (0: none).
        hyperparameters: PPO hyperparameters (defaults of :mod:`agents.ppo` plus overrides).
        env_kwargs: keyword options for the env constructor.
        reference_plan: plan file whose sum rate is the ratio's denominator ("" for none).
        reference_sum_rate: that sum rate (filled in by :func:`train`).
        max_minutes: stop training after this much wall time (0: no limit); the run then ends
            as usual (final evaluation, model.zip, learning curve).
        pretrain: plan files to clone before PPO (:mod:`agents.bc`); empty for none.
        pretrain_epochs: passes over the cloned pairs.
        pretrain_replays: noisy replays per plan (DART, :func:`agents.bc.demonstrations`).
        pretrain_noise: their velocity noise's standard deviation (units of V_max).
        critic: what the value net reads (:data:`CRITICS`, set from ``algo``); its presence in
            config.json also marks step counts in env steps.
        arch: ``mlp`` (SB3's MlpPolicy on CoISAC-v0) or ``set`` (the K/M/N-agnostic set
            policy of :mod:`agents.set_policy` on its :class:`~agents.set_policy.SetVecEnv`;
            ppo only; ``--env-opt randomize={"k": [...], "m": [...]}`` draws K, M, BSs, budgets).
        lagrangian: PPO-Lagrangian on the MI budget (``--algo ppo-lag``: ppo with these dual
            settings, :class:`agents.lagrangian.LagrangianConfig`; empty: off).

    Every field is checked on construction (before any file is touched): bad values raise
    :class:`InputError` naming the option.
    """

    scenario: dict[str, Any]
    scenario_name: str = "paper-1"
    algo: str = "ppo"
    timesteps: int = 50_000
    seed: int = 0
    out: str = "runs/ppo"
    n_envs: int = 8
    eval_every: int = 10_000
    eval_episodes: int = 1
    checkpoint_every: int = 50_000
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    reference_plan: str = ""
    reference_sum_rate: float | None = None
    max_minutes: float = 0.0
    pretrain: list[str] = field(default_factory=list)
    pretrain_epochs: int = BC_EPOCHS
    pretrain_replays: int = BC_REPLAYS
    pretrain_noise: float = BC_NOISE
    critic: str = ""
    lagrangian: dict[str, Any] = field(default_factory=dict)
    arch: str = "mlp"

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise InputError(f"--algo: expected one of {', '.join(ALGOS)}, got {self.algo!r}")
        self.critic = CRITICS[self.algo]
        check_counts(
            self,
            (
                # 0 with --pretrain: behaviour cloning only; with a set prior: the prior alone (zero residual)
                ("timesteps", 0 if starts_trained(self.pretrain, self.env_kwargs) else 1),
                ("n_envs", 1),
                ("eval_episodes", 1),
                ("eval_every", 0),
                ("checkpoint_every", 0),
                ("seed", 0),
                ("pretrain_epochs", 1),
                ("pretrain_replays", 0),
            ),
        )
        check_minutes(self.max_minutes)
        self._hp_overrides = dict(self.hyperparameters)  # --hp as given (not a field: not in config.json)
        self.set_hyperparameters(pretrained=starts_trained(self.pretrain, self.env_kwargs))
        if self.arch not in ("mlp", "set"):
            raise InputError(f"--arch: expected mlp or set, got {self.arch!r}")
        if self.arch == "set":
            from agents.set_policy import check_set_env_options

            if self.algo != "ppo":
                raise InputError(f"--arch set: runs on ppo, got {self.algo!r}")
            try:
                self.env_kwargs = check_set_env_options(self.env_kwargs)
            except InputError as exc:
                raise InputError(f"--env-opt: {exc}") from None
        else:
            check_training_env_options(self.algo, self.env_kwargs)
        if self.lagrangian:
            from agents.lagrangian import LagrangianConfig

            if self.algo != "ppo":
                raise InputError(f"--algo: the Lagrangian runs on ppo, got {self.algo!r}")
            self.lagrangian = LagrangianConfig.from_dict(self.lagrangian).to_dict()
        noise = self.pretrain_noise
        if isinstance(noise, bool) or not isinstance(noise, (int, float)) or not 0.0 <= noise <= 1.0:
            raise InputError(f"--pretrain-noise: expected a number in [0, 1], got {noise!r}")
        if not isinstance(self.pretrain, list) or not all(isinstance(p, str) and p for p in self.pretrain):
            raise InputError(f"--pretrain: expected plan file names, got {self.pretrain!r}")

    def set_hyperparameters(self, pretrained: bool) -> None:
        """PPO's hyperparameters from ``--hp``: a run that cloned first, or whose set policy is a
        residual over a prior (:func:`starts_trained`), fine-tunes under
        :data:`agents.bc.FINETUNE_HYPERPARAMETERS` (the run's own ``--hp`` on top)."""
        from agents.ppo import hyperparameters

        hp = dict(self._hp_overrides)
        if pretrained:
            from agents.bc import finetune_hyperparameters

            hp = finetune_hyperparameters(hp)
        try:
            self.hyperparameters = hyperparameters(**hp)
        except InputError as exc:
            raise InputError(f"--hp: {exc}") from None


def starts_trained(pretrain: Any, env_kwargs: Any) -> bool:
    """Whether a run starts from a working policy: it clones plans first (``--pretrain``), or its
    set policy is a residual over a prior (``--env-opt prior=ascent``: the prior alone flies the
    missions). Such runs explore at the cloning noise, not at PPO's own (std 0.61 V_max would
    throw the start away)."""
    prior = env_kwargs.get("prior", "none") if isinstance(env_kwargs, dict) else "none"
    return bool(pretrain) or prior not in (None, "none")


def agents_per_step(algo: str, scenario: Scenario) -> int:
    """SB3 samples per env step: K for the multi-agent algorithms (one per UAV), else 1."""
    return scenario.num_uavs if algo in ("ippo", "mappo") else 1


def check_counts(cfg: Any, specs: Sequence[tuple[str, int]]) -> None:
    """Each ``(field, low)`` of ``specs`` an integer >= low on ``cfg`` (not a bool), else
    :class:`InputError` naming the option (``--field-name``) and the value."""
    for name, low in specs:
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise InputError(f"--{name.replace('_', '-')}: expected an integer >= {low}, got {value!r}")


def check_minutes(m: Any) -> None:
    """``--max-minutes``: a finite number >= 0 (0: no limit), else :class:`InputError`."""
    if isinstance(m, bool) or not isinstance(m, (int, float)) or not math.isfinite(m) or m < 0:
        raise InputError(f"--max-minutes: expected a finite number >= 0 (0: no limit), got {m!r}")


def check_training_env_options(algo: str, options: dict[str, Any]) -> None:
    """``--env-opt`` checked by name and value (:func:`coisac_env.gym_env.check_env_options`),
    plus ``vec`` (``batched`` or ``dummy``, ppo) and ``scheduler`` (``vote`` or a delta in
    [0, 1], ippo and mappo); ``scenario`` and ``render_mode`` are not env options of a run."""
    from coisac_env.gym_env import check_env_options

    for name in ("scenario", "render_mode"):
        if name in options:
            raise InputError(f"--env-opt: {name!r}={options[name]!r} is not an option of a training run")
    extra = ("vec",) if algo == "ppo" else ("scheduler",)
    try:
        check_env_options(options, extra=extra)
    except InputError as exc:
        raise InputError(f"--env-opt: {exc}") from None
    if "vec" in options and options["vec"] not in ("batched", "dummy"):
        raise InputError(f"--env-opt: vec: expected batched or dummy, got {options['vec']!r}")
    sched = options.get("scheduler", "vote")
    number = isinstance(sched, (int, float)) and not isinstance(sched, bool) and 0.0 <= sched <= 1.0
    if sched != "vote" and not number:
        raise InputError(f"--env-opt: scheduler: expected 'vote' or a delta in [0, 1], got {sched!r}")


# --- envs and rollouts -------------------------------------------------------------------------


def make_training_env(cfg: TrainConfig, scenario: Scenario):
    """The SB3 VecEnv the model learns on.

    ``ppo``: :func:`coisac_env.make_vec` (one batched simulator for all envs), or SB3's
    ``DummyVecEnv`` of CoISAC-v0 envs with ``env_kwargs["vec"] = "dummy"``.
    ``ippo``: the parameter-sharing adapter over the UAV agents (:mod:`agents.ippo`);
    ``mappo``: the same with the global state in every slot's input (:mod:`agents.mappo`).
    """
    kw = dict(cfg.env_kwargs)
    vec = kw.pop("vec", "batched")
    if cfg.arch == "set":
        from agents.set_policy import set_training_env

        return set_training_env(cfg.n_envs, scenario, cfg.env_kwargs, cfg.seed)
    if cfg.algo == "ippo":
        from agents import ippo

        return ippo.make_shared_vec_env(scenario, cfg.n_envs, seed=cfg.seed, **kw)
    if cfg.algo == "mappo":
        from agents import mappo

        return mappo.make_mappo_vec_env(scenario, cfg.n_envs, seed=cfg.seed, **kw)
    if vec == "batched":
        from stable_baselines3.common.vec_env import VecMonitor

        import coisac_env

        if cfg.lagrangian:
            kw.setdefault("mi_penalty", 0.0)  # the multiplier prices the budget instead
        env = coisac_env.make_vec(cfg.n_envs, scenario=scenario, **kw)
        env.seed(cfg.seed)
        if cfg.lagrangian:
            from agents.lagrangian import LagrangianConfig, LagrangianVecEnv

            budget = kw.get("mi_min_bits") or scenario.mi_min_bits
            return LagrangianVecEnv(VecMonitor(env), budget, LagrangianConfig.from_dict(cfg.lagrangian),
                                    log_path=Path(cfg.out) / "lagrangian.csv")  # fmt: skip
        return VecMonitor(env)
    if cfg.lagrangian:
        raise InputError("--algo ppo-lag: needs the batched VecEnv (drop --env-opt vec=dummy)")
    from stable_baselines3.common.env_util import make_vec_env

    from coisac_env.gym_env import CoISACEnv

    return make_vec_env(CoISACEnv, n_envs=cfg.n_envs, seed=cfg.seed, env_kwargs={"scenario": scenario, **kw})


def make_policy(cfg: TrainConfig, model: Any, scenario: Scenario):
    """The trained model as a policy for :func:`agents.rollout.run_episode`."""
    from agents.ppo import SB3Policy

    kw = {k: v for k, v in cfg.env_kwargs.items() if k not in ("vec", "randomize")}
    if cfg.algo == "ppo":
        policy = SB3Policy(model, name="ppo")
        if cfg.arch == "set":
            from agents.set_policy import SetPolicy

            # the run's options at construction: its prior's recorded rule (and portfolio) are flown;
            # not the fallback, which would floor the run's evaluations at the prior's episodes
            kw.pop("prior_fallback", None)
            policy = SetPolicy(model.policy.mlp_extractor.net, name="set", env_kwargs=kw)
    elif cfg.algo == "ippo":
        from agents.ippo import SharedPolicy

        policy = SharedPolicy(model, name="ippo")
    else:
        from agents.mappo import MAPPOPolicy

        policy = MAPPOPolicy(model, name="mappo")
    policy.env_kwargs = kw
    return policy


def evaluate_model(cfg: TrainConfig, model: Any, scenario: Scenario, episodes: int, seed: int) -> list[Plan]:
    """Deterministic episodes of the model, as plans."""
    from agents.rollout import run_episode

    policy = make_policy(cfg, model, scenario)
    return [run_episode(policy, scenario, seed + e)[0] for e in range(episodes)]


# --- progress, checkpoints, evaluation ----------------------------------------------------------


def _read_progress(path: Path) -> list[dict[str, str]]:
    """The rows of ``progress.csv`` (none when there is no file)."""
    if not path.is_file():
        return []
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        for r in rows:
            int(r["timesteps"])
    except (OSError, UnicodeDecodeError, csv.Error, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: not a progress file of this toolkit ({exc}); move it away") from None
    return rows


def _write_progress(path: Path, rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(PROGRESS_FIELDS), extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row[k]) for k in PROGRESS_FIELDS})
    write_text_atomic(path, buf.getvalue())


def _append_progress(path: Path, row: dict[str, Any]) -> None:
    """Add ``row`` to ``progress.csv``, atomically, dropping earlier rows at its timesteps or later
    (so timesteps strictly increase and the last row at a step is the newest evaluation)."""
    rows = [r for r in _read_progress(path) if int(r["timesteps"]) < int(row["timesteps"])]
    _write_progress(path, [*rows, row])


def _save_model(model: Any, path: Path) -> None:
    """SB3 save to a temporary name, then rename (a crash never leaves half a model)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.zip")
    model.save(str(tmp))
    os.replace(tmp, path)


def _make_callback(cfg: TrainConfig, scenario: Scenario, out: Path, start_wall: float, total: int):
    """The training callback; every step count it sees or writes is in env steps (SB3's
    ``num_timesteps`` divided by :func:`agents_per_step`)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    per_step = agents_per_step(cfg.algo, scenario)

    class TrainCallback(BaseCallback):
        """Progress bar, periodic evaluation (progress.csv, best model) and checkpoints."""

        def __init__(self) -> None:
            super().__init__()
            self.bar = None
            self.next_eval = 0
            self.next_ckpt = 0
            self.best = -math.inf
            self.last_row: dict[str, Any] | None = None

        @property
        def env_steps(self) -> int:
            return int(self.model.num_timesteps) // per_step

        def _on_training_start(self) -> None:
            now = self.env_steps
            self.bar = tqdm(total=total, initial=now, unit="step", desc=f"train {cfg.algo}", dynamic_ncols=True,
                            mininterval=2.0, disable=os.environ.get("COISAC_NO_PROGRESS") == "1")  # fmt: skip
            self.next_eval = now + cfg.eval_every if cfg.eval_every else math.inf
            self.next_ckpt = now + cfg.checkpoint_every if cfg.checkpoint_every else math.inf
            best_file = out / "best.json"
            if best_file.is_file():
                try:
                    best = json.loads(best_file.read_text()).get("sum_rate", -math.inf)
                    self.best = float(best) if isinstance(best, (int, float)) else -math.inf
                except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
                    self.best = -math.inf  # unreadable: the next good evaluation replaces it

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs // per_step)
            steps = self.env_steps
            stop = bool(cfg.max_minutes) and time.time() - start_wall > 60.0 * cfg.max_minutes
            if steps >= self.next_eval:
                # the last step's evaluation is the final one, after learn() (the model's last update)
                if steps < total and not stop:
                    self.evaluate()
                self.next_eval += cfg.eval_every
            if steps >= self.next_ckpt:
                _save_model(self.model, out / "checkpoints" / f"model_{steps}.zip")
                self.next_ckpt += cfg.checkpoint_every
            return not stop

        def evaluate(self) -> dict[str, Any]:
            plans = evaluate_model(cfg, self.model, scenario, cfg.eval_episodes, seed=10_000 + cfg.seed)
            evs = [p.evaluate() for p in plans]
            rate = float(np.mean([ev.sum_rate for ev in evs]))
            budget = all(not any(v.constraint == "radar_mi" for v in ev.violations) for ev in evs)
            viol = float(np.mean([sum(v.constraint != "radar_mi" for v in ev.violations) for ev in evs]))
            rewards = [info["r"] for info in self.model.ep_info_buffer] if self.model.ep_info_buffer else []
            steps = self.env_steps
            row = {
                "timesteps": steps,
                "wall_s": round(time.time() - start_wall, 2),
                "sum_rate": rate,
                "radar_mi": float(np.mean([ev.radar_mi for ev in evs])),
                "mi_min": scenario.mi_min_bits,
                "budget_met": int(budget),
                "violations": viol,
                "feasible": int(all(ev.feasible for ev in evs)),
                "ratio": rate / cfg.reference_sum_rate if cfg.reference_sum_rate else None,
                "ep_reward_mean": float(np.mean(rewards)) if rewards else None,
            }
            _append_progress(out / "progress.csv", row)
            write_plan(out / "eval_plan.json", plans[0])
            if budget and viol == 0 and rate > self.best:
                self.best = rate
                _save_model(self.model, out / "best_model.zip")
                write_plan(out / "best_plan.json", plans[0])
                write_json_atomic(out / "best.json", {"timesteps": steps, "sum_rate": rate})
            ratio = f" ({100 * row['ratio']:.1f}% of ref)" if row["ratio"] else ""
            if self.bar is not None:
                self.bar.set_postfix_str(f"rate {rate:.1f}{ratio} MI {row['radar_mi']:.1f} viol {viol:g}",
                                         refresh=False)  # fmt: skip
            self.last_row = row
            return row

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    return TrainCallback()


def _latest_checkpoint(out: Path) -> Path | None:
    found = []
    for p in (out / "checkpoints").glob("model_*.zip"):
        m = re.fullmatch(r"model_(\d+)\.zip", p.name)
        if m:
            found.append((int(m.group(1)), p))
    final = out / "model.zip"
    candidates = sorted(found)
    if final.is_file():
        steps = 0
        if (out / "state.json").is_file():
            try:
                steps = json.loads((out / "state.json").read_text()).get("timesteps", 0)
            except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
                steps = 0
        candidates.append((steps if isinstance(steps, int) and not isinstance(steps, bool) else 0, final))
        candidates.sort(key=lambda t: (t[0], t[1] == final))
    return candidates[-1][1] if candidates else None


#: The files a run writes: a new (not resumed) run in the same folder starts without them.
RUN_FILES = ("progress.csv", "best.json", "best_model.zip", "best_plan.json", "eval_plan.json", "model.zip",
             "state.json", "learning_curve.png", "bc.json", "lagrangian.csv", "environment.json",
             "environment-resumed.json")  # fmt: skip


def _clear_run(out: Path) -> None:
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    for p in (out / "checkpoints").glob("model_*.zip"):
        p.unlink()


def check_out(out: Path) -> None:
    """``--out`` as a run folder: refused when it exists and is not a folder."""
    if "\0" in str(out):
        raise InputError(f"--out: {str(out)!r} holds a NUL byte")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {str(out)!r} exists and is not a folder")


def _check_resume(cfg: TrainConfig, out: Path) -> Path:
    """The checkpoint ``--resume`` continues from, after checking the run folder's config.json
    (whose ``pretrain`` sets ``cfg``'s hyperparameters first: a cloned run fine-tunes under
    :data:`agents.bc.FINETUNE_HYPERPARAMETERS` whether or not ``--pretrain`` is repeated)."""
    from agents.model_file import read_run_config

    cfg_file = out / "config.json"
    if not cfg_file.is_file():
        raise InputError(f"--resume: {str(out)!r} has no config.json (not a run folder); drop --resume to start one")
    if read_run_config(cfg_file).get("legacy_algo"):  # readable and well formed (a truncated file is refused here)
        raise InputError(
            f"--resume: {str(out)!r} is a run of the old 'mappo' (now 'ippo', a local critic), whose steps count "
            "agent steps; it cannot be continued, start a new run (its model still loads for compare as ippo)"
        )
    saved = json.loads(cfg_file.read_text())
    # the run's own cloning decides the fine-tuning hyperparameters: the continuation need not repeat --pretrain
    cfg.set_hyperparameters(pretrained=starts_trained(saved.get("pretrain"), saved.get("env_kwargs")))
    absent = {"lagrangian": {}, "arch": "mlp"}  # runs saved before these options existed
    if saved.get("arch") == "set" and isinstance(saved.get("env_kwargs"), dict):
        from agents.set_policy import check_set_env_options

        try:  # normalized as cfg's are: a run saved before an option existed has its default
            saved["env_kwargs"] = check_set_env_options(saved["env_kwargs"])
        except InputError as exc:
            raise InputError(f"--resume: the run's config.json: {exc}") from None
    for key in ("scenario", "algo", "hyperparameters", "env_kwargs", "n_envs", "lagrangian", "arch"):
        if saved.get(key, absent.get(key)) != asdict(cfg)[key]:
            raise InputError(f"--resume: {key} differs from the run's config.json; use another --out")
    loaded = _latest_checkpoint(out)
    if loaded is None:
        raise InputError(
            f"--resume: {str(out)!r} has no checkpoint (checkpoints/model_<steps>.zip or model.zip) to continue "
            "from; drop --resume to start the run over"
        )
    return loaded


def train(cfg: TrainConfig, resume: bool = False, trust_model: bool = False) -> dict[str, Any]:
    """Train, evaluate periodically, save everything in ``cfg.out``; returns a summary.

    Without ``resume``, the run files of an earlier run in ``cfg.out`` (:data:`RUN_FILES`,
    checkpoints) are removed first, so that ``progress.csv`` is this run's alone. With
    ``resume``, the run continues from its newest checkpoint (an error when there is none, or
    when ``config.json`` is unreadable or differs); the checkpoint is loaded without running
    code from it (:func:`agents.model_file.resume_model`) unless ``trust_model``. With
    ``cfg.pretrain`` (and not ``resume``) the fresh network is pretrained on the plans first
    (:mod:`agents.bc`), ``bc.json`` records how, and the pretrained policy is evaluated at step 0.

    Returns:
        ``{"out", "timesteps" (env steps), "wall_s", "final": last evaluation row, "best":
        best.json or None, "bc": bc.json's content or None}``.
    """
    import torch

    from agents.model_file import resume_model

    torch.set_num_threads(int(os.environ.get("COISAC_TORCH_THREADS", "1")))
    out = Path(cfg.out)
    check_out(out)
    scenario = Scenario.from_dict(cfg.scenario)
    if cfg.reference_plan:
        ref = read_plan(cfg.reference_plan)
        if ref.scenario != scenario:
            raise InputError(f"--reference: {cfg.reference_plan!r} is a plan for another scenario")
        cfg.reference_sum_rate = ref.evaluate().sum_rate
    plans = None
    if cfg.pretrain and not resume and cfg.arch == "set":
        from agents.set_policy import SetLayout, read_set_plans, set_sizes

        plans = read_set_plans(cfg.pretrain, SetLayout(*set_sizes(scenario, cfg.env_kwargs)))  # any K, M that fit
    elif cfg.pretrain and not resume:
        from agents.bc import read_plans

        plans = read_plans(cfg.pretrain, scenario)  # every file checked before anything is written
    loaded = _check_resume(cfg, out) if resume else None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out: cannot make the folder {str(out)!r} ({exc.strerror})") from None
    if not resume:
        _clear_run(out)
    write_json_atomic(out / "config.json", asdict(cfg))
    # what the run was made with; a resumed run keeps its first and records the latest resumption's beside it
    write_json_atomic(out / ("environment-resumed.json" if resume else "environment.json"), environment())

    env = make_training_env(cfg, scenario)
    tb = out / "tb"
    start = time.time()
    per_step = agents_per_step(cfg.algo, scenario)
    if loaded is not None:
        if cfg.arch == "set":
            from agents.model_file import resume_set_model

            model = resume_set_model(loaded, env, scenario, cfg.env_kwargs, cfg.hyperparameters, cfg.seed,
                                     trust=trust_model)  # fmt: skip
        else:
            model = resume_model(loaded, env, cfg.algo, scenario, cfg.hyperparameters, cfg.seed, tb,
                                 trust=trust_model)  # fmt: skip
        # rows past the checkpoint (an interrupted run's) are redone: drop them
        progress = out / "progress.csv"
        rows = _read_progress(progress)
        done = int(model.num_timesteps) // per_step
        if any(int(r["timesteps"]) > done for r in rows):
            _write_progress(progress, [r for r in rows if int(r["timesteps"]) <= done])
    elif cfg.arch == "set":
        from agents.set_policy import make_set_ppo, set_sizes, set_unit

        model = make_set_ppo(env, cfg.seed, *set_sizes(scenario, cfg.env_kwargs), hp=cfg.hyperparameters,
                             d_min_over_l=set_unit(scenario), prior=cfg.env_kwargs.get("prior", "none"))  # fmt: skip
    else:
        model = make_model(cfg, env, scenario, tb)
    callback = _make_callback(cfg, scenario, out, start, cfg.timesteps)
    bc = None
    if plans is not None:
        bc = _pretrain(cfg, model, plans, out)
        callback.init_callback(model)
        callback.evaluate()  # the cloned policy, at step 0
    done = int(model.num_timesteps) // per_step
    remaining = max(0, cfg.timesteps - done)
    if remaining > 0:
        model.learn(total_timesteps=remaining * per_step, callback=callback, reset_num_timesteps=loaded is None,
                    tb_log_name=cfg.algo, progress_bar=False)  # fmt: skip
    else:
        callback.init_callback(model)
        callback._on_training_start()
    final = callback.evaluate()  # always end on an evaluation of the final model
    callback._on_training_end()
    _save_model(model, out / "model.zip")
    steps = int(model.num_timesteps) // per_step
    write_json_atomic(out / "state.json", {"timesteps": steps})
    env.close()
    from train.curves import plot_progress

    plot_progress(out / "progress.csv", out / "learning_curve.png", title=f"{cfg.algo} on {cfg.scenario_name}")
    best = json.loads((out / "best.json").read_text()) if (out / "best.json").is_file() else None
    return {"out": str(out), "timesteps": steps, "wall_s": time.time() - start, "final": final, "best": best,
            "bc": bc}  # fmt: skip


def make_model(cfg: TrainConfig, env: Any, scenario: Scenario, tensorboard_log: Path | None = None):
    """A fresh SB3 PPO of ``cfg.algo`` on ``env``: MAPPO's centralized-critic network
    (:func:`agents.mappo.make_mappo`), else the plain ``MlpPolicy`` (:func:`agents.ppo.make_ppo`)."""
    if cfg.algo == "mappo":
        from agents.mappo import make_mappo

        return make_mappo(env, scenario, seed=cfg.seed, tensorboard_log=tensorboard_log, **cfg.hyperparameters)
    from agents.ppo import make_ppo

    return make_ppo(env, seed=cfg.seed, tensorboard_log=tensorboard_log, **cfg.hyperparameters)


def _pretrain(cfg: TrainConfig, model: Any, plans: list[Plan], out: Path) -> dict[str, Any]:
    """Behaviour cloning of ``plans`` into ``model.policy`` (:mod:`agents.bc`, or
    :mod:`agents.set_policy` for ``--arch set``: plans of many scenarios, padded sets); writes ``bc.json``."""
    start = time.time()
    gamma = float(cfg.hyperparameters["gamma"])
    replays = {"noisy_replays": cfg.pretrain_replays, "noise": cfg.pretrain_noise, "seed": cfg.seed}
    extra: dict[str, Any] = {}
    if cfg.arch == "set":
        from agents.set_policy import pretrain_set, set_demonstrations

        demo = set_demonstrations(plans, model.policy.set_layout, cfg.env_kwargs, gamma=gamma, **replays)
        stats = pretrain_set(model.policy, demo, epochs=cfg.pretrain_epochs, seed=cfg.seed)
    else:
        from agents.bc import demonstrations, pretrain

        demo = demonstrations(plans, cfg.algo, cfg.env_kwargs, gamma=gamma, **replays)
        stats = pretrain(model.policy, demo, epochs=cfg.pretrain_epochs, seed=cfg.seed)
        extra = {"max_deviation_m": demo.max_deviation_m}
    record = {
        "plans": list(cfg.pretrain), "noisy_replays": cfg.pretrain_replays, "noise": cfg.pretrain_noise,
        "plan_sum_rate": demo.plan_sum_rate, "replayed_sum_rate": demo.replayed_sum_rate,
        **extra, **stats, "wall_s": round(time.time() - start, 2),
    }  # fmt: skip
    write_json_atomic(out / "bc.json", record)
    return record


# --- command line --------------------------------------------------------------------------------


#: One line per env option in ``train --help`` (options without a line here show their default only).
_ENV_OPTION_NOTES = {
    "mi_min_bits": "radar-MI budget in bits (null: the scenario's; --mi-min sets the scenario's)",
    "power": "inner power allocator: optimized or uniform",
    "mi_shield": "raise delta when the MI budget needs it",
    "randomize": "redraw start and end points at every reset (true/false)",
    "replay": "a plan (JSON object) whose delta and powers the env replays",
    "replay_mode": "powers (motion from the actions) or full (the plan's trajectory too)",
    "rate_scale": "reward per bit/s/Hz of sum rate (null: 1 / (10 K))",
    "separation_penalty": "reward penalty per D_min of separation shortfall",
    "mi_penalty": "reward penalty for missing the whole MI budget",
    "channel_redraw": "with a random scenario channel (--set channel.model=...): slot or episode (docs/channels.md)",
}


def env_options_help() -> str:
    """The ``--env-opt`` names with their defaults in a run (the env's, or :data:`TRAIN_ENV_DEFAULTS`)."""
    import inspect

    from coisac_env.gym_env import ENV_OPTIONS, CoISACEnv

    params = inspect.signature(CoISACEnv.__init__).parameters
    rows = []
    for name in ENV_OPTIONS:
        if name in ("scenario", "render_mode"):
            continue
        default = TRAIN_ENV_DEFAULTS.get(name, params[name].default if name in params else None)
        note = _ENV_OPTION_NOTES.get(name, "")
        env_default = params[name].default if name in params else None
        if name in TRAIN_ENV_DEFAULTS and TRAIN_ENV_DEFAULTS[name] != env_default:
            note += f" (on in train and demo; the env's own default is {json.dumps(env_default)})"
        rows.append((f"{name}={json.dumps(default)}", note))
    rows.append(('vec="batched"', "ppo only: batched (one simulator for all envs) or dummy (SB3 DummyVecEnv)"))
    rows.append(('scheduler="vote"', "ippo and mappo only: vote (each UAV votes, delta = (mean + 1) / 2) or a "
                 "constant delta in [0, 1]"))  # fmt: skip
    rows.append(('prior="none"', "--arch set only: none, or ascent (the network is a residual over the rule of "
                 "coisac_env/ascent.py: its velocities and a capacity-paced delta)"))  # fmt: skip
    rows.append(("prior_rule=null", "--arch set with prior=ascent: AscentRule fields of the prior's motion rule, "
                 'e.g. {"slack":0,"spare":"end"} (null: agents.set_policy.PRIOR_RULE); recorded in full in the '
                 "run config"))  # fmt: skip
    rows.append(("prior_portfolio=false", "--arch set with prior=ascent: the trained policy's episodes (its "
                 "evaluations in the run too) also fly these variants of the rule (a list of AscentRule fields; "
                 "true: agents.set_policy.PORTFOLIO) and keep the best episode; training steps fly the rule "
                 "alone; recorded as the list of variants ([]: none)"))  # fmt: skip
    rows.append(("prior_fallback=false", "--arch set with prior=ascent: the trained policy's episodes also fly "
                 "each of their rules with the prior alone (the residual off) and keep the best episode (they "
                 "never rank below the prior's on the policy's own simulator); not the run's evaluations, which "
                 "would be floored at the prior"))  # fmt: skip
    width = max(len(r[0]) for r in rows)
    return "env options (--env-opt KEY=VALUE, JSON values) and their defaults in a run:\n" + "\n".join(
        f"  {key:<{width}s}  {note}".rstrip() for key, note in rows
    )


def add_train_args(p: argparse.ArgumentParser) -> None:
    from coisac_env.cli import add_scenario_args

    add_scenario_args(p)
    p.add_argument("--algo", choices=(*ALGOS, "ppo-lag"), default="ppo",
                   help="ppo (one policy for all UAVs and delta), ippo (one shared UAV policy, local critic), "
                        "mappo (shared UAV policy, critic on the global state) or ppo-lag (ppo, PPO-Lagrangian on "
                        "the MI budget: agents/lagrangian.py)")  # fmt: skip
    p.add_argument("--lag-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="PPO-Lagrangian dual option: lambda_init, lr, update_episodes, margin, lambda_max")  # fmt: skip
    p.add_argument("--arch", choices=("mlp", "set"), default="mlp",
                   help="mlp (fixed K, M) or set (one policy for any K, M, N: agents/set_policy.py)")  # fmt: skip
    p.add_argument("--timesteps", type=int, default=50_000,
                   help="total env steps (slots), for every algorithm; 0 with --pretrain: cloning only, with a set "
                   "prior (--env-opt prior=ascent): the prior alone")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seeds the model, the envs and the evaluations")
    p.add_argument("--out", required=True, metavar="runs/NAME", help="run folder")
    p.add_argument("--n-envs", type=int, default=8, help="parallel envs")
    p.add_argument("--eval-every", type=int, default=10_000, help="env steps between evaluations (0: at the end)")
    p.add_argument("--eval-episodes", type=int, default=1, help="deterministic episodes per evaluation")
    p.add_argument("--checkpoint-every", type=int, default=50_000, help="env steps between checkpoints (0: none)")
    p.add_argument("--hp", action="append", default=[], metavar="KEY=VALUE",
                   help="PPO hyperparameter override (JSON value), e.g. learning_rate=1e-4; repeatable")  # fmt: skip
    p.add_argument("--env-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="env constructor option (JSON value); repeatable; the options and their defaults are "
                        "listed below")  # fmt: skip
    p.add_argument("--pretrain", nargs="+", default=[], metavar="PLAN.json",
                   help="behaviour cloning first: replay these coisac-plan/1 files (e.g. coisac optimize's), fit the "
                        "policy's mean action and value to them, then fine-tune with PPO")  # fmt: skip
    p.add_argument("--pretrain-epochs", type=int, default=BC_EPOCHS,
                   help="passes over the cloned pairs (with --pretrain)")  # fmt: skip
    p.add_argument("--pretrain-replays", type=int, default=BC_REPLAYS,
                   help="noisy replays per plan, each visited state labelled with the action back onto the plan "
                        "(DART; 0: the plain replay only)")  # fmt: skip
    p.add_argument("--pretrain-noise", type=float, default=BC_NOISE,
                   help="velocity noise of the noisy replays, standard deviation in units of V_max")  # fmt: skip
    p.add_argument("--reference", default="", metavar="PLAN.json",
                   help="plan (e.g. AO-SCA's) whose sum rate progress.csv's ratio divides by")  # fmt: skip
    p.add_argument("--max-minutes", type=float, default=0.0, help="stop after this much wall time (0: no limit)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its newest checkpoint")
    p.add_argument("--trust-model", action="store_true",
                   help="DANGEROUS: with --resume, load the checkpoint with SB3's unpickling loader, which runs any "
                        "code in the file (only for files you made; default: weights only)")  # fmt: skip


def parser_kwargs() -> dict[str, Any]:
    """``description``, ``epilog`` (:func:`env_options_help`) and the formatter of the train parser."""
    return {"description": __doc__.splitlines()[0], "epilog": env_options_help(),
            "formatter_class": argparse.RawDescriptionHelpFormatter}  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="coisac train", **parser_kwargs())
    add_train_args(p)
    return p


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    from coisac_env.cli import scenario_from_args

    hp = parse_pairs(args.hp, "--hp")  # checked by TrainConfig
    sc = scenario_from_args(args)
    lag = parse_pairs(getattr(args, "lag_opt", []), "--lag-opt")
    if args.algo == "ppo-lag":
        from agents.lagrangian import LagrangianConfig

        lag = LagrangianConfig.from_dict(lag).to_dict()
    elif lag:
        raise InputError("--lag-opt: only with --algo ppo-lag")
    return TrainConfig(
        scenario=sc.to_dict(), scenario_name=args.scenario, algo="ppo" if args.algo == "ppo-lag" else args.algo,
        timesteps=args.timesteps,
        seed=args.seed, out=args.out, n_envs=args.n_envs, eval_every=args.eval_every,
        eval_episodes=args.eval_episodes, checkpoint_every=args.checkpoint_every, hyperparameters=hp,
        env_kwargs={**TRAIN_ENV_DEFAULTS, **parse_pairs(args.env_opt, "--env-opt")}, reference_plan=args.reference,
        max_minutes=args.max_minutes, pretrain=list(getattr(args, "pretrain", []) or []),
        pretrain_epochs=getattr(args, "pretrain_epochs", BC_EPOCHS),
        pretrain_replays=getattr(args, "pretrain_replays", BC_REPLAYS),
        pretrain_noise=getattr(args, "pretrain_noise", BC_NOISE), lagrangian=lag, arch=getattr(args, "arch", "mlp"),
    )  # fmt: skip


def main(args: argparse.Namespace | Sequence[str] | None = None) -> dict[str, Any]:
    """Train from parsed arguments or CLI words; prints a short summary and returns it."""
    if not isinstance(args, argparse.Namespace):
        args = build_parser().parse_args(args)
    result = train(config_from_args(args), resume=args.resume, trust_model=getattr(args, "trust_model", False))
    f = result["final"]
    ratio = f" = {100 * f['ratio']:.1f}% of the reference" if f.get("ratio") else ""
    bc = result.get("bc")
    if bc:
        print(f"pretrained on {len(bc['plans'])} plan(s), {bc['pairs']} pairs: action MSE "
              f"{bc['action_mse_before']:.4f} -> {bc['action_mse_after']:.4f} ({bc['wall_s']:.0f} s)")  # fmt: skip
    print(f"trained {result['timesteps']} steps in {result['wall_s']:.0f} s -> {result['out']}")
    print(f"final: sum rate {f['sum_rate']:.2f}{ratio}, radar MI {f['radar_mi']:.2f} (budget {f['mi_min']:g}), "
          f"budget {'met' if f['budget_met'] else 'MISSED'}, violations {f['violations']:g}")  # fmt: skip
    return result
