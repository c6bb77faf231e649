"""What a scheme is: which blocks of the alternating loop it runs and which variables it fixes.

Every scheme runs the same loop (:func:`optimizer.ao.run_ao`); a scheme only switches blocks
off or constrains them. A new benchmark is one :class:`SchemeConfig` in one file of this
package, registered with :func:`register_scheme` (see :mod:`optimizer.schemes.nearest_hover`
and ``docs/extending.md``).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from coisac_env.errors import InputError
from coisac_env.trajectories import NAMED_TRAJECTORIES

__all__ = ["SchemeConfig", "SCHEMES", "register_scheme"]

_NAME = re.compile(r"[a-z][a-z0-9-]{0,39}")


@dataclass(frozen=True)
class SchemeConfig:
    """Which blocks a scheme optimizes and how.

    Attributes:
        name: the scheme's name (written into the plan; lower case, digits and '-').
        optimize_trajectory: run the trajectory block (and the global search); else the UAVs
            fly ``fixed_trajectory``.
        optimize_comm: run the comm-power block (else: eta^c = P^c_max / K).
        optimize_sensing: run the sensing-power block (else: uniform eta^s = P^s_max / delta[n]
            over the beams, capped at Q L P^s_max, i.e. delta[n] >= 1/(Q L) worth of energy).
        uniform_delta: one delta for all slots (itself optimized).
        best_server: each UAV served only by its strongest BS in each slot.
        fixed_trajectory: the path when ``optimize_trajectory`` is off, a name of
            :data:`coisac_env.trajectories.NAMED_TRAJECTORIES` (``straight``, ``bs-visit``).
        description: one line for listings and docs.
        reallocation: the scheme's own re-allocation of a trajectory candidate, or None for
            the shared rule :func:`optimizer.reallocate.scheme_reallocation` (which documents
            the signature; a rule returns ``(delta, comm_power, sensing_power, ok)``). The
            AO's trajectory acceptance, the global search and ``reallocate`` all call it.
    """

    name: str
    optimize_trajectory: bool = True
    optimize_comm: bool = True
    optimize_sensing: bool = True
    uniform_delta: bool = False
    best_server: bool = False
    fixed_trajectory: str = "straight"
    description: str = ""
    reallocation: Callable[..., tuple[Any, Any, Any, bool]] | None = None

    def blocks(self) -> tuple[str, ...]:
        """The blocks of the alternating loop this scheme runs, in loop order."""
        out = ["comm power"] if self.optimize_comm else []
        out += ["sensing power + time division"] if self.optimize_sensing else ["time division (LP)"]
        return (*out, "trajectory") if self.optimize_trajectory else tuple(out)

    def fixed(self) -> tuple[str, ...]:
        """The variables this scheme holds fixed or constrains, as short phrases."""
        out = [] if self.optimize_trajectory else [f"trajectory ({self.fixed_trajectory})"]
        out += [] if self.optimize_comm else ["comm power = P^c_max / K"]
        out += [] if self.optimize_sensing else ["sensing power uniform over the beams"]
        out += ["one delta for all slots"] if self.uniform_delta else []
        out += ["each UAV served by its strongest BS only"] if self.best_server else []
        out += ["its own re-allocation rule"] if self.reallocation is not None else []
        return tuple(out)


#: name -> scheme, in registration order (the paper's five first).
SCHEMES: dict[str, SchemeConfig] = {}


def register_scheme(cfg: SchemeConfig) -> SchemeConfig:
    """Add ``cfg`` to :data:`SCHEMES` (its name new and plain, its fixed trajectory known)."""
    if not isinstance(cfg, SchemeConfig):
        raise InputError(f"scheme: expected a SchemeConfig, got {type(cfg).__name__}")
    if not isinstance(cfg.name, str) or not _NAME.fullmatch(cfg.name):
        raise InputError(f"scheme name: expected lower-case letters, digits and '-', got {cfg.name!r}")
    if cfg.name in SCHEMES:
        raise InputError(f"scheme name: {cfg.name!r} is already registered")
    if cfg.fixed_trajectory not in NAMED_TRAJECTORIES:
        raise InputError(
            f"scheme {cfg.name}: fixed_trajectory: expected one of {', '.join(NAMED_TRAJECTORIES)}, "
            f"got {cfg.fixed_trajectory!r}"
        )
    if cfg.reallocation is not None and not callable(cfg.reallocation):
        raise InputError(f"scheme {cfg.name}: reallocation: expected a function, got {cfg.reallocation!r}")
    SCHEMES[cfg.name] = cfg
    return cfg
