"""The physics package re-exports exactly the public names of its modules."""

import importlib

import coisac_env.physics as physics

MODULES = ("comm", "constraints", "geometry", "gradients", "metrics", "sensing", "stochastic")


def test_package_exports_every_module_name():
    names = set()
    for name in MODULES:
        module = importlib.import_module(f"coisac_env.physics.{name}")
        for attr in module.__all__:
            assert getattr(physics, attr) is getattr(module, attr), attr
        names |= set(module.__all__)
    assert set(physics.__all__) == names
