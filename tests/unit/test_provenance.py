"""The environment recorded beside results (coisac_env/provenance.py)."""

from __future__ import annotations

import json
import platform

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
