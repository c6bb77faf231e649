"""The ``coisac`` command line, in-process through ``main([...])`` and once as the installed script."""

from __future__ import annotations

import json
import os
import stat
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


# --- issue 10 reproducers (each one: a one-line error, exit 2, or a correct result) -----------
def _strict_json(text):
    def refuse(token):
        raise AssertionError(f"non-JSON token {token} in the output")

    return json.loads(text, parse_constant=refuse)


def test_issue10_degenerate_array_is_refused_not_certified_feasible(tmp_path, capsys, small_plan_dict):
    """Item 1: wavelength 1e-300 and spacing 1e300 gave sum_rate NaN and feasible true, exit 0."""
    small_plan_dict["scenario"]["array"].update(wavelength_m=1e-300, spacing_m=1e300)
    for extra in ([], ["--json"]):
        assert_one_line_error(
            *run(capsys, "evaluate", _write(tmp_path, small_plan_dict), *extra),
            "plan.scenario.array.spacing_m: must be <= 1e+12, got 1e+300",
        )


def test_issue10_evaluate_json_is_strict_when_figures_overflow(tmp_path, capsys, small_plan_dict):
    """Item 1: delta[0] = 1e308 made --json print -Infinity; now null figures and violations."""
    small_plan_dict["delta"][0] = 1e308
    status, out, err = run(capsys, "evaluate", _write(tmp_path, small_plan_dict), "--json")
    assert status == 0 and err == ""
    got = _strict_json(out)
    assert got["feasible"] is False and got["sum_rate"] is None and got["rate_per_slot"][0] is None
    assert {("delta", 0), ("sensing_energy", 0), ("non_finite", 0)} <= {
        (v["constraint"], v["slot"]) for v in got["violations"]
    }
    status, out, err = run(capsys, "evaluate", _write(tmp_path, small_plan_dict))  # the table says so too
    assert status == 0 and "feasible    NO" in out and "non_finite" in out


@pytest.mark.parametrize(
    "setting, match",
    [
        ("duration_s=1" + "0" * 400, "--set duration_s: integer too large, got 1000"),  # item 5
        ("num_slots=1" + "0" * 400, "--set num_slots: integer too large"),
        ("num_slots=3000000", "num_slots: must be <= 10000 (the size limit, docs/inputs.md), got 3000000"),
        ("codebook.q=100000", "codebook.q: must be <= 1024 (the size limit, docs/inputs.md), got 100000"),
        ("noise_uav_dbm=1e5", "noise_uav_dbm: must be <= 300, got 100000.0"),
        ("start_m=" + "[" * 2000 + "]" * 2000, "--set start_m: nested too deeply"),
        ('altitude_m="999"', "altitude_m: expected a number or a list of 3, got '999'"),  # item 6
        ('codebook.zenith_deg="09"', "codebook.zenith_deg: expected [low, high], got '09'"),
        ('duration_s="40"', "duration_s: expected a number, got '40'"),
        ("duration_s=NaN", "--set duration_s: must be finite, got nan"),
        ('scheme="\\ud800"', "--set scheme: a lone surrogate is not allowed"),
    ],
)
def test_issue10_bad_set_values(tmp_path, capsys, setting, match):
    out = tmp_path / "x.json"
    assert_one_line_error(*run(capsys, "scenario", "show", "paper-1", "--set", setting), match)
    assert_one_line_error(*run(capsys, "plan", "straight", "--set", setting, "--out", str(out)), match)
    assert not out.exists()


def _ragged(d):
    d["sensing_power"][2][0].pop()


MALFORMED_FILES = {
    "string-in-array": (
        lambda d: d["delta"].__setitem__(1, "0.5"),
        "plan.delta: expected a numeric array of shape [5], got '0.5' at [1]",
    ),
    "bool-in-array": (lambda d: d["comm_power"][0][0].__setitem__(0, True), "got True at [0, 0, 0]"),
    "string-duration": (
        lambda d: d["scenario"].update(duration_s="40"),
        "plan.scenario.duration_s: expected a number, got '40'",
    ),
    "ragged-sensing": (
        _ragged,
        "plan.sensing_power: expected a numeric array of shape [5, 3, 2, 2], got ragged nested lists",
    ),
    "huge-int": (
        lambda d: d["delta"].__setitem__(0, 10**400),
        "plan.delta: expected a numeric array of shape [5], got an integer too large",
    ),
    "surrogate-scheme": (
        lambda d: d.update(scheme="\ud800"),
        "plan.scheme: a lone surrogate is not allowed, got '\\ud800'",
    ),
    "nul-scheme": (lambda d: d.update(scheme="x\x00"), "plan.scheme: a NUL character is not allowed"),
    "big-codebook": (
        lambda d: d["scenario"].update(codebook={"q": 100000}),
        "plan.scenario.codebook.q: must be <= 1024",
    ),
}


