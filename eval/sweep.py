"""The sweep engine: optimizer runs over a grid of points, cached by content, on a process pool or Ray.

A *point* is one optimizer run, a plain dict (:class:`Point` validates and normalizes it)::

    {"scenario": "paper-1",                  # a preset name or a scenario / plan JSON file
     "set": {"p_comm_max_w": 18, "array.nx": 4},   # --set style scenario overrides
     "scheme": "proposed",                   # optimizer.SCHEMES
     "options": {"search": "none", "max_iter": 3},  # optimizer.solve options
     "seed": 0}                              # a replicate label (see below)

Cache. Its key is the sha256 of the canonical JSON of the point *as resolved*: the full
scenario dict after the overrides (so a preset or file edited later is a new point), the
scheme, the options with the search level made explicit (``fast`` by default, as
:func:`optimizer.solve`), the seed, and the code version :func:`code_version` (the hash of
the optimizer package and of :data:`agents.aosca.PLAN_SOURCES`, the physics included, plus
:data:`RECORD_VERSION`): a physics or optimizer edit invalidates every cached point. A
finished point is ``DIR/points/<key>.json`` (its record) next to ``DIR/points/<key>.plan.json``
(its ``coisac-plan/1`` file, absent when infeasible), both written atomically, the plan
first; a sweep that is killed and restarted skips every point whose record exists, so no
point is ever solved twice. Failed points (a solver exception) are records too
(``status = "error: ..."``), skipped on reruns unless ``retry_errors``.

Backends. ``local``: a process pool of ``workers`` processes (default: the usable cores;
``workers=1`` runs in this process); ``ray``: each point a ``ray.remote`` task, on the cluster
at ``address`` (``ray.init(address)``) or a local Ray instance with ``workers`` CPUs. Ray is
imported only then. Workers compute and return the record and the plan; the driver writes
the files, so a Ray cluster needs no shared disk. The solver is deterministic: both backends
give the same points (tested bitwise, timing fields aside).

Seeds. :func:`optimizer.solve` draws no random numbers, so points that differ only in
``seed`` hold the same numbers; the seed is part of the key so that replicate studies keep
one record per seed, and it is recorded in every row.

Every number in a record comes from :meth:`coisac_env.plan.Plan.evaluate` (the physics'
``evaluate``) on the plan :func:`optimizer.solve` returned; nothing here recomputes a rate or
an MI.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import io
import itertools
import json
import math
import os
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coisac_env.errors import InputError
from coisac_env.scenario import Scenario, load_scenario
from coisac_env.validate import show

__all__ = [
    "Point",
    "SweepResult",
    "run_sweep",
    "run_point",
    "run_tasks",
    "check_run_args",
    "expand_grid",
    "point_key",
    "code_version",
    "load_records",
    "write_tables",
    "BACKENDS",
    "COLUMNS",
    "RECORD_VERSION",
]

#: Backends of :func:`run_sweep`.
BACKENDS = ("local", "ray")

#: The layout of a point record; part of :func:`code_version` (a change re-runs the points).
RECORD_VERSION = "coisac-sweep-point/1"

#: Columns of ``points.csv`` after the grid keys (``figure`` first when a figure is named).
COLUMNS = (
    "scheme", "p_max_w", "mi_min_bits", "num_uavs", "radar_ref_gain", "sum_rate", "radar_mi", "feasible",
    "status", "seconds", "plan", "best_mi", "search", "max_iter", "seed", "key", "error",
)  # fmt: skip

#: Point keys that are not scenario fields.
_TOP = ("scenario", "scheme", "seed")
#: A grid key that sets both power budgets (as ``coisac optimize --p-max``).
P_MAX_KEY = "p_max_w"


def _option_names() -> frozenset[str]:
    from optimizer.ao import AOOptions
    from optimizer.blocks.trajectory import TrajectoryOptions

    ao = {f.name for f in dataclasses.fields(AOOptions)} - {"trajectory"}
    # init_plan: a plan file, the solve's extra start (paper_figures' warm starts)
    return frozenset(ao | {f.name for f in dataclasses.fields(TrajectoryOptions)} | {"search", "init_plan"})


def _canonical(value: Any) -> Any:
    """JSON-ready, order-independent form of a value (tuples as lists, mapping keys sorted)."""
    if isinstance(value, Mapping):
        return {str(k): _canonical(value[k]) for k in sorted(value, key=str)}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"sweep: non-finite value {value!r}")
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    raise InputError(f"sweep: cannot use {show(value)} in a point (JSON values only)")


@dataclass(frozen=True)
class Point:
    """One optimizer run of a sweep.

    Attributes:
        scenario: a preset name (``paper-1``, ...) or a scenario / plan JSON file.
        set: scenario overrides, ``--set`` style (``{"array.nx": 4}``); ``p_max_w`` sets
            ``p_comm_max_w`` and ``p_sense_max_w`` (W).
        scheme: one of :data:`optimizer.SCHEMES`.
        options: :func:`optimizer.solve` options (``search``, ``max_iter``, ...).
        seed: a replicate label (the solver is deterministic; see the module docstring).
        labels: free labels carried into the rows (e.g. ``figure``), not part of the key.
    """

    scenario: str = "paper-1"
    set: Mapping[str, Any] = field(default_factory=dict)
    scheme: str = "proposed"
    options: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    labels: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from optimizer import SCHEMES, SEARCH_LEVELS

        if not isinstance(self.scenario, str) or not self.scenario:
            raise InputError(f"scenario: expected a preset name or a file, got {show(self.scenario)}")
        if self.scheme not in SCHEMES:
            raise InputError(f"scheme: expected one of {', '.join(SCHEMES)}, got {show(self.scheme)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise InputError(f"seed: expected an integer, got {show(self.seed)}")
        for name in ("set", "options", "labels"):
            if not isinstance(getattr(self, name), Mapping):
                raise InputError(f"{name}: expected an object, got {show(getattr(self, name))}")
        unknown = set(self.options) - _option_names()
        if unknown:
            raise InputError(f"options: unknown optimizer option(s) {', '.join(sorted(map(str, unknown)))}")
        search = self.options.get("search", "fast")
        if search not in SEARCH_LEVELS:
            raise InputError(f"options.search: expected one of {', '.join(SEARCH_LEVELS)}, got {show(search)}")
        object.__setattr__(self, "set", _canonical(self.set))
        object.__setattr__(self, "options", _canonical({"search": "fast", **self.options}))
        object.__setattr__(self, "labels", _canonical(self.labels))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Point:
        """A point from its JSON form (the keys of the class; unknown keys are an error)."""
        if not isinstance(data, Mapping):
            raise InputError(f"point: expected an object, got {show(data)}")
        known = {f.name for f in dataclasses.fields(cls)}
        extra = set(data) - known
        if extra:
            raise InputError(f"point: unknown key(s) {', '.join(sorted(map(str, extra)))} (known: {', '.join(known)})")
        return cls(**dict(data))

    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "set": dict(self.set), "scheme": self.scheme,
                "options": dict(self.options), "seed": self.seed, "labels": dict(self.labels)}  # fmt: skip

    def resolve(self) -> Scenario:
        """The scenario of this point (the preset or file with the overrides applied)."""
        overrides = dict(self.set)
        if P_MAX_KEY in overrides:
            p = overrides.pop(P_MAX_KEY)
            overrides.setdefault("p_comm_max_w", p)
            overrides.setdefault("p_sense_max_w", p)
        sc = load_scenario(self.scenario)
        return sc.with_overrides(**overrides) if overrides else sc

    def identity(self, scenario: Scenario | None = None) -> dict[str, Any]:
        """What the cache key hashes (besides the code version): the resolved scenario,
        scheme, options (search level explicit) and seed."""
        sc = self.resolve() if scenario is None else scenario
        return {"scenario": _canonical(sc.to_dict()), "scheme": self.scheme, "options": dict(self.options),
                "seed": self.seed}  # fmt: skip


def code_version() -> str:
    """The code part of the cache key: :func:`agents.aosca.optimizer_fingerprint` (the
    optimizer and :data:`agents.aosca.PLAN_SOURCES`: physics, allocators, plans, scenarios,
    start trajectories) and :data:`RECORD_VERSION`.

    Computed once per process (for a given ``PLAN_SOURCES``): the code a process runs is the
    code it imported, so a file edited during a sweep does not change the version its
    points are filed under.
    """
    import agents.aosca as aosca

    return _code_version(tuple(aosca.PLAN_SOURCES))


@functools.lru_cache(maxsize=8)
def _code_version(_sources: tuple[str, ...]) -> str:
    from agents.aosca import optimizer_fingerprint

    return f"{optimizer_fingerprint()}/{RECORD_VERSION}"


def point_key(point: Point, code: str | None = None, scenario: Scenario | None = None) -> str:
    """The sha256 (hex) of the canonical JSON of the point's identity and the code version."""
    blob = {**point.identity(scenario), "code": code_version() if code is None else code}
    text = json.dumps(blob, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def expand_grid(
    grid: Mapping[str, Sequence[Any]],
    base: Mapping[str, Any] | None = None,
    labels: Mapping[str, Any] | None = None,
) -> list[Point]:
    """The cartesian product of ``grid`` (in key order, last key fastest) on top of ``base``.

    Args:
        grid: key -> values. ``scenario``, ``scheme``, ``seed`` set those fields; an
            optimizer option name (``search``, ``max_iter``, ...) sets an option; any other key
            is a scenario override (``p_max_w``, ``mi_min_bits``, ``array.nx``, ...).
        base: a point dict the grid values are applied to (its ``set`` and ``options``
            merged).
        labels: labels for every point (the grid values are added as ``grid.<key>``).

    Returns:
        One :class:`Point` per combination; the grid values are also kept in
        ``labels["grid"]`` for the output tables.
    """
    base = dict(base or {})
    opts_names = _option_names()
    keys = list(grid)
    for k in keys:
        vals = grid[k]
        if isinstance(vals, (str, bytes)) or not isinstance(vals, Sequence) or not len(vals):
            raise InputError(f"grid {k!r}: expected a non-empty list of values, got {show(vals)}")
    points = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        top = {k: v for k, v in base.items() if k in _TOP}
        sets, opts = dict(base.get("set", {})), dict(base.get("options", {}))
        for k, v in zip(keys, combo, strict=True):
            if k in _TOP:
                top[k] = v
            elif k in opts_names:
                opts[k] = v
            else:
                sets[k] = v
        lab = {**dict(base.get("labels", {})), **dict(labels or {}), "grid": dict(zip(keys, combo, strict=True))}
        points.append(Point(**top, set=sets, options=opts, labels=lab))
    return points


def _finite_or_none(value: Any) -> float | None:
    """A finite float, or None (a missing or non-finite number: an empty cell)."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _error_text(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())[:500]


def run_point(point_data: Mapping[str, Any], key: str, code: str) -> dict[str, Any]:
    """Solve one point and judge its plan with the physics: ``{"record": ..., "plan": dict | None}``.

    Runs in a worker (a pool process, a Ray task or this process). ``code`` is the driver's
    :func:`code_version`: a worker whose code differs (an out-of-date cluster node) returns
    an error record instead of a plan of other code. A solver exception is recorded as the
    status ``error: <type>`` with its message in ``error``; never raised.
    """
    from coisac_env.plan import Plan

    point = Point.from_dict(point_data)
    t0 = time.perf_counter()
    plan_dict, ev, status, error, best_mi, search_rate = None, None, "", "", float("nan"), None
    try:
        mine = code_version()
        if mine != code:
            raise RuntimeError(f"worker code version {mine} differs from the driver's {code}")
        sc = point.resolve()
        from optimizer import solve

        opts = dict(point.options)
        res = solve(sc, point.scheme, search=opts.pop("search"), **opts)
        status, best_mi = res.status, float(res.best_mi)
        search_rate = res.search.get("sum_rate") if res.search else None
        if res.plan is not None:
            plan_dict = res.plan.with_metrics().to_dict()
            plan = Plan.from_dict(plan_dict)  # what the file will hold, judged again
            ev = plan.evaluate()
    except Exception as exc:  # a failed point is a row, never the end of the sweep
        status, error = f"error: {type(exc).__name__}", _error_text(exc)
        if os.environ.get("COISAC_SWEEP_TRACEBACK"):
            error += " | " + " ".join(traceback.format_exc().split())[-1500:]
        plan_dict, ev = None, None
    seconds = time.perf_counter() - t0
    try:
        sc = point.resolve()
        scen = {"p_max_w": sc.p_comm_max_w, "p_sense_max_w": sc.p_sense_max_w, "mi_min_bits": sc.mi_min_bits,
                "num_uavs": sc.num_uavs, "radar_ref_gain": sc.radar_ref_gain}  # fmt: skip
    except InputError as exc:
        scen = {}
        status, error = status or "error: InputError", error or _error_text(exc)
    feasible = bool(ev is not None and ev.feasible)
    record = {
        "format": RECORD_VERSION,
        "key": key,
        "code": code,
        "point": point.to_dict(),
        "scheme": point.scheme,
        **scen,
        "sum_rate": _finite_or_none(ev.sum_rate) if ev is not None else None,
        "radar_mi": _finite_or_none(ev.radar_mi if ev is not None else best_mi),
        "best_mi": _finite_or_none(best_mi),
        "feasible": feasible,
        "status": status,
        "seconds": seconds,
        "search": point.options.get("search"),
        "max_iter": point.options.get("max_iter"),
        "seed": point.seed,
        "search_sum_rate": _finite_or_none(search_rate),
        "violations": [] if ev is None else [v.constraint for v in ev.violations][:20],
        "error": error,
    }
    return {"record": _canonical(record), "plan": plan_dict}


def _pool_worker_init() -> None:
    """Pool workers run one solve each, on one core: no forked search child beside them."""
    os.environ["COISAC_SEARCH_PROCESS"] = "0"


@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes:
        records: one record per point, in the order of the points (duplicates share one).
        keys: the cache key of each point.
        solved: how many points were solved now; cached: how many were found in the cache.
        seconds: wall time of the sweep.
    """

    records: list[dict[str, Any]]
    keys: list[str]
    solved: int
    cached: int
    seconds: float


def _record_path(out: Path, key: str) -> Path:
    return out / "points" / f"{key}.json"


def _plan_rel(key: str) -> str:
    return f"points/{key}.plan.json"


def _read_record(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None  # absent, or torn by a crash outside the atomic write: solve again
    return data if isinstance(data, dict) and data.get("format") == RECORD_VERSION else None


def _store(out: Path, key: str, result: Mapping[str, Any]) -> dict[str, Any]:
    """Write the plan (if any), then the record: the record's presence means "done"."""
    from coisac_env.plan import write_json_atomic

    record = dict(result["record"])
    if result.get("plan") is not None:
        write_json_atomic(out / _plan_rel(key), result["plan"])
        record["plan"] = _plan_rel(key)
    else:
        record["plan"] = ""
    write_json_atomic(_record_path(out, key), record)
    return record


def default_workers() -> int:
    """The usable cores (the process's CPU affinity where the OS tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def run_sweep(
    points: Sequence[Point],
    out: str | Path,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    retry_errors: bool = False,
    on_record: Callable[[dict[str, Any]], None] | None = None,
) -> SweepResult:
    """Run every point not yet in ``out``'s cache; return all their records.

    Args:
        points: the points (duplicates, by key, are solved once).
        out: the output folder (``points/`` is created inside).
        backend: ``local`` (process pool; ``workers=1``: this process) or ``ray``.
        workers: processes (local) or CPUs of a local Ray instance; default: usable cores.
        address: a Ray cluster address (``ray.init(address)``); None starts a local instance.
        progress: show a tqdm progress bar (on stderr).
        retry_errors: solve again points whose cached record is an error.
        on_record: called with each new record as it is stored.

    Returns:
        A :class:`SweepResult`.

    Raises:
        InputError: a bad backend, worker count or address; a point whose scenario does not
            resolve (checked before any solve); Ray not installed.
    """
    workers, out = check_run_args(backend, workers, address, out)
    t0 = time.perf_counter()
    code = code_version()
    keys = []
    for i, p in enumerate(points):
        try:
            keys.append(point_key(p, code))
        except InputError as exc:
            raise InputError(f"point {i + 1} ({p.scenario}, {p.scheme}, {dict(p.set)}): {exc}") from None
    (out / "points").mkdir(parents=True, exist_ok=True)
    done: dict[str, dict[str, Any]] = {}
    todo: dict[str, Point] = {}
    for key, p in zip(keys, points, strict=True):
        if key in done or key in todo:
            continue
        rec = _read_record(_record_path(out, key))
        if rec is not None and (rec.get("plan") == "" or (out / rec["plan"]).is_file()):
            if not (retry_errors and str(rec.get("status", "")).startswith("error")):
                done[key] = rec
                continue
        todo[key] = p
    cached = len(done)
    bar = _progress_bar(len(set(keys)), cached, progress)
    try:
        for key, result in _execute(todo, code, backend, workers, address):
            rec = _store(out, key, result)
            done[key] = rec
            bar.update(1)
            bar.set_postfix_str(f"{rec['scheme']} {rec['status']}", refresh=False)
            if on_record is not None:
                on_record(rec)
    finally:
        bar.close()
    return SweepResult([done[k] for k in keys], keys, len(todo), cached, time.perf_counter() - t0)


def _progress_bar(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="point", desc="sweep", disable=not enabled, dynamic_ncols=True)


def _execute(todo: Mapping[str, Point], code: str, backend: str, workers: int, address: str | None):
    """Yield (key, result) as the points finish (completion order)."""
    items = [(k, p.to_dict()) for k, p in todo.items()]
    yield from run_tasks(run_point, items, code, backend, workers, address, failed=_failed_point)


def _failed_point(data: Mapping[str, Any], key: str, code: str, exc: BaseException) -> dict[str, Any]:
    return {"record": _failed_record(data, key, code, exc), "plan": None}


def check_run_args(backend: str, workers: int | None, address: str | None, out: str | Path) -> tuple[int, Path]:
    """(workers, out folder) of a sweep or benchmark run after checking the backend, the worker
    count (None: the usable cores), the Ray address and the output folder; else InputError."""
    if backend not in BACKENDS:
        raise InputError(f"--backend: expected one of {', '.join(BACKENDS)}, got {show(backend)}")
    if workers is None:
        workers = default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"--workers: expected a positive integer, got {show(workers)}")
    if address is not None and backend != "ray":
        raise InputError("--address: only with --backend ray")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {show(str(out))} exists and is not a folder")
    return workers, out


def run_tasks(
    fn: Callable[[Any, str, str], Any],
    items: Sequence[tuple[str, Any]],
    code: str,
    backend: str = "local",
    workers: int = 1,
    address: str | None = None,
    failed: Callable[[Any, str, str, BaseException], Any] | None = None,
):
    """Run ``fn(data, key, code)`` for every ``(key, data)`` of ``items``; yield (key, result)
    as they finish. The executor under :func:`run_sweep` and ``coisac benchmark``.

    Args:
        fn: a module-level function (it is pickled to pool workers and Ray tasks).
        items: (key, data) pairs; data must be picklable.
        code: the code version, passed on to ``fn``.
        backend: ``local`` (``workers`` processes; 1: this process) or ``ray``.
        workers: processes, or CPUs of a local Ray instance.
        address: a Ray cluster address (None: a local instance).
        failed: on Ray, the result of a task whose worker or node was lost,
            ``failed(data, key, code, exc)`` (None: the exception propagates).
    """
    if not items:
        return
    if backend == "ray":
        yield from _execute_ray(fn, items, code, workers, address, failed)
    elif workers == 1 or len(items) == 1:
        for key, data in items:
            yield key, fn(data, key, code)
    else:
        yield from _execute_pool(fn, items, code, workers)


def _execute_pool(fn, items, code: str, workers: int):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # fork where it exists (as the optimizer's own search process): no re-import of the caller's
    # main module, and the compiled kernels are inherited; spawn elsewhere
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(items)), mp_context=ctx,
                             initializer=_pool_worker_init) as pool:  # fmt: skip
        futures = {pool.submit(fn, data, key, code): key for key, data in items}
        try:
            for fut in as_completed(futures):
                yield futures[fut], fut.result()
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise


def _import_ray():
    try:
        import ray
    except ImportError:
        raise InputError(
            "--backend ray: the ray package is not installed (pip install -e '.[ray]' or pip install 'ray[default]')"
        ) from None
    return ray


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A ``host:port`` (or ``ray://host:port``) address must accept a TCP connection within
    ``timeout_s``; Ray itself would retry for minutes. ``auto`` / ``local`` are left to Ray."""
    import socket

    if address in ("auto", "local"):
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise InputError(f"--address: expected host:port (or ray://host:port, auto), got {show(address)}")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise InputError(f"--address: cannot reach Ray at {show(address)} ({exc.strerror or exc})") from None


def _execute_ray(fn, items, code: str, workers: int, address: str | None, failed=None):
    ray = _import_ray()
    if address:
        _check_reachable(address)
    root = str(Path(__file__).resolve().parent.parent)
    env = {"COISAC_SEARCH_PROCESS": "0"}
    started = False
    if not ray.is_initialized():
        try:
            if address:
                import agents
                import coisac_env
                import eval as eval_pkg
                import optimizer
                import train

                # the cluster gets this code (the workers check its version against ours)
                mods = [coisac_env, optimizer, agents, train, eval_pkg]
                ray.init(address=address, runtime_env={"py_modules": mods, "env_vars": env},
                         log_to_driver=False)  # fmt: skip
            else:
                path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                         runtime_env={"env_vars": {**env, "PYTHONPATH": path}})  # fmt: skip
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise InputError(f"--address: cannot start or reach Ray at {show(address)}: {_error_text(exc)}") from None
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=1)(fn)
        refs = {task.remote(data, key, code): key for key, data in items}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                key = refs[ref]
                try:
                    result = ray.get(ref)
                except Exception as exc:  # a lost worker or node: the point is a failed row
                    if failed is None:
                        raise
                    result = failed(dict(items)[key], key, code, exc)
                yield key, result
    finally:
        if started:
            ray.shutdown()


