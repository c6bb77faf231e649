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


def test_make_vec_steps_without_torch():
    """make_vec without SB3 imported: the batched env (same contract), no torch, no SB3."""
    code = (
        "import numpy as np, coisac_env\n"
        "from coisac_env.batched import CoISACBatchedEnv\n"
        "v = coisac_env.make_vec(2, power='uniform')\n"
        "assert type(v) is CoISACBatchedEnv\n"
        "v.seed(1); v.reset()\n"
        "obs, rew, done, infos = v.step(np.zeros((2, v.action_space.shape[0]), np.float32))\n"
        "assert obs.shape == (2, v.observation_space.shape[0]) and len(infos) == 2\n"
    )
    loaded = _loaded_after(code)
    assert "torch" not in loaded and "stable_baselines3" not in loaded, loaded


def test_make_vec_is_an_sb3_vecenv_once_sb3_is_imported():
    """With SB3 imported (as training does first) or sb3=True, make_vec gives SB3's VecEnv, with
    the same transitions as the torch-free class."""
    import numpy as np
    from stable_baselines3.common.vec_env import VecEnv

    import coisac_env
    from coisac_env.batched import CoISACBatchedEnv
    from coisac_env.vec import CoISACVecEnv

    a, b = coisac_env.make_vec(3, power="uniform"), coisac_env.make_vec(3, sb3=False, power="uniform")
    assert isinstance(a, VecEnv) and type(a) is CoISACVecEnv
    assert not isinstance(b, VecEnv) and type(b) is CoISACBatchedEnv
    assert isinstance(coisac_env.make_vec(1, sb3=True), VecEnv)
    rng = np.random.default_rng(0)
    for env in (a, b):
        env.seed(4)
    np.testing.assert_array_equal(a.reset(), b.reset())
    assert a.reset_infos == b.reset_infos
    for _ in range(45):  # past an episode end (auto-reset)
        act = rng.uniform(-1, 1, size=(3, a.action_space.shape[0])).astype(np.float32)
        (oa, ra, da, ia), (ob, rb, db, ib) = a.step(act), b.step(act)
        for x, y in ((oa, ob), (ra, rb), (da, db)):
            np.testing.assert_array_equal(x, y)
        assert [sorted(i) for i in ia] == [sorted(i) for i in ib]
        for x, y in zip(ia, ib, strict=True):
            for key in x:
                np.testing.assert_array_equal(x[key], y[key])
    assert a.seed(7) == b.seed(7) == [7, 8, 9]