@pytest.mark.parametrize("kind", sorted(MALFORMED_FILES))
def test_issue10_malformed_plan_files(tmp_path, capsys, small_plan_dict, kind):
    edit, match = MALFORMED_FILES[kind]
    edit(small_plan_dict)
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(small_plan_dict))  # ensure_ascii: a surrogate is written as its \\u escape
    for extra in ([], ["--json"]):
        assert_one_line_error(*run(capsys, "evaluate", str(path), *extra), match)


def test_issue10_deep_and_binary_files_and_nul_paths(tmp_path, capsys):
    """Item 5: JSON nested ~1,000 levels deep, a NUL byte in a path."""
    deep = _write(tmp_path, "[" * 1000 + "]" * 1000, "deep.json")
    assert_one_line_error(*run(capsys, "evaluate", deep), "plan: nested too deeply")
    assert_one_line_error(*run(capsys, "scenario", "show", deep), "scenario: nested too deeply")
    bad = tmp_path / "a\x00b.json"
    assert_one_line_error(*run(capsys, "evaluate", str(bad)), "plan: a NUL character is not allowed in a path")
    assert_one_line_error(*run(capsys, "scenario", "show", str(bad)), "a NUL character is not allowed in a path")
    assert_one_line_error(
        *run(capsys, "plan", "straight", "--out", str(bad)), "--out: a NUL character is not allowed in a path"
    )
    os.mkfifo(tmp_path / "fifo")
    assert_one_line_error(*run(capsys, "evaluate", str(tmp_path / "fifo")), "(a FIFO, not a regular file)")


def test_issue10_out_is_never_a_device_directory_or_unforced_symlink(tmp_path, capsys):
    """Item 4: --out /dev/null replaced the device; symlinks were replaced; modes became 0600."""
    assert_one_line_error(*run(capsys, "plan", "straight", "--out", os.devnull), "is a device")
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)
    (tmp_path / "dir").mkdir()
    assert_one_line_error(*run(capsys, "plan", "straight", "--out", str(tmp_path / "dir")), "is a directory")
    target = tmp_path / "target.json"
    target.write_text("keep\n")
    os.chmod(target, 0o640)
    link = tmp_path / "link.json"
    link.symlink_to(target)
    assert_one_line_error(*run(capsys, "plan", "straight", "--out", str(link)), "is a symbolic link")
    assert target.read_text() == "keep\n"
    status, out, err = run(capsys, "plan", "straight", "--out", str(link), "--force")
    assert status == 0 and err == ""
    assert link.is_symlink() and read_plan(target).scheme == "straight"
    assert stat.S_IMODE(os.stat(target).st_mode) == 0o640  # the existing file's mode is kept


def test_issue10_optimize_out_fails_before_the_solve(tmp_path, capsys, monkeypatch):
    """Item 4: `optimize --out DIR` crashed after the whole solve; now it fails at once."""
    pytest.importorskip("cvxpy")
    import optimizer

    def no_solve(*args, **kwargs):
        raise AssertionError("the solve ran although --out is unusable")

    monkeypatch.setattr(optimizer, "solve", no_solve)
    (tmp_path / "dir").mkdir()
    for dest in (str(tmp_path / "dir"), os.devnull):
        assert_one_line_error(*run(capsys, "optimize", "--quiet", "--out", dest), "--out: ")


def test_usage_errors_are_one_line(capsys):
    for argv in (["evaluate"], ["nosuch"], ["plan", "straight", "--mi-min", "abc"], ["scenario", "show", "-x"], []):
        status, out, err = run(capsys, *argv)
        assert status == 2 and out == "", argv
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("coisac: error: "), (argv, err)
    status, out, _ = run(capsys, "--help")
    assert status == 0 and "usage: coisac" in out


def test_plot_checks_its_out_before_drawing(tmp_path, capsys, small_plan_dict):
    plan = _write(tmp_path, small_plan_dict)
    assert_one_line_error(*run(capsys, "plot", plan, "--out", str(tmp_path / "fig.xyz")), "suffix must be one of png")
    (tmp_path / "d.png").mkdir()
    assert_one_line_error(*run(capsys, "plot", plan, "--out", str(tmp_path / "d.png")), "is a directory")
    status, out, err = run(capsys, "plot", f"straight={plan}", "--out", str(tmp_path / "fig.png"))
    assert status == 0 and err == "" and (tmp_path / "fig.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
