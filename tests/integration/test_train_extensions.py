"""`coisac train --algo ppo-lag` and `--arch set` in-process on tiny budgets."""

from __future__ import annotations

import csv
import json

import pytest
from train_setup import SMALL

from coisac_env.cli import main as coisac

TINY = ["--n-envs", "2", "--hp", "n_steps=64", "--hp", "batch_size=64", "--hp", "n_epochs=1"]


def test_ppo_lag_run_saves_its_multiplier(tmp_path, monkeypatch):
    monkeypatch.setenv("COISAC_NO_PROGRESS", "1")
    from train.main import main

    out = tmp_path / "lag"
    main([*SMALL, *TINY, "--algo", "ppo-lag", "--lag-opt", "update_episodes=2", "--lag-opt", "lr=3",
          "--timesteps", "128", "--eval-every", "0", "--checkpoint-every", "0", "--out", str(out)])  # fmt: skip
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == "ppo" and cfg["lagrangian"]["lr"] == 3.0 and cfg["lagrangian"]["update_episodes"] == 2
    rows = list(csv.DictReader(open(out / "lagrangian.csv")))
    assert len(rows) == 128 // 8 // 2  # 16 episodes of 8 slots, one update per 2
    assert all(float(r["lambda"]) >= 0 for r in rows)
    assert (out / "model.zip").is_file()


def test_arch_set_run_trains_on_random_k_and_m(tmp_path, monkeypatch):
    monkeypatch.setenv("COISAC_NO_PROGRESS", "1")
    from train.main import main

    out = tmp_path / "set"
    result = main([*SMALL, *TINY, "--arch", "set", "--timesteps", "128", "--eval-every", "0",
                   "--checkpoint-every", "0", "--env-opt", 'randomize={"k": [2, 4], "m": [2, 3], "mi": [3, 6]}',
                   "--env-opt", "mi_shield=true", "--out", str(out)])  # fmt: skip
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["arch"] == "set" and cfg["env_kwargs"]["randomize"]["k"] == [2, 4]
    assert result["final"]["budget_met"] == 1 and result["final"]["violations"] == 0


@pytest.mark.parametrize(
    ("extra", "match"),
    [(["--arch", "set", "--algo", "mappo"], "--arch set: runs on ppo"),
     (["--arch", "set", "--env-opt", 'randomize={"k": [0]}'], "randomize.k"),
     (["--lag-opt", "lr=1"], "--lag-opt: only with --algo ppo-lag"),
     (["--algo", "ppo-lag", "--lag-opt", "lr=-1"], "lagrangian.lr")],
)  # fmt: skip
def test_bad_options_are_one_line_errors(tmp_path, capsys, extra, match):
    code = coisac(["train", *SMALL, "--out", str(tmp_path / "x"), *extra])
    err = capsys.readouterr().err
    assert code == 2 and match in err and "Traceback" not in err


def test_a_run_saved_before_the_new_options_still_resumes(tmp_path, monkeypatch):
    monkeypatch.setenv("COISAC_NO_PROGRESS", "1")
    from train.main import main

    out = tmp_path / "old"
    words = [*SMALL, *TINY, "--eval-every", "0", "--checkpoint-every", "0", "--out", str(out)]
    main([*words, "--timesteps", "64"])
    cfg = json.loads((out / "config.json").read_text())
    del cfg["lagrangian"], cfg["arch"]
    (out / "config.json").write_text(json.dumps(cfg))
    assert main([*words, "--timesteps", "128", "--resume"])["timesteps"] == 128
    with pytest.raises(Exception, match="lagrangian differs"):
        main([*words, "--timesteps", "192", "--resume", "--algo", "ppo-lag"])
