"""``coisac benchmark``: a fixed suite of scenarios x policies x seeds, with confidence intervals.

The suite (:data:`SUITES`) is a list of :class:`Case`: a scenario (preset + overrides) and, for
a random case, the seeds of its held-out test scenarios and of distinct validation scenarios:
layouts of the scenario with the BSs moved, or (``draw="missions"``, the ``transfer`` suite)
the set policy's random missions of any K and M. Every case is run by two kinds of *task*:

* ``reference``: the strong oracle (:class:`agents.aosca.AOSCAPolicy`, the global search +
  AO-SCA, level ``search``), the quick upper bound (:func:`eval.main.quick_bound`) and the
  heuristics (``greedy``, ``ascent``, ``ascent+portfolio``, ``straight``) on each test
  scenario. They are deterministic: one run.
* ``train``: one learned policy (``ppo``, ``mappo``, ... any ``coisac train --algo``) trained with
  one seed (:func:`train.main.train`, run folder ``DIR/runs/<case>/<algo>-s<seed>``), one model
  selected, then rolled out on each test scenario. The set policies asked for (:data:`SET_EPISODES`)
  share one training per seed (``DIR/runs/<case>/<their names joined by _>-s<seed>``, e.g.
  ``set_set+fallback-s0``): they differ only in how the trained model's episodes are played, and
  each selects its model with its own episodes (on a fixed-scenario case: on the case's scenario,
  as the training's own evaluations do for the rule alone). The training time is the shared
  run's, in each of their rows.

Model selection never looks at the test scenarios. On a fixed-scenario case the policy is
deterministic and the scenario is the one it trained on, so the model is the one training's own
evaluation kept (``best_model.zip``: the best sum rate meeting the budget with no violation,
else the final ``model.zip``). On a random-layout case both candidates are scored on the
validation layouts (seeds disjoint from the test seeds, checked) and the better one is tested.

Every figure comes from :meth:`coisac_env.plan.Plan.evaluate` on the episode plan (saved under
``DIR/plans/``). Per (case, policy, seed) the test scenarios are averaged; per (case, policy)
the seeds give the mean and a 95 % confidence interval (Student t, ``n - 1`` degrees of
freedom; none for a single seed or a deterministic policy) of the sum rate, of its share of the
oracle's plan (``oracle_share``: the strongest plan known for that scenario) and of the upper
bound (``bound_share``: no feasible plan exceeds 100 %), the share of episodes meeting the MI
budget, the mean count of other violations, the decision time per slot and the training time,
and the lowest share of any one episode (``oracle_share_min``: the per-scenario targets' figure).

Tasks are cached by content (``DIR/tasks/<key>.json``, key = sha256 of the task and of the
code, see :func:`code_version`), written atomically, so a killed benchmark resumes where it
stopped and a rerun with more seeds only trains the new ones (another set of set policies is
another shared training, in its own folder).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coisac_env.errors import InputError
from coisac_env.plan import Plan, write_json_atomic, write_plan
from coisac_env.scenario import Scenario, get_scenario
from eval.benchmark_report import (  # the tables and figures: outside code_version (they change no task)
    RUN_FIELDS,
    SUMMARY_FIELDS,
    aggregate,
    confidence_interval,
    format_table,
    write_results,
)

__all__ = [
    "Case",
    "SUITES",
    "BenchmarkConfig",
    "run_benchmark",
    "BenchmarkError",
    "run_task",
    "aggregate",
    "format_table",
    "code_version",
    "confidence_interval",
    "SUMMARY_FIELDS",
    "RUN_FIELDS",
]

REFERENCE_POLICIES = ("aosca", "greedy", "ascent", "ascent+portfolio", "straight")
#: A learned policy named ``ALGO+bc`` is pretrained by behaviour cloning on the case's oracle
#: plan (``coisac train --pretrain``, :mod:`agents.bc`) before the same PPO training.
BC_SUFFIX = "+bc"
#: The transferable policy: ``--arch set --env-opt prior=ascent`` trained on randomized K, M, BS
#: layouts and budgets around the case's scenario (:data:`SET_ENV`), then tested on the case's
#: scenarios like the others (docs/learning.md, top section).
SET_POLICY = "set"
SET_ENV: dict[str, Any] = {"randomize": {"k": [2, 3, 4], "m": [2, 3, 4]}, "prior": "ascent", "mi_shield": True}
#: The same training as ``set``; its model flies the rule portfolio in validation and test
#: episodes (``prior_portfolio=true``: the best of its prior's rule and seven variants per
#: mission, :data:`agents.set_policy.PORTFOLIO`).
SET_PORTFOLIO_POLICY = "set+portfolio"
#: The same, and each rule also with the prior alone (``prior_fallback=true``): the best of 16.
SET_FALLBACK_POLICY = "set+fallback"
#: set policy -> the options of its model's episodes (one training serves them all; each
#: option set either way, whatever ``--env-opt`` gave the run).
SET_EPISODES: dict[str, dict[str, Any]] = {
    SET_POLICY: {"prior_portfolio": False, "prior_fallback": False},
    SET_PORTFOLIO_POLICY: {"prior_portfolio": True, "prior_fallback": False},
    SET_FALLBACK_POLICY: {"prior_portfolio": True, "prior_fallback": True},
}
SET_POLICIES = tuple(SET_EPISODES)
#: what a case's random scenarios are (:attr:`Case.draw`)
DRAWS = ("layouts", "missions")


@dataclass(frozen=True)
class Case:
    """One scenario of the suite.

    Attributes:
        name: the case's label (a plain file name: it names folders).
        scenario: a preset name.
        overrides: scenario fields set on top of the preset (``mi_min_bits``, ...).
        test_layouts: seeds of held-out random scenarios (see ``draw``); empty: the scenario itself
            is the test.
        validation_layouts: seeds of the scenarios used for model selection (disjoint from
            ``test_layouts``).
        spread_m: the layouts' jitter of starts, ends and BSs, metres.
        train_env: env options of training (``randomize`` for the random-layout case).
        draw: ``"layouts"``: :func:`eval.scenarios.random_scenario` around the scenario, BSs moved
            too; ``"missions"``: :meth:`agents.set_policy.ScenarioSampler.draw_seeded` around it
            (K and M in {2, 3, 4}, BS layouts, lanes, budgets in ``mission_mi_bits``: what
            ``bench.set_oracles`` and ``bench.set_heldout`` draw), which only the set policies can fly.
        mission_mi_bits: (low, high) of the missions' MI budgets, bits.
    """

    name: str
    scenario: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    test_layouts: tuple[int, ...] = ()
    validation_layouts: tuple[int, ...] = ()
    spread_m: float = 50.0
    train_env: Mapping[str, Any] = field(default_factory=dict)
    draw: str = "layouts"
    mission_mi_bits: tuple[float, float] = (40.0, 120.0)

    def __post_init__(self) -> None:
        from agents.registry import check_label

        check_label(self.name, "case")
        if self.draw not in DRAWS:
            raise InputError(f"case {self.name}: draw: expected one of {', '.join(DRAWS)}, got {self.draw!r}")
        lo, hi = self.mission_mi_bits
        if not (0 <= lo <= hi < math.inf):
            raise InputError(
                f"case {self.name}: mission_mi_bits: expected 0 <= low <= high, got {self.mission_mi_bits!r}"
            )
        clash = set(self.test_layouts) & set(self.validation_layouts)
        if clash:
            raise InputError(f"case {self.name}: validation layouts {sorted(clash)} are also test layouts")
        if self.test_layouts and not self.validation_layouts:
            raise InputError(f"case {self.name}: random test layouts need validation layouts for model selection")

    def base(self) -> Scenario:
        return get_scenario(self.scenario, **dict(self.overrides))

    def _layouts(self, seeds: Sequence[int]) -> dict[str, Scenario]:
        base = self.base()
        if self.draw == "missions":
            from agents.set_policy import ScenarioSampler

            sampler = ScenarioSampler(base, mi_range=tuple(self.mission_mi_bits))
            return {f"mission-{s}": sampler.draw_seeded(s) for s in seeds}
        from eval.scenarios import random_scenario

        return {f"layout-{s}": random_scenario(base, s, spread_m=self.spread_m, bs=True) for s in seeds}

    def test_scenarios(self) -> dict[str, Scenario]:
        """label -> test scenario."""
        return self._layouts(self.test_layouts) if self.test_layouts else {self.name: self.base()}

    def validation_scenarios(self) -> dict[str, Scenario]:
        """label -> validation scenario (empty for a fixed-scenario case)."""
        return self._layouts(self.validation_layouts)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.update(overrides=dict(self.overrides), train_env=dict(self.train_env))
        d.update(test_layouts=list(self.test_layouts), validation_layouts=list(self.validation_layouts))
        d.update(mission_mi_bits=list(self.mission_mi_bits))
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Case:
        d = dict(data)
        d["test_layouts"] = tuple(d.get("test_layouts", ()))
        d["validation_layouts"] = tuple(d.get("validation_layouts", ()))
        if "mission_mi_bits" in d:
            d["mission_mi_bits"] = tuple(d["mission_mi_bits"])
        return cls(**d)


#: The tight-budget case (issue 14): paper-2 at R^MI_min = 150 bits, where the shield decides.
TIGHT = Case("tight", "paper-2", {"mi_min_bits": 150.0})


def _paper_suite() -> tuple[Case, ...]:
    from coisac_env.scenario import PRESETS

    cases = [
        Case("paper-1-r60", "paper-1", {"mi_min_bits": 60.0}),
        Case("paper-1-r100", "paper-1", {"mi_min_bits": 100.0}),
        Case("paper-2-r60", "paper-2", {"mi_min_bits": 60.0}),
        Case("paper-2-r100", "paper-2", {"mi_min_bits": 100.0}),
    ]
    # the K = 2 and K = 4 presets (issue 11) when this build has them
    for k in (2, 4):
        name = next((n for n, sc in PRESETS.items() if sc.num_uavs == k), None)
        if name is not None:
            cases.append(Case(f"{name}-r100", name, {"mi_min_bits": 100.0}))
    cases.append(
        Case("random-bs", "paper-1", {"mi_min_bits": 60.0}, test_layouts=tuple(range(100, 110)),
             validation_layouts=tuple(range(200, 205)), train_env={"randomize": True})
    )  # fmt: skip
    cases.append(TIGHT)
    return tuple(cases)


def _transfer_suite() -> tuple[Case, ...]:
    """The set policy's held-out missions (issue 14's target: >= 90 % of the oracle on each): the
    20 of ``bench.set_heldout`` (seeds HELDOUT_SEED0 .. + 19), selection on 5 others above them."""
    from agents.set_policy import HELDOUT_SEED0

    return (
        Case("heldout-missions", "paper-1", test_layouts=tuple(range(HELDOUT_SEED0, HELDOUT_SEED0 + 20)),
             validation_layouts=tuple(range(HELDOUT_SEED0 + 100, HELDOUT_SEED0 + 105)), draw="missions"),
    )  # fmt: skip


#: suite name -> its cases (built on first use, so the presets are those of this build).
SUITES: dict[str, Callable[[], tuple[Case, ...]]] = {
    "paper": _paper_suite,
    "transfer": _transfer_suite,
    "quick": lambda: (Case("paper-1-r60", "paper-1", {"mi_min_bits": 60.0}),),
    "tight": lambda: (TIGHT,),
}


@dataclass
class BenchmarkConfig:
    """Everything a benchmark depends on (saved as ``DIR/benchmark.json``'s ``config``).

    Attributes:
        suite: a key of :data:`SUITES`.
        cases: case names to keep (empty: all of the suite).
        policies: learned algorithms (``coisac train --algo`` names), trained per case and seed;
            ``ALGO+bc``: pretrained on the case's oracle plan first (:data:`BC_SUFFIX`); ``set``:
            the transferable set policy over the ascent prior (:data:`SET_POLICY`);
            ``set+portfolio``: the same, flying its rule portfolio (:data:`SET_PORTFOLIO_POLICY`);
            ``set+fallback``: and each rule with the prior alone too (:data:`SET_FALLBACK_POLICY`).
            Only set policies fly a ``draw="missions"`` case.
        seeds: training seeds ``0 .. seeds - 1`` (>= 5 for the issue's confidence intervals).
        timesteps: env steps per training run.
        max_minutes: wall-time cap per training run (0: none).
        n_envs: parallel envs per training run.
        search: the oracle's search level (``none``, ``fast``, ``full``).
        env_kwargs: env options of every training run (``mi_shield``, ...), under the case's.
        hyperparameters: PPO hyperparameters (``--hp``).
    """

    suite: str = "paper"
    cases: tuple[str, ...] = ()
    policies: tuple[str, ...] = ("ppo", "mappo")
    seeds: int = 5
    timesteps: int = 150_000
    max_minutes: float = 0.0
    n_envs: int = 8
    search: str = "fast"
    env_kwargs: Mapping[str, Any] = field(default_factory=lambda: {"mi_shield": True})
    hyperparameters: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from agents.model_file import ALGOS

        if self.suite not in SUITES:
            raise InputError(f"--suite: expected one of {', '.join(SUITES)}, got {self.suite!r}")
        from train.main import check_counts, check_minutes

        check_counts(self, (("seeds", 1), ("timesteps", 1), ("n_envs", 1)))
        check_minutes(self.max_minutes)
        bad = [p for p in self.policies if p.removesuffix(BC_SUFFIX) not in ALGOS and p not in SET_POLICIES]
        if bad or len(set(self.policies)) != len(self.policies):
            raise InputError(f"--policies: expected distinct names among {', '.join(ALGOS)} (each also as NAME+bc) "
                             f"and {', '.join(SET_POLICIES)}, got {list(self.policies)}")  # fmt: skip
        if self.search not in ("none", "fast", "full"):
            raise InputError(f"--search: expected none, fast or full, got {self.search!r}")
        known = [c.name for c in SUITES[self.suite]()]
        unknown = [c for c in self.cases if c not in known]
        if unknown:
            raise InputError(f"--cases: {unknown} not in suite {self.suite} ({', '.join(known)})")
        fixed = [p for p in self.policies if p not in SET_POLICIES]
        varied = [c.name for c in self.suite_cases() if c.draw == "missions"]
        if fixed and varied:
            raise InputError(f"--policies: {', '.join(fixed)} cannot fly case {varied[0]} (its K and M vary): "
                             f"only {', '.join(SET_POLICIES)}")  # fmt: skip

    def suite_cases(self) -> tuple[Case, ...]:
        cases = SUITES[self.suite]()
        return tuple(c for c in cases if not self.cases or c.name in self.cases)


# --- tasks -------------------------------------------------------------------------------
def code_version() -> str:
    """sha256 over the sources a task's numbers depend on (physics, optimizer, agents, training,
    this module): an edit there re-runs the tasks instead of reusing stale records. The tables
    and figures (:mod:`eval.benchmark_report`) are outside it: they are made again from the
    cached records at every run."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    files = [p for pkg in ("coisac_env", "optimizer", "agents", "train") for p in sorted((root / pkg).rglob("*.py"))]
    for path in [*files, Path(__file__).resolve()]:
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def task_key(task: Mapping[str, Any], code: str) -> str:
    text = json.dumps({"task": task, "code": code}, sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _episode(policy: Any, label: str, sc: Scenario) -> tuple[dict[str, Any], Plan]:
    """One deterministic episode of ``policy`` on ``sc``: its figures and its plan."""
    from agents.rollout import run_episode

    plan, seconds = run_episode(policy, sc, 0)
    ev = plan.evaluate()
    row = {
        "scenario": label,
        "sum_rate": ev.sum_rate if math.isfinite(ev.sum_rate) else None,
        "radar_mi": ev.radar_mi if math.isfinite(ev.radar_mi) else None,
        "mi_min": sc.mi_min_bits,
        "budget_met": not any(v.constraint == "radar_mi" for v in ev.violations),
        "violations": sum(1 for v in ev.violations if v.constraint != "radar_mi"),
        "feasible": bool(ev.feasible),
        "decision_ms_per_slot": 1e3 * seconds / sc.num_slots,
    }
    return row, plan


def _reference_task(case: Case, search: str, out: Path) -> dict[str, Any]:
    from agents.aosca import AOSCAPolicy
    from agents.registry import make_policy
    from eval.main import quick_bound

    oracle = AOSCAPolicy(name="aosca", options={"search": search}, cache_dir=out / "cache" / "aosca")
    heuristics = [make_policy(name)[1] for name in REFERENCE_POLICIES if name != "aosca"]
    rows, plans = [], {}
    for label, sc in case.test_scenarios().items():
        bound = quick_bound(sc)
        for policy in (oracle, *heuristics):
            row, plan = _episode(policy, label, sc)
            rows.append({"policy": policy.name, "bound": bound, **row})
            plans[f"{case.name}/{label}/{policy.name}"] = plan.to_dict()
    return {"rows": rows, "plans": plans}


def _score(policy: Any, scenarios: Mapping[str, Scenario]) -> tuple[float, float]:
    """(share of episodes feasible, mean sum rate) of ``policy`` on ``scenarios``: the selection key."""
    rows = [_episode(policy, label, sc)[0] for label, sc in scenarios.items()]
    feasible = float(np.mean([r["feasible"] for r in rows]))
    return feasible, float(np.mean([r["sum_rate"] if r["sum_rate"] is not None else -np.inf for r in rows]))


def _train_task(case: Case, task: Mapping[str, Any], out: Path) -> dict[str, Any]:
    """Train one learned policy (or, with ``labels``, the set policies' one shared training) with
    one seed, select each label's model and test it; ``selection`` records each label's scores."""
    from agents.registry import load_learned
    from train.main import TrainConfig, train

    seed = int(task["seed"])
    # the set policies share one run: the same training, their model's episodes played differently
    is_set = "labels" in task
    labels = list(task["labels"]) if is_set else [task["algo"]]
    algo = "ppo" if is_set else task["algo"].removesuffix(BC_SUFFIX)
    run_dir = out / "runs" / case.name / f"{'_'.join(labels) if is_set else task['algo']}-s{seed}"
    pretrain = []
    if task["algo"].endswith(BC_SUFFIX):  # the oracle's plan of the training scenario (cached by the reference task)
        from agents.aosca import AOSCAPolicy

        oracle = AOSCAPolicy(name="aosca", options={"search": task["search"]}, cache_dir=out / "cache" / "aosca")
        oracle.plan(case.base())
        pretrain = [str(oracle.cache_path(case.base()))]
    # the set policy draws its own missions (K, M, layouts, budgets): the case's training options are the mlp's
    env_kwargs = {**task["env_kwargs"], **SET_ENV} if is_set else {**task["env_kwargs"], **case.train_env}
    cfg = TrainConfig(
        scenario=case.base().to_dict(), scenario_name=case.scenario, algo=algo, timesteps=int(task["timesteps"]),
        seed=seed, out=str(run_dir), n_envs=int(task["n_envs"]),
        eval_every=max(int(task["timesteps"]) // 10, 1), checkpoint_every=0,
        hyperparameters=dict(task["hyperparameters"]), env_kwargs=env_kwargs,
        max_minutes=float(task["max_minutes"]), pretrain=pretrain, arch="set" if is_set else "mlp",
    )  # fmt: skip
    t0 = time.perf_counter()
    train(cfg)
    wall = time.perf_counter() - t0
    candidates = [p for p in (run_dir / "best_model.zip", run_dir / "model.zip") if p.is_file()]
    if not candidates:
        raise RuntimeError(f"training wrote no model in {run_dir}")
    validation = case.validation_scenarios()
    rows, plans, selection = [], {}, {}
    for label in labels:

        def load(path: Path, label: str = label) -> Any:
            policy = load_learned(label, path)
            policy.env_kwargs.update(SET_EPISODES.get(label, {}))  # how this label plays the model's episodes
            return policy

        chosen, scores = candidates[0], {}
        # a fixed case: the training's own evaluation chose best_model.zip flying the rule alone; a set
        # policy that plays its episodes otherwise chooses on the case's scenario its own way
        judge = validation or ({case.name: case.base()} if is_set and label != SET_POLICY else {})
        if judge and len(candidates) > 1:
            for path in candidates:
                scores[path.name] = _score(load(path), judge)
            chosen = max(candidates, key=lambda p: scores[p.name])
        selection[label] = {k: list(v) for k, v in scores.items()}
        policy = load(chosen)
        for name, sc in case.test_scenarios().items():
            row, plan = _episode(policy, name, sc)
            rows.append({"policy": label, "seed": seed, "train_wall_s": wall, "model": str(chosen.relative_to(out)),
                         **row})  # fmt: skip
            plans[f"{case.name}/{name}/{label}-s{seed}"] = plan.to_dict()
    return {"rows": rows, "plans": plans, "selection": selection}


def run_task(task: Mapping[str, Any], out: str) -> dict[str, Any]:
    """Run one task (see the module docstring) and return its record (numbers and plan dicts);
    ``out`` is the benchmark folder (run folders and the oracle cache go there)."""
    case = Case.from_dict(task["case"])
    t0 = time.perf_counter()
    if task["kind"] == "reference":
        record = _reference_task(case, task["search"], Path(out))
    elif task["kind"] == "train":
        record = _train_task(case, task, Path(out))
    else:
        raise InputError(f"task kind: expected reference or train, got {task['kind']!r}")
    return {"task": dict(task), "seconds": time.perf_counter() - t0, **record}


def make_tasks(cfg: BenchmarkConfig) -> list[dict[str, Any]]:
    """The reference task of every case, then its training tasks (policy x seed; the set policies
    one task per seed, ``labels`` naming them)."""
    tasks: list[dict[str, Any]] = []
    for case in cfg.suite_cases():
        tasks.append({"kind": "reference", "case": case.to_dict(), "search": cfg.search})
    runs: list[tuple[str, dict[str, Any]]] = []
    set_labels = [p for p in SET_POLICIES if p in cfg.policies]  # one order: the same task whatever --policies says
    first_set = next((p for p in cfg.policies if p in SET_POLICIES), None)
    for p in cfg.policies:
        if p not in SET_POLICIES:
            runs.append((p, {}))
        elif p == first_set:  # one training for all the set policies, at the first one's place
            runs.append((SET_POLICY, {"labels": set_labels}))
    for case in cfg.suite_cases():
        for algo, extra in runs:
            for seed in range(cfg.seeds):
                tasks.append({
                    "kind": "train", "case": case.to_dict(), "algo": algo, "seed": seed, "timesteps": cfg.timesteps,
                    "max_minutes": cfg.max_minutes, "n_envs": cfg.n_envs, "env_kwargs": dict(cfg.env_kwargs),
                    "hyperparameters": dict(cfg.hyperparameters), "search": cfg.search, **extra,
                })  # fmt: skip
    return tasks


def _task_name(task: Mapping[str, Any]) -> str:
    """What a task runs, for messages: ``reference``, the algorithm, or the set policies it trains for."""
    return ",".join(task["labels"]) if "labels" in task else task.get("algo", "reference")


def _worker(data: Mapping[str, Any], key: str, code: str) -> dict[str, Any]:
    """One task in a pool worker or a Ray task (:func:`eval.sweep.run_tasks`); an exception
    becomes an ``error`` record, reported and not cached (a rerun tries the task again)."""
    try:
        return run_task(data["task"], data["out"])
    except Exception as exc:  # a crashed training run must not take the other tasks down
        return {"task": dict(data["task"]), "error": f"{type(exc).__name__}: {exc}"}


def _lost(data: Mapping[str, Any], key: str, code: str, exc: BaseException) -> dict[str, Any]:
    return {"task": dict(data["task"]), "error": f"worker lost: {type(exc).__name__}: {exc}"}


def run_benchmark(
    cfg: BenchmarkConfig,
    out: str | Path,
    backend: str = "local",
    workers: int = 1,
    address: str | None = None,
    progress: bool = True,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Run (or resume) the benchmark in ``out``; write its tables and figure; return
    (summary rows, run rows)."""
    from eval.sweep import check_run_args, run_tasks

    workers, out = check_run_args(backend, workers, address, out)
    (out / "tasks").mkdir(parents=True, exist_ok=True)
    code = code_version()
    tasks = make_tasks(cfg)
    keys = [task_key(t, code) for t in tasks]
    records: dict[int, dict[str, Any]] = {}
    todo = []
    for i, key in enumerate(keys):
        path = out / "tasks" / f"{key}.json"
        if path.is_file():
            records[i] = json.loads(path.read_text())
        else:
            todo.append(i)
    from tqdm.auto import tqdm

    bar = tqdm(total=len(tasks), initial=len(records), desc="benchmark", unit="task", disable=not progress)
    items = [(keys[i], {"task": tasks[i], "out": str(out)}) for i in todo]
    index = {keys[i]: i for i in todo}
    errors = []
    try:
        for key, record in run_tasks(_worker, items, code, backend, workers, address, failed=_lost):
            i = index[key]
            bar.update(1)
            if "error" in record:
                errors.append(f"{tasks[i]['case']['name']} {_task_name(tasks[i])} "
                              f"seed {tasks[i].get('seed', '-')}: {record['error']}")  # fmt: skip
                continue
            for name, plan in record.pop("plans").items():
                write_plan(out / "plans" / f"{name}.json", Plan.from_dict(plan))
            write_json_atomic(out / "tasks" / f"{keys[i]}.json", record)
            records[i] = record
            t = tasks[i]
            bar.set_postfix_str(f"{t['case']['name']} {_task_name(t)}", refresh=False)
    finally:
        bar.close()
    summary, runs = aggregate([records[i] for i in sorted(records)])
    write_results(out, cfg, summary, runs)
    if errors:
        raise BenchmarkError(len(errors), errors)
    return summary, runs


class BenchmarkError(RuntimeError):
    """Some tasks failed (the others' results are written); ``messages`` says which and why."""

    def __init__(self, count: int, messages: list[str]) -> None:
        super().__init__(f"{count} task(s) failed: " + "; ".join(messages))
        self.messages = messages
