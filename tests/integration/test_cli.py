"""The ``coisac`` command line, in-process through ``main([...])`` and once as the installed script."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from reference_model import reference_evaluate, violation_keys

from coisac_env.cli import main
from coisac_env.plan import read_plan, straight_plan
from coisac_env.scenario import get_scenario


def run(capsys, *argv):
    status = main(list(argv))
    out, err = capsys.readouterr()
    return status, out, err


def assert_one_line_error(status, out, err, match):
    assert status == 2
    assert "Traceback" not in err and "Traceback" not in out
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("coisac: error: ")
    assert match in lines[0], lines[0]


@pytest.fixture
def small_plan_dict():
    sc = get_scenario("paper-1", num_slots=5, mi_min_bits=5.0, **{"codebook.q": 2, "codebook.l": 2})
    return straight_plan(sc).to_dict()


def _write(tmp_path, data, name="plan.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(path)


def _nan_delta(d):
    d["delta"][1] = float("nan")


MALFORMED = {
    "format": (lambda d: d.update(format="coisac-plan/9"), "plan.format: expected 'coisac-plan/1'"),
    "shape": (lambda d: d.update(delta=d["delta"][:3]), "plan.delta: expected shape [5], got [3]"),
    "nan": (_nan_delta, "plan.delta[1]: must be finite, got nan"),
    "negative": (lambda d: d["comm_power"][0][0].__setitem__(1, -2.0), "plan.comm_power[0, 0, 1]: powers must be >= 0"),
    "missing": (lambda d: d.pop("sensing_power"), "plan.sensing_power: missing"),
    "scenario": (lambda d: d["scenario"].update(duration_s=-1), "plan.scenario.duration_s: must be > 0, got -1"),
    "not-an-object": (lambda d: None, "plan: expected a JSON object, got list"),
}


@pytest.mark.parametrize("kind", sorted(MALFORMED))
@pytest.mark.parametrize("as_json", [False, True])
def test_malformed_plans_exit_2_with_one_line(tmp_path, capsys, small_plan_dict, kind, as_json):
    edit, match = MALFORMED[kind]
    edit(small_plan_dict)
    data = [1, 2] if kind == "not-an-object" else small_plan_dict
    argv = ["evaluate", _write(tmp_path, data)] + (["--json"] if as_json else [])
    assert_one_line_error(*run(capsys, *argv), match)


def test_unreadable_plan_files_exit_2(tmp_path, capsys):
    assert_one_line_error(*run(capsys, "evaluate", str(tmp_path / "nope.json")), "no such file")
    assert_one_line_error(*run(capsys, "evaluate", _write(tmp_path, "{oops")), "is not valid JSON")


def test_unknown_scenario_exits_2(tmp_path, capsys):
    assert_one_line_error(*run(capsys, "scenario", "show", "paper-9"), "'paper-9' is neither a preset")
    out = tmp_path / "p.json"
    assert_one_line_error(*run(capsys, "plan", "straight", "--scenario", "nosuch", "--out", str(out)), "nosuch")
    assert not out.exists()


@pytest.mark.parametrize(
    "setting, match",
    [
        ("nokey", "--set: expected key=value, got 'nokey'"),
        ("nosuch=3", "unknown scenario field 'nosuch'"),
        ("array.nx=0", "array.nx: must be >= 1, got 0"),
        ("num_slots=abc", "num_slots: expected an integer, got 'abc'"),
        ("end_m=[[9000,0],[500,200],[500,-200]]", "UAV 0's end point is 9000.000 m from its start"),
    ],
)
def test_bad_set_exits_2(tmp_path, capsys, setting, match):
    assert_one_line_error(*run(capsys, "scenario", "show", "paper-1", "--set", setting), match)
    argv = ["plan", "straight", "--scenario", "paper-1", "--set", setting, "--out", str(tmp_path / "x.json")]
    assert_one_line_error(*run(capsys, *argv), match)


def test_evaluate_json_equals_the_reference(tmp_path, capsys, random_scenario, random_plan):
    # The paper's straight plan, written by the CLI.
    path = tmp_path / "straight.json"
    status, out, err = run(capsys, "plan", "straight", "--scenario", "paper-2", "--out", str(path))
    assert status == 0 and err == "" and "feasible True" in out
    # And a random infeasible plan on a small scenario, written by hand.
    rng = np.random.default_rng(3)
    sc = random_scenario(rng, num_uavs=3, num_bs=2, num_slots=5)
    traj, delta, comm, sense = random_plan(rng, sc, jitter_m=10.0)
    delta[2] = 1.2
    doc = {
        "format": "coisac-plan/1",
        "scheme": "random",
        "scenario": sc.to_dict(),
        "trajectory": traj.tolist(),
        "delta": delta.tolist(),
        "comm_power": comm.tolist(),
        "sensing_power": sense.tolist(),
    }
    other = _write(tmp_path, doc, "random.json")
    for plan_path in (str(path), other):
        status, out, err = run(capsys, "evaluate", plan_path, "--json")
        assert status == 0 and err == ""
        got = json.loads(out)
        plan = read_plan(plan_path)
        ref = reference_evaluate(plan.scenario, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power)
        assert got["sum_rate"] == pytest.approx(ref["sum_rate"], rel=1e-6)
        assert got["radar_mi"] == pytest.approx(ref["radar_mi"], rel=1e-6)
        np.testing.assert_allclose(got["rate_per_slot"], ref["rate_per_slot"], rtol=1e-6)
        np.testing.assert_allclose(got["rate_per_uav"], ref["rate_per_uav"], rtol=1e-6)
        assert got["feasible"] is ref["feasible"]
        keys = violation_keys(got["violations"])
        assert set(keys) == ref["violations"]
        for key, amount in keys.items():
            assert amount == pytest.approx(ref["violation_amounts"][key], rel=1e-6)
        for v in got["violations"]:
            assert set(v) == {"constraint", "slot", "uav", "bs", "amount"}
    assert got["scheme"] == "random" and not got["feasible"]
    assert ("delta", 2, None) in keys


def test_evaluate_table(tmp_path, capsys):
    path = tmp_path / "s.json"
    assert run(capsys, "plan", "straight", "--out", str(path))[0] == 0
    status, out, err = run(capsys, "evaluate", str(path))
    assert status == 0 and err == ""
    ev = read_plan(path).evaluate()
    assert f"sum rate    {ev.sum_rate:12.4f}" in out
    assert "feasible    yes  (0 violations)" in out
    assert len([line for line in out.splitlines() if line.startswith(" ") and line.split()[0].isdigit()]) == 40


def test_scenario_show_and_list(capsys):
    status, out, err = run(capsys, "scenario", "show", "paper-2")
    assert status == 0 and err == ""
    data = json.loads(out)
    assert data["start_m"] == [[0.0, 250.0], [0.0, 100.0], [0.0, -50.0]]
    assert data["end_m"] == [[500.0, 250.0], [500.0, 100.0], [500.0, -50.0]]
    assert data == get_scenario("paper-2").to_dict()
    status, out, _ = run(capsys, "scenario", "show", "paper-1", "--set", "array.nx=4", "--set", "mi_min_bits=50")
    assert status == 0 and json.loads(out)["array"]["nx"] == 4 and json.loads(out)["mi_min_bits"] == 50.0
    status, out, _ = run(capsys, "scenario", "list")
    assert status == 0 and "paper-1" in out and "paper-2" in out


def test_plan_straight_writes_a_feasible_plan(tmp_path, capsys):
    path = tmp_path / "deep" / "plan.json"
    status, out, err = run(capsys, "plan", "straight", "--scenario", "paper-1", "--mi-min", "60", "--out", str(path))
    assert status == 0 and err == "" and out.startswith(f"wrote {path}")
    plan = read_plan(path)
    ev = plan.evaluate()
    assert ev.feasible and plan.scenario.mi_min_bits == 60.0
    assert ev.radar_mi == pytest.approx(60.0, rel=1e-9)
    data = json.loads(path.read_text())
    assert data["scheme"] == "straight" and data["metrics"]["feasible"] is True
    assert data["metrics"]["sum_rate"] == pytest.approx(ev.sum_rate, rel=1e-12)
    assert sorted(p.name for p in path.parent.iterdir()) == ["plan.json"]  # no temp files left
    # Without --out, the plan goes to stdout.
    status, out, _ = run(capsys, "plan", "straight", "--scenario", "paper-2")
    assert status == 0 and json.loads(out)["format"] == "coisac-plan/1"


def test_installed_console_script(tmp_path, small_plan_dict):
    """One real process: the ``coisac`` entry point (or ``python -m coisac_env.cli`` without it)."""
    script = Path(sys.executable).with_name("coisac")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "coisac_env.cli"]
    good = _write(tmp_path, small_plan_dict, "good.json")
    proc = subprocess.run([*cmd, "evaluate", good, "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["feasible"] is True
    small_plan_dict["delta"][0] = float("inf")
    bad = _write(tmp_path, small_plan_dict, "bad.json")
    proc = subprocess.run([*cmd, "evaluate", bad], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip() == "coisac: error: plan.delta[0]: must be finite, got inf"
