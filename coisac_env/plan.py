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
import stat
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coisac_env.errors import InputError
from coisac_env.physics.metrics import Evaluation, evaluate
from coisac_env.scenario import Scenario
from coisac_env.validate import _kind, boundary, json_value, loads, read_text, real_array, safe_text, show, text
from coisac_env.validate import path as _path

__all__ = [
    "FORMAT",
    "Plan",
    "read_plan",
    "write_plan",
    "check_output_path",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_text_atomic",
    "straight_line_trajectory",
    "straight_plan",
]

FORMAT = "coisac-plan/1"
_ARRAYS = ("trajectory", "delta", "comm_power", "sensing_power")


def _checked(name: str, arr: np.ndarray, shape: tuple[int, ...], nonnegative: bool = False) -> np.ndarray:
    """``arr`` (float64, from :func:`~coisac_env.validate.real_array`) of ``shape``, finite, >= 0 if asked."""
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
        if not isinstance(sc, Scenario):
            raise InputError(f"plan.scenario: expected a Scenario, got {show(sc)}")
        object.__setattr__(self, "scheme", text("plan.scheme", self.scheme))
        n, k, m = sc.num_slots, sc.num_uavs, sc.num_bs
        grid = (n, m, sc.codebook.q, sc.codebook.l)
        shapes = {"trajectory": (n, k, 2), "delta": (n,), "comm_power": (n, m, k), "sensing_power": grid}
        for name, shape in shapes.items():
            arr = real_array(f"plan.{name}", getattr(self, name), shape)  # a fresh float64 array
            if name == "sensing_power" and arr.shape == (n, m, sc.num_beams):  # accept (N, M, B) too
                arr = arr.reshape(grid)
            object.__setattr__(self, name, _checked(name, arr, shape, nonnegative=name.endswith("power")))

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
    @boundary("plan")
    def from_dict(cls, data: Any) -> Plan:
        """Validate and build; raises :class:`InputError` naming the bad field.

        Besides the four arrays (strictly numeric, finite, of the scenario's shapes), every
        other value of the document (scheme, metrics, extra keys) must be strict JSON:
        finite numbers, strings without NUL or lone surrogates, at most
        :data:`~coisac_env.validate.MAX_JSON_DEPTH` levels deep.
        """
        if not isinstance(data, Mapping):
            raise InputError(f"plan: expected a JSON object, got {type(data).__name__}")
        json_value("plan", {k: v for k, v in data.items() if k not in _ARRAYS})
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
        known = {"format", "scheme", "scenario", *_ARRAYS, "metrics"}
        for name in _ARRAYS:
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


@boundary("plan")
def read_plan(path: str | Path) -> Plan:
    """Read and validate a plan file (a regular UTF-8 file of strict JSON, then :meth:`Plan.from_dict`)."""
    file = _path("plan", path)
    try:
        raw = read_text("plan", file)
    except FileNotFoundError:
        raise InputError(f"plan: {str(file)!r}: no such file") from None
    try:
        data = loads("plan", raw, check=False)
    except json.JSONDecodeError as exc:
        raise InputError(f"plan: {str(file)!r} is not valid JSON ({exc})") from None
    return Plan.from_dict(data)


def _umask() -> int:
    """The process umask (read from /proc where possible, so no other thread sees it change)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def check_output_path(
    path: str | Path, force: bool = False, what: str = "--out", within: str | Path | None = None
) -> Path:
    """Check an output destination before any work; returns the file that will be replaced.

    Rules (``docs/inputs.md``): the destination is a regular file or does not exist yet (a
    directory, device, FIFO or socket is refused); a symbolic link is refused unless
    ``force``, and then its target is what gets replaced; the nearest existing ancestor
    folder must be a folder we may write in (missing folders are created on write).

    Args:
        path: the destination the user named.
        force: allow writing through a symbolic link.
        what: the option or field, for messages.
        within: a folder the file must stay in, symlinks and ``..`` resolved (for names
            derived from user labels, e.g. ``compare``'s per-policy files).

    Returns:
        The real file to write (``path`` itself, or a symlink's resolved target).

    Raises:
        InputError: naming ``what`` and the path.
    """
    dest = _path(what, path)
    shown = show(safe_text(dest))
    try:
        st: os.stat_result | None = os.lstat(dest)
    except (FileNotFoundError, NotADirectoryError):  # the latter: an ancestor is a file (reported below)
        st = None
    except OSError as exc:
        raise InputError(f"{what}: cannot use {shown} ({exc.strerror})") from None
    target = dest
    if st is not None and stat.S_ISLNK(st.st_mode):
        if not force:
            raise InputError(
                f"{what}: {shown} is a symbolic link; refusing to replace it (--force writes to its target)"
            )
        target = Path(os.path.realpath(dest))
        try:
            st = os.stat(target)
        except FileNotFoundError:
            st = None  # a dangling link: its target is created
        except OSError as exc:
            raise InputError(f"{what}: cannot use {shown} ({exc.strerror})") from None
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise InputError(f"{what}: {shown} is {_kind(st.st_mode)}; only a regular file can be written")
    if within is not None:
        root = os.path.realpath(_path(what, within))
        real = os.path.realpath(target)
        if os.path.commonpath([root, real]) != root or real == root:
            raise InputError(f"{what}: {shown} is outside the output folder {show(safe_text(within))}")
    folder = target.parent
    while not os.path.lexists(folder) and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise InputError(f"{what}: cannot create {shown}: {show(safe_text(folder))} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{what}: cannot write in {show(safe_text(folder))} (permission denied)")
    return target


def write_bytes_atomic(path: str | Path, data: bytes, force: bool = False) -> Path:
    """Write bytes to ``path`` atomically: a temporary file in the same folder, then a rename.

    A failure (full disk, interrupt) leaves any previous file untouched and no half-written
    result. :func:`check_output_path` decides what may be written (regular files only; a
    symlink only with ``force``, which replaces its target). An existing file keeps its
    permission bits (and, when run as root, its owner); a new file gets ``0o666 & ~umask``,
    as a plain ``open`` would.

    Returns:
        ``path`` as given.
    """
    target = check_output_path(path, force=force)
    try:
        old: os.stat_result | None = os.stat(target)
    except FileNotFoundError:
        old = None
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, stat.S_IMODE(old.st_mode) if old is not None else 0o666 & ~_umask())
        if old is not None and os.geteuid() == 0:
            os.chown(tmp, old.st_uid, old.st_gid)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return Path(path)


def write_text_atomic(path: str | Path, text: str, force: bool = False) -> Path:
    """Write UTF-8 text to ``path`` atomically (:func:`write_bytes_atomic`, same rules)."""
    try:
        data = text.encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(f"cannot write {show(safe_text(path))}: the text holds a lone surrogate") from None
    return write_bytes_atomic(path, data, force=force)


def write_json_atomic(path: str | Path, data: Any, indent: int | None = 1, force: bool = False) -> Path:
    """Write strict JSON to ``path`` atomically (:func:`write_text_atomic`).

    The JSON text is made before anything is written, so a value JSON cannot hold (NaN, an
    unknown type) fails with no file touched.
    """
    return write_text_atomic(path, json.dumps(data, indent=indent, allow_nan=False) + "\n", force=force)


def write_plan(path: str | Path, plan: Plan, with_metrics: bool = True, force: bool = False) -> Path:
    """Write a plan atomically (with freshly computed metrics unless told otherwise)."""
    return write_json_atomic(path, (plan.with_metrics() if with_metrics else plan).to_dict(), force=force)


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
