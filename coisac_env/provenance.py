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
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["PACKAGES", "environment", "source_commit"]

#: The packages whose versions can move a figure: the numerics and the compiler of the kernels,
#: the solvers of the oracle, the learners and the env APIs.
PACKAGES = ("numpy", "scipy", "numba", "llvmlite", "cvxpy", "clarabel", "scs", "torch", "stable-baselines3",
            "gymnasium", "pettingzoo")  # fmt: skip


def source_commit() -> dict[str, Any] | None:
    """{"commit": sha, "dirty": bool} of the git checkout this code runs from, or None (an installed
    copy, or no git on the machine). Runs ``git`` with a 5 s timeout, in the package's folder only."""
    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return None
    try:

        def git(*args: str) -> str:
            done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=5,
                                  check=True)  # fmt: skip
            return done.stdout.strip()

        return {"commit": git("rev-parse", "HEAD"), "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}
    except (OSError, subprocess.SubprocessError):
        return None


def environment() -> dict[str, Any]:
    """{"coisac", "source" (:func:`source_commit`), "python", "platform", "cpus",
    "packages": {name: version or None if absent}} (JSON)."""
    from coisac_env._version import __version__

    packages: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            packages[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            packages[name] = None
    return {"coisac": __version__, "source": source_commit(), "python": platform.python_version(),
            "platform": platform.platform(), "cpus": os.cpu_count(), "packages": packages}  # fmt: skip
