"""What a result was made with: the toolkit's version and the versions of the packages its figures
depend on, recorded beside the result (``environment.json`` of a training run, ``environment`` in
``benchmark.json``, ``results.json`` and ``coisac optimize`` plans, the header of
docs/optimizer-results.md).

The oracle's figures move with the solvers: the same code gave best-server 1312.6 and 1294.8 on
paper-1 R100 in two environments a week apart (README). The versions say which environment made
which figure; ``constraints/figures-2026-12.txt`` pins the one the published tables were made in.
"""

from __future__ import annotations

import os
import platform
from importlib import metadata
from typing import Any

__all__ = ["PACKAGES", "environment"]

#: The packages whose versions can move a figure: the numerics and the compiler of the kernels,
#: the solvers of the oracle, the learners and the env APIs.
PACKAGES = ("numpy", "scipy", "numba", "llvmlite", "cvxpy", "clarabel", "scs", "torch", "stable-baselines3",
            "gymnasium", "pettingzoo")  # fmt: skip


def environment() -> dict[str, Any]:
    """{"coisac", "python", "platform", "cpus", "packages": {name: version or None if absent}} (JSON)."""
    from coisac_env._version import __version__

    packages: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            packages[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            packages[name] = None
    return {"coisac": __version__, "python": platform.python_version(), "platform": platform.platform(),
            "cpus": os.cpu_count(), "packages": packages}  # fmt: skip
