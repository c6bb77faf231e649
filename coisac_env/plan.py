"""Plan files (``coisac-plan/1``, MODEL.md): read, validate, write atomically, evaluate.

A plan is the exchange format between the optimizer, the environments, evaluation and users'
own tools: the scenario, the trajectory, delta and both power allocations.

>>> from coisac_env.plan import straight_plan
>>> from coisac_env.scenario import get_scenario
>>> plan = straight_plan(get_scenario("paper-1"))
>>> plan.trajectory.shape, plan.sensing_power.shape
((40, 3, 2), (40, 3, 7, 16))
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coisac_env.errors import InputError
from coisac_env.physics.metrics import Evaluation, evaluate
from coisac_env.scenario import Scenario

__all__ = [
    "FORMAT",
    "Plan",
    "read_plan",
    "write_plan",
    "write_json_atomic",
    "write_text_atomic",
    "straight_line_trajectory",
    "straight_plan",
]

FORMAT = "coisac-plan/1"


def _array(data: Mapping[str, Any], name: str, shape: tuple[int, ...], nonnegative: bool = False) -> np.ndarray:
    if name not in data:
        raise InputError(f"plan.{name}: missing")
    try:
        arr = np.asarray(data[name], dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"plan.{name}: expected a numeric array of shape {list(shape)}") from None
    if arr.shape != shape:
        raise InputError(f"plan.{name}: expected shape {list(shape)}, got {list(arr.shape)}")
    bad = ~np.isfinite(arr)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(f"plan.{name}{list(where)}: must be finite, got {float(arr[where])}")
    if nonnegative and (arr < 0).any():
        where = tuple(int(i) for i in np.argwhere(arr < 0)[0])
        raise InputError(f"plan.{name}{list(where)}: powers must be >= 0, got {float(arr[where])}")
    return arr


@dataclass(frozen=True)
class Plan:
    """A complete decision for one scenario.

    Attributes:
        scenario: the system the plan is for.
        trajectory: (N, K, 2) metres.
        delta: (N,) sensing fractions.
        comm_power: (N, M, K) eta^c, W.
        sensing_power: (N, M, Q, L) eta^s, W.
        scheme: who made it (``proposed``, a benchmark's or a policy's name).
        metrics: informative figures (written, never trusted on read).
        extra: other top-level keys, kept on a round trip.
    """

    scenario: Scenario
    trajectory: np.ndarray
    delta: np.ndarray
    comm_power: np.ndarray
    sensing_power: np.ndarray
    scheme: str = "custom"
    metrics: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        sc = self.scenario
        n, k, m = sc.num_slots, sc.num_uavs, sc.num_bs
        sensing = self.sensing_power
        if np.ndim(sensing) == 3 and np.shape(sensing)[-1] == sc.num_beams:  # accept (N, M, B) too
            sensing = np.reshape(sensing, (*np.shape(sensing)[:2], sc.codebook.q, sc.codebook.l))
        data = {
            "trajectory": self.trajectory,
            "delta": self.delta,
            "comm_power": self.comm_power,
            "sensing_power": sensing,
        }
        object.__setattr__(self, "trajectory", _array(data, "trajectory", (n, k, 2)))
        object.__setattr__(self, "delta", _array(data, "delta", (n,)))
        object.__setattr__(self, "comm_power", _array(data, "comm_power", (n, m, k), nonnegative=True))
        object.__setattr__(
            self,
            "sensing_power",
            _array(data, "sensing_power", (n, m, sc.codebook.q, sc.codebook.l), nonnegative=True),
        )

    def evaluate(self) -> Evaluation:
        """Metrics and violations of this plan (the physics' :func:`evaluate`)."""
        return evaluate(self.scenario, self.trajectory, self.delta, self.comm_power, self.sensing_power)

    def with_metrics(self) -> Plan:
        """A copy whose ``metrics`` are this plan's evaluation."""
        return Plan(
            self.scenario, self.trajectory, self.delta, self.comm_power, self.sensing_power,
            self.scheme, self.evaluate().to_dict(), dict(self.extra),
        )  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        out = {
            "format": FORMAT,
            "scheme": self.scheme,
            "scenario": self.scenario.to_dict(),
            "trajectory": self.trajectory.tolist(),
            "delta": self.delta.tolist(),
            "comm_power": self.comm_power.tolist(),
            "sensing_power": self.sensing_power.tolist(),
        }
        if self.metrics:
            out["metrics"] = self.metrics
        out.update({k: v for k, v in self.extra.items() if k not in out})
        return out

    @classmethod
    def from_dict(cls, data: Any) -> Plan:
        """Validate and build; raises :class:`InputError` naming the bad field."""
        if not isinstance(data, Mapping):
            raise InputError(f"plan: expected a JSON object, got {type(data).__name__}")
        fmt = data.get("format")
        if fmt != FORMAT:
            raise InputError(f"plan.format: expected {FORMAT!r}, got {fmt!r}")
        if "scenario" not in data:
            raise InputError("plan.scenario: missing")
        try:
            scenario = Scenario.from_dict(data["scenario"])
        except InputError as exc:
            raise InputError(f"plan.scenario.{exc}") from None
        except TypeError as exc:
            raise InputError(f"plan.scenario: {exc}") from None
        scheme = data.get("scheme", "custom")
        if not isinstance(scheme, str):
            raise InputError(f"plan.scheme: expected a string, got {scheme!r}")
        metrics = data.get("metrics", {})
        known = {"format", "scheme", "scenario", "trajectory", "delta", "comm_power", "sensing_power", "metrics"}
        for name in ("trajectory", "delta", "comm_power", "sensing_power"):
            if name not in data:
                raise InputError(f"plan.{name}: missing")
        return cls(
            scenario=scenario,
            trajectory=data.get("trajectory"),
            delta=data.get("delta"),
            comm_power=data.get("comm_power"),
            sensing_power=data.get("sensing_power"),
            scheme=scheme,
            metrics=metrics if isinstance(metrics, dict) else {},
            extra={k: v for k, v in data.items() if k not in known},
        )


def _nonfinite_at(value: Any, name: str, index: tuple[int, ...] = ()) -> str | None:
    """Where parsed JSON holds its first NaN or infinity, as an error message naming the field."""
    where = f"{name}{list(index)}" if index else name
    if isinstance(value, float):
        return None if math.isfinite(value) else f"{where}: must be finite, got {value}"
    if isinstance(value, list):
        for i, item in enumerate(value):
            found = _nonfinite_at(item, name, (*index, i))
            if found:
                return found
    elif isinstance(value, dict):
        for key, item in value.items():
            found = _nonfinite_at(item, f"{where}.{key}")
            if found:
                return found
    return None


def read_plan(path: str | Path) -> Plan:
    """Read and validate a plan file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"plan: {str(path)!r}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"plan: cannot read {str(path)!r} ({exc.__class__.__name__}: {exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"plan: {str(path)!r} is not valid JSON ({exc})") from None
    # NaN and Infinity are not JSON, but Python's parser accepts them: reject them, naming the field.
    problem = _nonfinite_at(data, "plan")
    if problem:
        raise InputError(problem)
    return Plan.from_dict(data)


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write text to ``path`` atomically: a temporary file in the same folder, then a rename.

    A failure (full disk, interrupt) leaves any previous file untouched and no half-written
    result.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_json_atomic(path: str | Path, data: Any, indent: int | None = 1) -> Path:
    """Write JSON to ``path`` atomically (:func:`write_text_atomic`).

    The JSON text is made before anything is written, so a value JSON cannot hold (NaN, an
    unknown type) fails with no file touched.
    """
    return write_text_atomic(path, json.dumps(data, indent=indent, allow_nan=False) + "\n")


def write_plan(path: str | Path, plan: Plan, with_metrics: bool = True) -> Path:
    """Write a plan atomically (with freshly computed metrics unless told otherwise)."""
    return write_json_atomic(path, (plan.with_metrics() if with_metrics else plan).to_dict())


def straight_line_trajectory(scenario: Scenario) -> np.ndarray:
    """Constant-speed straight lines from start to end: (N, K, 2) metres."""
    frac = np.linspace(0.0, 1.0, scenario.num_slots)[:, None, None]
    return scenario.start_xy[None] + frac * (scenario.end_xy - scenario.start_xy)[None]


def straight_plan(scenario: Scenario, scheme: str = "straight") -> Plan:
    """The simple reference plan: straight lines, uniform powers, the smallest uniform delta.

    eta^c = P^c_max / K at every BS; eta^s = P^s_max on every beam (energy-feasible for any
    delta <= 1); delta the smallest constant that meets the MI budget (the MI is linear in
    delta here), capped at 1. When even delta = 1 misses the budget, the plan says so through
    its ``radar_mi`` violation.
    """
    sc = scenario
    n, m, k = sc.num_slots, sc.num_bs, sc.num_uavs
    traj = straight_line_trajectory(sc)
    comm = np.full((n, m, k), sc.p_comm_max_w / k)
    sense = np.full((n, m, sc.codebook.q, sc.codebook.l), sc.p_sense_max_w)
    full = evaluate(sc, traj, np.ones(n), comm, sense, check=False).radar_mi
    d = 1.0 if full <= 0 else min(1.0, sc.mi_min_bits / full)
    if 0 < d < 1:
        d = min(1.0, math.nextafter(d, 2.0) * (1 + 1e-12))  # stay on the feasible side of rounding
    return Plan(sc, traj, np.full(n, d), comm, sense, scheme=scheme)
