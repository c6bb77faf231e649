"""Policies by name, as the command line spells them.

``--policies ppo=runs/a/model.zip,mappo=runs/b/model.zip,aosca,static,greedy`` becomes a
mapping label -> policy through :func:`parse_policies`:

========================  =====================================================================
spec                      policy
========================  =====================================================================
``aosca``                 :class:`~agents.aosca.AOSCAPolicy`, the optimizer's ``proposed`` scheme
``static``,               the optimizer's benchmark schemes (``static``, ``uniform-power``,
``uniform-power``, ...    ``uniform-time``, ``best-server``), also through AOSCAPolicy
``greedy``, ``straight``  the heuristics of :mod:`agents.heuristics`
``ascent``                the one-step rate ascent of :mod:`agents.ascent` (greedy's targets,
                          moves chosen by the next slot's rate)
``ascent+portfolio``      the same, the best plan of its rule and the portfolio's seven variants
``NAME=PATH.zip``         a trained SB3 model (a ``ppo``, ``ippo`` or ``mappo`` run), rebuilt
                          from the run's ``config.json`` beside it without running code
                          from the file (:mod:`agents.model_file`);
                          with ``trust_model`` SB3's unpickling loader (dangerous)
``NAME=PLAN.json``        a fixed plan file (replayed as is, for one scenario)
========================  =====================================================================

Labels name files (``plans/<scenario>/<label>-<episode>.json``), so they must be plain file
names: letters, digits, ``_``, ``-``, ``+`` and ``.``, not starting with ``.``, no ``..``, at
most 64 characters (:func:`check_label`); anything else (a path separator) is refused, not
rewritten.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from coisac_env.errors import InputError
from coisac_env.plan import Plan, read_plan
from coisac_env.scenario import Scenario

__all__ = ["OPTIMIZER_SCHEMES", "HEURISTICS", "parse_policies", "make_policy", "FilePlanPolicy", "load_learned",
           "check_label"]  # fmt: skip

#: label -> optimizer scheme
OPTIMIZER_SCHEMES = {
    "aosca": "proposed",
    "static": "static",
    "uniform-power": "uniform-power",
    "uniform-time": "uniform-time",
    "best-server": "best-server",
    "bs-hover": "bs-hover",
}
HEURISTICS = ("greedy", "straight", "ascent", "ascent+portfolio")
_LABEL = re.compile(r"[A-Za-z0-9_+\-][A-Za-z0-9_.+\-]{0,63}")


def check_label(label: str, what: str = "--policies") -> str:
    """``label`` if it is a plain file name (see the module docstring), else :class:`InputError`."""
    if not isinstance(label, str) or not _LABEL.fullmatch(label) or ".." in label:
        raise InputError(
            f"{what}: label {label!r} is not a plain name (letters, digits, _ - + ., not starting with '.', "
            "at most 64 characters): labels name the result files"
        )
    return label


@dataclass
class FilePlanPolicy:
    """A plan read from a file: valid only for the scenario it was made for.

    Its decision time is the solve time the file records (``optimizer.time_s`` as written by
    ``coisac optimize``, or ``solve_time_s``), else 0.
    """

    name: str
    path: str
    last_solve_time_s: float = 0.0

    def plan(self, scenario: Scenario) -> Plan:
        plan = read_plan(self.path)
        if plan.scenario != scenario:
            raise InputError(f"policy {self.name}: {self.path!r} is a plan for another scenario")
        info = plan.extra.get("optimizer")
        seconds = info.get("time_s") if isinstance(info, dict) else plan.extra.get("solve_time_s")
        self.last_solve_time_s = float(seconds) if isinstance(seconds, (int, float)) else 0.0
        return Plan(plan.scenario, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power,
                    self.name, dict(plan.metrics), dict(plan.extra))  # fmt: skip


def load_learned(name: str, path: str | Path, trust_model: bool = False):
    """A trained model file as a reactive policy (PPO, parameter-shared IPPO, or MAPPO; a run of
    the old ``mappo``, whose critic was local, is IPPO: :func:`agents.model_file.legacy_algo`).

    The model is rebuilt from its run's ``config.json`` without running code from the file
    (:func:`agents.model_file.load_model`); ``trust_model`` selects SB3's loader, which
    unpickles the file and so runs any code in it.
    """
    from agents.model_file import load_model
    from agents.ppo import SB3Policy

    path = Path(path)
    if not path.is_file():
        raise InputError(f"policy {name}: {str(path)!r}: no such file")
    learned = load_model(path, name=name, trust=trust_model)
    if learned.arch == "set":
        from agents.set_policy import SetPolicy

        net = getattr(learned.model, "policy", learned.model).mlp_extractor.net  # SB3's PPO when trusted
        policy = SetPolicy(net, name=name, env_kwargs=learned.env_kwargs)  # its prior's recorded rule too
    elif learned.algo == "mappo":
        from agents.mappo import MAPPOPolicy

        policy = MAPPOPolicy(learned.model, name=name, learned=learned)
    elif learned.algo == "ippo":
        from agents.ippo import SharedPolicy

        policy = SharedPolicy(learned.model, name=name, learned=learned)
    else:
        policy = SB3Policy(learned.model, name=name, learned=learned)
    policy.env_kwargs = dict(learned.env_kwargs)
    return policy


def make_policy(
    spec: str,
    aosca_options: Mapping[str, Any] | None = None,
    cache_dir: str | Path | None = None,
    trust_model: bool = False,
):
    """(label, policy) for one spec (see the module docstring)."""
    from agents.aosca import DEFAULT_CACHE, AOSCAPolicy
    from agents.heuristics import GreedyPolicy, StraightPolicy

    spec = spec.strip()
    name, sep, path = spec.partition("=")
    if sep:
        if not name:
            raise InputError(f"--policies: {spec!r} has no name before '='")
        check_label(name)
        if path.endswith(".json"):
            return name, FilePlanPolicy(name, path)
        return name, load_learned(name, path, trust_model=trust_model)
    if name in OPTIMIZER_SCHEMES:
        return name, AOSCAPolicy(
            name=name, scheme=OPTIMIZER_SCHEMES[name], options=dict(aosca_options or {}),
            cache_dir=DEFAULT_CACHE if cache_dir is None else cache_dir,
        )  # fmt: skip
    if name == "greedy":
        return name, GreedyPolicy()
    if name == "straight":
        return name, StraightPolicy()
    if name in ("ascent", "ascent+portfolio"):
        from agents.ascent import AscentPolicy

        return name, AscentPolicy(name=name, portfolio=name == "ascent+portfolio")
    known = ", ".join([*OPTIMIZER_SCHEMES, *HEURISTICS, "NAME=MODEL.zip", "NAME=PLAN.json"])
    raise InputError(f"--policies: unknown policy {spec!r} (known: {known})")


def parse_policies(
    text: str,
    aosca_options: Mapping[str, Any] | None = None,
    cache_dir: str | Path | None = None,
    trust_model: bool = False,
):
    """label -> policy for a comma-separated list of specs (labels must be distinct)."""
    out: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, policy = make_policy(item, aosca_options, cache_dir, trust_model)
        if name in out:
            raise InputError(f"--policies: {name!r} appears twice")
        out[name] = policy
    if not out:
        raise InputError("--policies: empty")
    return out
