"""``coisac train``: PPO or parameter-sharing multi-agent PPO on a scenario, with everything saved.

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
  tensorboard is installed.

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

from agents.model_file import ALGOS
from coisac_env.errors import InputError
from coisac_env.plan import Plan, read_plan, write_json_atomic, write_plan, write_text_atomic
from coisac_env.scenario import Scenario, parse_pairs

__all__ = ["TrainConfig", "main", "build_parser", "add_train_args", "train", "PROGRESS_FIELDS"]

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
        algo: ``ppo`` (single agent on CoISAC-v0) or ``mappo`` (one shared policy over the UAV
            agents of the parallel env, through :mod:`coisac_env.vec`).
        timesteps: total env steps (agent steps for mappo).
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
    lagrangian: dict[str, Any] = field(default_factory=dict)
    arch: str = "mlp"

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise InputError(f"--algo: expected one of {', '.join(ALGOS)}, got {self.algo!r}")
        for name, low in (("timesteps", 1), ("n_envs", 1), ("eval_episodes", 1), ("eval_every", 0),
                          ("checkpoint_every", 0), ("seed", 0)):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise InputError(f"--{name.replace('_', '-')}: expected an integer >= {low}, got {value!r}")
        m = self.max_minutes
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not math.isfinite(m) or m < 0:
            raise InputError(f"--max-minutes: expected a finite number >= 0 (0: no limit), got {m!r}")
        from agents.ppo import hyperparameters

        try:
            self.hyperparameters = hyperparameters(**self.hyperparameters)
        except InputError as exc:
            raise InputError(f"--hp: {exc}") from None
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


def check_training_env_options(algo: str, options: dict[str, Any]) -> None:
    """``--env-opt`` checked by name and value (:func:`coisac_env.gym_env.check_env_options`),
    plus ``vec`` (``batched`` or ``dummy``, ppo) and ``scheduler`` (``vote`` or a delta in
    [0, 1], mappo); ``scenario`` and ``render_mode`` are not env options of a run."""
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
    ``mappo``: the parameter-sharing adapter over the UAV agents (:mod:`agents.mappo`).
    """
    kw = dict(cfg.env_kwargs)
    vec = kw.pop("vec", "batched")
    if cfg.arch == "set":
        from agents.set_policy import set_training_env

        return set_training_env(cfg.n_envs, scenario, cfg.env_kwargs, cfg.seed)
    if cfg.algo == "mappo":
        from agents import mappo

        return mappo.make_shared_vec_env(scenario, cfg.n_envs, seed=cfg.seed, **kw)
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

            policy = SetPolicy(model.policy.mlp_extractor.net, name="set")
    else:
        from agents.mappo import SharedPolicy

        policy = SharedPolicy(model, name="mappo")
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
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    class TrainCallback(BaseCallback):
        """Progress bar, periodic evaluation (progress.csv, best model) and checkpoints."""

        def __init__(self) -> None:
            super().__init__()
            self.bar = None
            self.next_eval = 0
            self.next_ckpt = 0
            self.best = -math.inf
            self.last_row: dict[str, Any] | None = None

        def _on_training_start(self) -> None:
            now = self.num_timesteps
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
            self.bar.update(self.training_env.num_envs)
            stop = bool(cfg.max_minutes) and time.time() - start_wall > 60.0 * cfg.max_minutes
            if self.num_timesteps >= self.next_eval:
                # the last step's evaluation is the final one, after learn() (the model's last update)
                if self.num_timesteps < total and not stop:
                    self.evaluate()
                self.next_eval += cfg.eval_every
            if self.num_timesteps >= self.next_ckpt:
                _save_model(self.model, out / "checkpoints" / f"model_{self.num_timesteps}.zip")
                self.next_ckpt += cfg.checkpoint_every
            return not stop

        def evaluate(self) -> dict[str, Any]:
            plans = evaluate_model(cfg, self.model, scenario, cfg.eval_episodes, seed=10_000 + cfg.seed)
            evs = [p.evaluate() for p in plans]
            rate = float(np.mean([ev.sum_rate for ev in evs]))
            budget = all(not any(v.constraint == "radar_mi" for v in ev.violations) for ev in evs)
            viol = float(np.mean([sum(v.constraint != "radar_mi" for v in ev.violations) for ev in evs]))
            rewards = [info["r"] for info in self.model.ep_info_buffer] if self.model.ep_info_buffer else []
            row = {
                "timesteps": self.num_timesteps,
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
                write_json_atomic(out / "best.json", {"timesteps": self.num_timesteps, "sum_rate": rate})
            ratio = f" ({100 * row['ratio']:.1f}% of ref)" if row["ratio"] else ""
            self.bar.set_postfix_str(f"rate {rate:.1f}{ratio} MI {row['radar_mi']:.1f} viol {viol:g}", refresh=False)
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
             "state.json", "learning_curve.png", "lagrangian.csv")  # fmt: skip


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
    """The checkpoint ``--resume`` continues from, after checking the run folder's config.json."""
    from agents.model_file import read_run_config

    cfg_file = out / "config.json"
    if not cfg_file.is_file():
        raise InputError(f"--resume: {str(out)!r} has no config.json (not a run folder); drop --resume to start one")
    read_run_config(cfg_file)  # readable and well formed (a truncated file is refused here)
    saved = json.loads(cfg_file.read_text())
    absent = {"lagrangian": {}, "arch": "mlp"}  # runs saved before these options existed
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
    code from it (:func:`agents.model_file.resume_model`) unless ``trust_model``.

    Returns:
        ``{"out", "timesteps", "wall_s", "final": last evaluation row, "best": best.json or None}``.
    """
    import torch

    from agents.model_file import resume_model
    from agents.ppo import make_ppo

    torch.set_num_threads(int(os.environ.get("COISAC_TORCH_THREADS", "1")))
    out = Path(cfg.out)
    check_out(out)
    scenario = Scenario.from_dict(cfg.scenario)
    if cfg.reference_plan:
        ref = read_plan(cfg.reference_plan)
        if ref.scenario != scenario:
            raise InputError(f"--reference: {cfg.reference_plan!r} is a plan for another scenario")
        cfg.reference_sum_rate = ref.evaluate().sum_rate
    if resume and cfg.arch == "set":
        raise InputError("--resume: not available with --arch set yet")
    loaded = _check_resume(cfg, out) if resume else None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out: cannot make the folder {str(out)!r} ({exc.strerror})") from None
    if not resume:
        _clear_run(out)
    write_json_atomic(out / "config.json", asdict(cfg))

    env = make_training_env(cfg, scenario)
    tb = out / "tb"
    start = time.time()
    if loaded is not None:
        model = resume_model(loaded, env, cfg.algo, scenario, cfg.hyperparameters, cfg.seed, tb, trust=trust_model)
        # rows past the checkpoint (an interrupted run's) are redone: drop them
        progress = out / "progress.csv"
        rows = _read_progress(progress)
        if any(int(r["timesteps"]) > model.num_timesteps for r in rows):
            _write_progress(progress, [r for r in rows if int(r["timesteps"]) <= model.num_timesteps])
    elif cfg.arch == "set":
        from agents.set_policy import make_set_ppo, set_sizes

        unit = scenario.d_min_m / (scenario.max_step_m * (scenario.num_slots - 1))  # D_min / L
        model = make_set_ppo(env, cfg.seed, *set_sizes(scenario, cfg.env_kwargs), hp=cfg.hyperparameters,
                             d_min_over_l=unit)  # fmt: skip
    else:
        model = make_ppo(env, seed=cfg.seed, tensorboard_log=tb, **cfg.hyperparameters)
    done = int(model.num_timesteps)
    remaining = max(0, cfg.timesteps - done)
    callback = _make_callback(cfg, scenario, out, start, cfg.timesteps)
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=callback, reset_num_timesteps=loaded is None,
                    tb_log_name=cfg.algo, progress_bar=False)  # fmt: skip
    else:
        callback.init_callback(model)
        callback._on_training_start()
    final = callback.evaluate()  # always end on an evaluation of the final model
    callback._on_training_end()
    _save_model(model, out / "model.zip")
    write_json_atomic(out / "state.json", {"timesteps": int(model.num_timesteps)})
    env.close()
    from train.curves import plot_progress

    plot_progress(out / "progress.csv", out / "learning_curve.png", title=f"{cfg.algo} on {cfg.scenario_name}")
    best = json.loads((out / "best.json").read_text()) if (out / "best.json").is_file() else None
    return {"out": str(out), "timesteps": int(model.num_timesteps), "wall_s": time.time() - start,
            "final": final, "best": best}  # fmt: skip


# --- command line --------------------------------------------------------------------------------


def add_train_args(p: argparse.ArgumentParser) -> None:
    from coisac_env.cli import add_scenario_args

    add_scenario_args(p)
    p.add_argument("--algo", choices=(*ALGOS, "ppo-lag"), default="ppo",
                   help="ppo (single agent), mappo (shared UAV policy) or ppo-lag (ppo, PPO-Lagrangian on the MI "
                        "budget: agents/lagrangian.py)")  # fmt: skip
    p.add_argument("--lag-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="PPO-Lagrangian dual option: lambda_init, lr, update_episodes, margin, lambda_max")  # fmt: skip
    p.add_argument("--arch", choices=("mlp", "set"), default="mlp",
                   help="mlp (fixed K, M) or set (one policy for any K, M, N: agents/set_policy.py)")  # fmt: skip
    p.add_argument("--timesteps", type=int, default=50_000, help="total env steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, metavar="runs/NAME", help="run folder")
    p.add_argument("--n-envs", type=int, default=8, help="parallel envs")
    p.add_argument("--eval-every", type=int, default=10_000, help="env steps between evaluations (0: at the end)")
    p.add_argument("--eval-episodes", type=int, default=1, help="deterministic episodes per evaluation")
    p.add_argument("--checkpoint-every", type=int, default=50_000, help="env steps between checkpoints (0: none)")
    p.add_argument("--hp", action="append", default=[], metavar="KEY=VALUE",
                   help="PPO hyperparameter override (JSON value), e.g. learning_rate=1e-4; repeatable")  # fmt: skip
    p.add_argument("--env-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="env constructor option (JSON value); repeatable")  # fmt: skip
    p.add_argument("--reference", default="", metavar="PLAN.json",
                   help="plan (e.g. AO-SCA's) whose sum rate progress.csv's ratio divides by")  # fmt: skip
    p.add_argument("--max-minutes", type=float, default=0.0, help="stop after this much wall time (0: no limit)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its newest checkpoint")
    p.add_argument("--trust-model", action="store_true",
                   help="DANGEROUS: with --resume, load the checkpoint with SB3's unpickling loader, which runs any "
                        "code in the file (only for files you made; default: weights only)")  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="coisac train", description=__doc__.splitlines()[0])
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
        env_kwargs=parse_pairs(args.env_opt, "--env-opt"), reference_plan=args.reference,
        max_minutes=args.max_minutes, lagrangian=lag, arch=getattr(args, "arch", "mlp"),
    )  # fmt: skip


def main(args: argparse.Namespace | Sequence[str] | None = None) -> dict[str, Any]:
    """Train from parsed arguments or CLI words; prints a short summary and returns it."""
    if not isinstance(args, argparse.Namespace):
        args = build_parser().parse_args(args)
    result = train(config_from_args(args), resume=args.resume, trust_model=getattr(args, "trust_model", False))
    f = result["final"]
    ratio = f" = {100 * f['ratio']:.1f}% of the reference" if f.get("ratio") else ""
    print(f"trained {result['timesteps']} steps in {result['wall_s']:.0f} s -> {result['out']}")
    print(f"final: sum rate {f['sum_rate']:.2f}{ratio}, radar MI {f['radar_mi']:.2f} (budget {f['mi_min']:g}), "
          f"budget {'met' if f['budget_met'] else 'MISSED'}, violations {f['violations']:g}")  # fmt: skip
    return result
