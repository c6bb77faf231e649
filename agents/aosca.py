"""The AO-SCA oracle as a policy: solve (or load) the optimizer's plan, replay it in the env.

:class:`AOSCAPolicy` is a plan policy (:class:`agents.base.PlanPolicy`): ``plan(scenario)``
runs :func:`optimizer.solve` for the scenario and returns its plan. Solves are cached on disk
as ``coisac-plan/1`` files named by a hash of (scenario, scheme, options with the search
level, every source file the plan depends on: :func:`optimizer_fingerprint`), so that a
comparison over many scenarios solves each one once; the cached file also keeps the solve's
wall time, status, iteration count and search level (``extra`` keys ``solve_time_s``,
``status``, ``iterations``, ``search``), which the comparison reports as the oracle's
decision time. ``optimizer.solve`` runs the global search (``fast``) unless the options say
``search: none``: the reference is the strongest plan the toolkit can find.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coisac_env.errors import InputError
from coisac_env.plan import Plan, read_plan, write_plan
from coisac_env.scenario import Scenario

__all__ = ["AOSCAPolicy", "cache_key", "DEFAULT_CACHE"]

#: Default cache folder (relative to the working directory; ``results/`` is git-ignored).
DEFAULT_CACHE = Path("results") / "cache" / "aosca"


#: What an optimizer plan depends on besides the optimizer itself (paths under the repo root):
#: the physics, the allocators and their compiled loops, plans, scenarios, start trajectories.
PLAN_SOURCES = (
    "coisac_env/physics",
    "coisac_env/allocation.py",
    "coisac_env/_allocation_kernels.py",
    "coisac_env/_kernel_calls.py",
    "coisac_env/plan.py",
    "coisac_env/scenario.py",
    "coisac_env/trajectories.py",
    "coisac_env/ascent.py",
    "coisac_env/_ascent_kernels.py",
)


def optimizer_fingerprint() -> str:
    """A hash of every source file an optimizer plan depends on.

    The optimizer package and :data:`PLAN_SOURCES` (the physics, the allocators, plans,
    scenarios, start trajectories). Part of the cache key, so that a changed optimizer or a
    physics edit never serves plans of the old code.
    """
    import optimizer

    pkg = Path(optimizer.__file__).parent
    root = pkg.parent
    files = sorted(pkg.rglob("*.py"))
    for rel in PLAN_SOURCES:
        path = root / rel
        files += sorted(path.rglob("*.py")) if path.is_dir() else [path] if path.is_file() else []
    digest = hashlib.sha256()
    for f in files:
        digest.update(f.relative_to(root).as_posix().encode())
        digest.update(f.read_bytes())
    return digest.hexdigest()[:16]


def cache_key(scenario: Scenario, scheme: str, options: Mapping[str, Any], fingerprint: str | None = None) -> str:
    """A stable hash (16 hex digits) of the scenario, the scheme, the solver options (the search
    level included, default ``fast``) and the code (:func:`optimizer_fingerprint` unless
    ``fingerprint`` is given)."""
    code = optimizer_fingerprint() if fingerprint is None else fingerprint
    opts = {"search": "fast", **dict(options)}
    blob = json.dumps({"scenario": scenario.to_dict(), "scheme": scheme, "options": opts, "code": code}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass
class AOSCAPolicy:
    """The optimizer's plan for each scenario, cached on disk.

    Attributes:
        name: label in tables and plan files.
        scheme: the optimizer's scheme (``proposed``, ``static``, ``uniform-power``,
            ``uniform-time``, ``best-server``).
        options: keyword options of :func:`optimizer.solve` (iteration caps, tolerances).
        cache_dir: where solved plans are kept (None: no cache).
        last_solve_time_s: wall time of the last plan's solve (the cached one's when loaded).
        last_status: the optimizer's status for the last plan.
    """

    name: str = "aosca"
    scheme: str = "proposed"
    options: dict[str, Any] = field(default_factory=dict)
    cache_dir: Path | str | None = DEFAULT_CACHE
    last_solve_time_s: float = 0.0
    last_status: str = ""

    def cache_path(self, scenario: Scenario) -> Path | None:
        if self.cache_dir is None:
            return None
        return Path(self.cache_dir) / f"{self.scheme}-{cache_key(scenario, self.scheme, self.options)}.json"

    def plan(self, scenario: Scenario) -> Plan:
        path = self.cache_path(scenario)
        if path is not None and path.is_file():
            try:
                plan = read_plan(path)
            except InputError:
                plan = None  # a damaged cache entry: solve again
            if plan is not None and plan.scenario == scenario:
                self.last_solve_time_s = float(plan.extra.get("solve_time_s", 0.0))
                self.last_status = str(plan.extra.get("status", ""))
                return self._named(plan)
        import optimizer

        start = time.perf_counter()
        result = optimizer.solve(scenario, scheme=self.scheme, **self.options)
        seconds = time.perf_counter() - start
        plan = result.plan
        self.last_solve_time_s = seconds
        self.last_status = str(getattr(result, "status", ""))
        if plan is None:
            best = getattr(result, "best_mi", float("nan"))
            raise InputError(
                f"{self.name}: the optimizer ({self.scheme}) found no plan meeting the MI budget "
                f"{scenario.mi_min_bits:g} bits (status {self.last_status}, best MI {best:.4g} bits)"
            )
        extra = {
            **plan.extra,
            "solve_time_s": seconds,
            "status": self.last_status,
            "iterations": len(getattr(result, "history", []) or []),
            "options": dict(self.options),
            "search": (getattr(result, "search", None) or {}).get("level", self.options.get("search", "none")),
        }
        plan = Plan(plan.scenario, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power,
                    plan.scheme, dict(plan.metrics), extra)  # fmt: skip
        if path is not None:
            write_plan(path, plan)
        return self._named(plan)

    def _named(self, plan: Plan) -> Plan:
        if plan.scheme == self.name:
            return plan
        return Plan(plan.scenario, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power,
                    self.name, dict(plan.metrics), dict(plan.extra))  # fmt: skip