def _failed_record(data: Mapping[str, Any], key: str, code: str, exc: BaseException) -> dict[str, Any]:
    point = Point.from_dict(data)
    return _canonical({"format": RECORD_VERSION, "key": key, "code": code, "point": point.to_dict(),
                       "scheme": point.scheme, "sum_rate": None, "radar_mi": None, "best_mi": None,
                       "feasible": False, "status": f"error: {type(exc).__name__}", "seconds": None,
                       "search": point.options.get("search"), "max_iter": point.options.get("max_iter"),
                       "seed": point.seed, "search_sum_rate": None, "violations": [],
                       "error": _error_text(exc)})  # fmt: skip


def load_records(out: str | Path) -> list[dict[str, Any]]:
    """Every point record cached in ``out/points`` (any order)."""
    folder = Path(out) / "points"
    recs = [_read_record(p) for p in sorted(folder.glob("*.json")) if not p.name.endswith(".plan.json")]
    return [r for r in recs if r is not None]


def table_rows(
    points: Sequence[Point], records: Sequence[Mapping[str, Any]], grid_keys: Iterable[str] = ()
) -> tuple[list[str], list[dict[str, Any]]]:
    """The rows of ``points.csv``: per point its labels (``figure`` first), grid values and
    :data:`COLUMNS`. Returns (columns, rows)."""
    grid_keys = list(grid_keys)
    label_keys = sorted({k for p in points for k in p.labels if k != "grid"})
    if "figure" in label_keys:
        label_keys.remove("figure")
        label_keys.insert(0, "figure")
    cols = label_keys + [k for k in grid_keys if k not in COLUMNS] + list(COLUMNS)
    rows = []
    for p, rec in zip(points, records, strict=True):
        row = {k: p.labels.get(k) for k in label_keys}
        row.update({k: p.labels.get("grid", {}).get(k) for k in grid_keys})
        row.update({k: rec.get(k) for k in COLUMNS})
        rows.append(row)
    return cols, rows


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, dict)):
        return json.dumps(value, sort_keys=True)
    return str(value)


def write_tables(out: str | Path, columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> tuple[Path, Path]:
    """``out/points.csv`` and ``out/points.json`` (a list of row objects), both atomically."""
    from coisac_env.plan import write_json_atomic, write_text_atomic

    out = Path(out)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    csv_path = write_text_atomic(out / "points.csv", buf.getvalue())
    json_path = write_json_atomic(out / "points.json", [{c: row.get(c) for c in columns} for row in rows])
    return Path(csv_path), Path(json_path)
