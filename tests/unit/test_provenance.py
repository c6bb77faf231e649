"""The environment recorded beside results (coisac_env/provenance.py)."""

from __future__ import annotations

import json
import platform
import shutil
import subprocess
from pathlib import Path

import cvxpy
import numpy as np
import scipy

import coisac_env.provenance as P
from coisac_env import __version__


def test_environment_names_the_installed_versions():
    env = P.environment()
    assert env["coisac"] == __version__ and env["python"] == platform.python_version()
    assert env["packages"]["numpy"] == np.__version__ and env["packages"]["scipy"] == scipy.__version__
    assert env["packages"]["cvxpy"] == cvxpy.__version__
    assert set(env["packages"]) == set(P.PACKAGES)
    assert json.loads(json.dumps(env)) == env  # plain JSON


def test_an_absent_package_is_none(monkeypatch):
    monkeypatch.setattr(P, "PACKAGES", ("numpy", "no-such-package-coisac"))
    assert P.environment()["packages"] == {"numpy": np.__version__, "no-such-package-coisac": None}


def test_the_source_commit_is_the_checkouts_or_none(monkeypatch):
    root = Path(P.__file__).resolve().parents[1]
    got = P.source_commit()
    if shutil.which("git") is None or not (root / ".git").exists():
        assert got is None  # no git, or an installed copy: nothing to record, no error
    else:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
        assert got["commit"] == head.strip() and isinstance(got["dirty"], bool)
    monkeypatch.setenv("PATH", "")  # git cannot be found: None, not an exception
    assert P.source_commit() is None
