"""Start-up: the CLI and the package import cvxpy, torch, SB3 and numba only where needed."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from coisac_env import cli

HEAVY = ("cvxpy", "torch", "stable_baselines3", "numba", "matplotlib", "scipy")


def _loaded_after(code: str) -> list[str]:
    """The HEAVY modules in sys.modules after running ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _after_command(argv: list[str]) -> list[str]:
    code = (
        "import contextlib, io\nfrom coisac_env.cli import main\n"
        f"with contextlib.redirect_stdout(io.StringIO()):\n    main({argv!r})"
    )
    return _loaded_after(code)


def test_import_coisac_env_loads_no_heavy_module():
    assert _loaded_after("import coisac_env") == []


@pytest.mark.parametrize(
    "argv, allowed",
    [
        (["scenario", "list"], ()),
        (["scenario", "show", "paper-1"], ()),
        (["plot", "--help"], ()),
        (["compare", "--help"], ()),
        (["train", "--help"], ("numba", "scipy")),  # the plan module's physics: no torch, no cvxpy
    ],
)
def test_commands_import_only_what_they_need(argv, allowed):
    loaded = _after_command(argv)
    assert set(loaded) <= set(allowed), loaded


def test_optimize_imports_cvxpy_but_not_torch():
    loaded = _after_command(["optimize", "--help"])
    assert "cvxpy" in loaded and "torch" not in loaded


def test_lazy_names_and_the_parallel_env_factory():
    code = (
        "import coisac_env\n"
        "assert 'Simulator' in dir(coisac_env)\n"
        "a = coisac_env.parallel_env(power='uniform')\n"  # the package's function
        "import coisac_env.parallel_env as m\n"
        "b = coisac_env.parallel_env(power='uniform')\n"  # now the (callable) module
        "assert type(a) is type(b) is m.CoISACParallelEnv\n"
        "assert coisac_env.get_scenario('paper-1').num_uavs == 3\n"
    )
    _loaded_after(code)
    with pytest.raises(AttributeError, match="no_such_name"):
        import coisac_env

        coisac_env.no_such_name  # noqa: B018


@pytest.mark.parametrize("command", sorted(cli.COMMAND_MODULES))
def test_command_index_names_the_module_that_adds_the_command(command):
    """Every shortcut of COMMAND_MODULES is right: its module alone registers the command."""
    assert cli.COMMAND_MODULES[command] in cli.EXTENSIONS
    parser = cli.build_parser(command)
    sub = next(a for a in parser._actions if a.dest == "command")
    assert command in sub.choices


def test_an_unindexed_command_loads_every_extension():
    assert cli._extensions_for("no-such-command") == cli.EXTENSIONS
    assert cli._extensions_for(None) == cli.EXTENSIONS
    assert cli._extensions_for("scenario") == ()
    full = next(a for a in cli.build_parser()._actions if a.dest == "command")
    assert set(full.choices) >= {*cli.CORE_COMMANDS, *cli.COMMAND_MODULES}
