"""Plan files (coisac-plan/1): round trips, atomic writes, validation naming the bad field."""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path

import numpy as np
import pytest

from coisac_env.errors import InputError
from coisac_env.plan import (
    FORMAT,
    Plan,
    check_output_path,
    read_plan,
    straight_line_trajectory,
    straight_plan,
    write_json_atomic,
    write_plan,
    write_text_atomic,
)
from coisac_env.scenario import get_scenario


@pytest.fixture(scope="module")
def small():
    return get_scenario("paper-1", num_slots=6, **{"codebook.q": 2, "codebook.l": 3})


@pytest.fixture
def plan_dict(small):
    return straight_plan(small).to_dict()


def _write(tmp_path, data, name="plan.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_write_read_round_trip(tmp_path, small, rng):
    n, m, k = small.num_slots, small.num_bs, small.num_uavs
    plan = Plan(
        small,
        straight_line_trajectory(small) + rng.normal(size=(n, k, 2)),
        rng.uniform(0, 1, n),
        rng.uniform(0, 2, (n, m, k)),
        rng.uniform(0, 5, (n, m, 2, 3)),
        scheme="test-scheme",
        extra={"note": {"who": "me"}},
    )
    path = write_plan(tmp_path / "sub" / "p.json", plan)
    back = read_plan(path)
    assert back.scenario == small and back.scheme == "test-scheme"
    for name in ("trajectory", "delta", "comm_power", "sensing_power"):
        np.testing.assert_array_equal(getattr(back, name), getattr(plan, name))  # repr round trip is exact
    assert back.extra == {"note": {"who": "me"}}
    data = json.loads(path.read_text())
    assert data["format"] == FORMAT and set(data) >= {"scenario", "trajectory", "delta", "metrics"}
    ev = plan.evaluate()
    assert data["metrics"]["sum_rate"] == pytest.approx(ev.sum_rate, rel=1e-15)
    assert data["metrics"]["feasible"] == ev.feasible
    assert len(data["metrics"]["violations"]) == len(ev.violations)
    np.testing.assert_array_equal(back.evaluate().rate_per_uav, ev.rate_per_uav)
    # Without metrics, and read back unchanged.
    path2 = write_plan(tmp_path / "p2.json", plan, with_metrics=False)
    assert "metrics" not in json.loads(path2.read_text())
    assert [f.name for f in tmp_path.iterdir() if f.name.startswith(".")] == []


def test_atomic_write_leaves_no_temp_files_and_keeps_the_old_file(tmp_path, small):
    path = tmp_path / "plan.json"
    write_plan(path, straight_plan(small))
    before = path.read_text()
    bad = Plan(
        small, straight_line_trajectory(small), np.full(6, 0.5), np.ones((6, 3, 3)), np.ones((6, 3, 2, 3)),
        metrics={"sum_rate": float("nan")},
    )  # fmt: skip
    with pytest.raises(ValueError):  # NaN is not JSON: refused before anything is written
        write_plan(path, bad, with_metrics=False)
    assert path.read_text() == before
    assert sorted(os.listdir(tmp_path)) == ["plan.json"]


def test_atomic_write_cleans_up_when_the_rename_fails(tmp_path, small, monkeypatch):
    path = tmp_path / "plan.json"
    path.write_text("old contents\n")

    def broken_replace(src, dst):
        raise OSError("disk on fire")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk on fire"):
        write_plan(path, straight_plan(small))
    assert path.read_text() == "old contents\n"
    assert sorted(os.listdir(tmp_path)) == ["plan.json"]


def test_sensing_power_per_flat_beam_is_accepted(tmp_path, small, plan_dict):
    grid = np.array(plan_dict["sensing_power"])
    grid[2, 1, 1, 2] = 7.5
    flat = grid.reshape(6, 3, 6)
    plan = Plan(small, straight_line_trajectory(small), np.full(6, 0.5), np.ones((6, 3, 3)), flat)
    assert plan.sensing_power.shape == (6, 3, 2, 3)
    assert plan.sensing_power[2, 1, 1, 2] == 7.5  # beam b = q * L + l = 1 * 3 + 2 = 5
    plan_dict["sensing_power"] = flat.tolist()
    back = read_plan(_write(tmp_path, plan_dict))
    np.testing.assert_array_equal(back.sensing_power, grid)


def test_json_text_with_nan_is_rejected_naming_the_field(tmp_path, plan_dict):
    plan_dict["delta"][0] = float("nan")
    nan_text = json.dumps(plan_dict)  # Python writes the non-JSON token NaN
    assert '"delta": [NaN, ' in nan_text
    with pytest.raises(InputError, match=r"plan\.delta\[0\]: must be finite, got nan"):
        read_plan(_write(tmp_path, nan_text))
    plan_dict["delta"][0] = 0.5
    plan_dict["trajectory"][3][1][0] = float("inf")
    with pytest.raises(InputError, match=r"plan\.trajectory\[3, 1, 0\]: must be finite, got inf"):
        read_plan(_write(tmp_path, json.dumps(plan_dict), "inf.json"))
    plan_dict["trajectory"][3][1][0] = 0.0
    plan_dict["comm_power"][0][0][0] = float("-inf")
    with pytest.raises(InputError, match=r"plan\.comm_power\[0, 0, 0\]: must be finite, got -inf"):
        read_plan(_write(tmp_path, json.dumps(plan_dict), "ninf.json"))
    # Anywhere else in the file, too (the scenario's numbers, the metrics).
    plan_dict["comm_power"][0][0][0] = 1.0
    plan_dict["scenario"]["beta0"] = float("nan")
    with pytest.raises(InputError, match=r"beta0.*nan"):
        read_plan(_write(tmp_path, json.dumps(plan_dict), "sc.json"))
    plan_dict["scenario"]["beta0"] = 1.0
    plan_dict["metrics"] = {"sum_rate": float("nan")}
    with pytest.raises(InputError, match=r"plan\.metrics\.sum_rate"):
        read_plan(_write(tmp_path, json.dumps(plan_dict), "metrics.json"))


def test_python_nan_in_arrays_is_rejected(small):
    delta = np.full(6, 0.5)
    delta[4] = np.nan
    with pytest.raises(InputError, match=r"plan\.delta\[4\]: must be finite, got nan"):
        Plan(small, straight_line_trajectory(small), delta, np.ones((6, 3, 3)), np.ones((6, 3, 2, 3)))


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d.update(format="coisac-plan/2"), r"plan\.format: expected 'coisac-plan/1', got 'coisac-plan/2'"),
        (lambda d: d.pop("format"), r"plan\.format: expected 'coisac-plan/1', got None"),
        (lambda d: d.pop("scenario"), r"plan\.scenario: missing"),
        (lambda d: d.pop("trajectory"), r"plan\.trajectory: missing"),
        (lambda d: d.pop("delta"), r"plan\.delta: missing"),
        (lambda d: d.pop("comm_power"), r"plan\.comm_power: missing"),
        (lambda d: d.pop("sensing_power"), r"plan\.sensing_power: missing"),
        (
            lambda d: d.update(trajectory=d["trajectory"][:-1]),
            r"plan\.trajectory: expected shape \[6, 3, 2\], got \[5, 3, 2\]",
        ),
        (lambda d: d.update(delta=d["delta"] + [0.5]), r"plan\.delta: expected shape \[6\], got \[7\]"),
        (lambda d: d.update(delta=0.5), r"plan\.delta: expected shape \[6\], got \[\]"),
        (
            lambda d: d.update(comm_power=[r[:2] for r in d["comm_power"]]),
            r"plan\.comm_power: expected shape \[6, 3, 3\], got \[6, 2, 3\]",
        ),
        (
            lambda d: d.update(sensing_power=np.ones((6, 3, 3, 2)).tolist()),
            r"plan\.sensing_power: expected shape \[6, 3, 2, 3\], got \[6, 3, 3, 2\]",
        ),
        (
            lambda d: d.update(trajectory=[[[0, 0]]] * 5 + [[[0]]]),
            r"plan\.trajectory: expected a numeric array of shape \[6, 3, 2\]",
        ),
        (lambda d: d.update(delta=["a"] * 6), r"plan\.delta: expected a numeric array of shape \[6\]"),
        (
            lambda d: d["comm_power"][2][1].__setitem__(0, -0.5),
            r"plan\.comm_power\[2, 1, 0\]: powers must be >= 0, got -0\.5",
        ),
        (
            lambda d: d["sensing_power"][5][2][1].__setitem__(2, -1e-9),
            r"plan\.sensing_power\[5, 2, 1, 2\]: powers must be >= 0",
        ),
        (lambda d: d["scenario"].update(num_slots=1), r"plan\.scenario\.num_slots: must be >= 2, got 1"),
        (lambda d: d["scenario"].update(array={"nx": 0}), r"plan\.scenario\.array\.nx: must be >= 1, got 0"),
        (lambda d: d.update(scenario=[1, 2]), r"plan\.scenario\.scenario: expected a JSON object, got list"),
        (lambda d: d.update(scheme=3), r"plan\.scheme: expected a string, got 3"),
    ],
)
def test_malformed_plans_name_the_field(tmp_path, plan_dict, edit, match):
    edit(plan_dict)
    with pytest.raises(InputError, match=match):
        read_plan(_write(tmp_path, plan_dict))
    with pytest.raises(InputError, match=match):
        Plan.from_dict(json.loads(json.dumps(plan_dict)))


def test_unreadable_files(tmp_path):
    with pytest.raises(InputError, match=r"plan: '.*missing\.json': no such file"):
        read_plan(tmp_path / "missing.json")
    with pytest.raises(InputError, match=r"plan: '.*broken\.json' is not valid JSON"):
        read_plan(_write(tmp_path, '{"format": ', "broken.json"))
    with pytest.raises(InputError, match=r"plan: expected a JSON object, got list"):
        read_plan(_write(tmp_path, "[]", "list.json"))
    with pytest.raises(InputError, match=r"plan: cannot read"):
        read_plan(tmp_path)  # a directory
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match=r"plan: cannot read .*bin\.json"):
        read_plan(tmp_path / "bin.json")


def test_straight_plan_meets_the_budget_with_the_smallest_delta():
    for name in ("paper-1", "paper-2"):
        sc = get_scenario(name)
        plan = straight_plan(sc)
        ev = plan.evaluate()
        assert ev.feasible, ev.violations
        assert np.all(plan.delta == plan.delta[0]) and 0 < plan.delta[0] < 1
        assert ev.radar_mi >= sc.mi_min_bits and ev.radar_mi == pytest.approx(sc.mi_min_bits, rel=1e-9)
        np.testing.assert_allclose(plan.comm_power, sc.p_comm_max_w / 3)
        np.testing.assert_allclose(plan.sensing_power, sc.p_sense_max_w)
    # A budget out of reach: delta = 1, and the plan says so.
    sc = get_scenario("paper-1", mi_min_bits=1e6)
    plan = straight_plan(sc)
    assert np.all(plan.delta == 1.0)
    assert [v.constraint for v in plan.evaluate().violations] == ["radar_mi"]


# --- issue 10: strict plan arrays, absurd files, and --out safety -----------------------------
@pytest.mark.parametrize(
    "edit, match",
    [
        # item 6: no string or bool coercion inside the arrays
        (
            lambda d: d["delta"].__setitem__(2, "0.5"),
            r"plan\.delta: expected a numeric array of shape \[6\], got '0\.5' at \[2\]",
        ),
        (lambda d: d["delta"].__setitem__(0, True), r"plan\.delta: expected a numeric array .*got True at \[0\]"),
        (
            lambda d: d["comm_power"][1][2].__setitem__(0, None),
            r"plan\.comm_power: expected a numeric array of shape \[6, 3, 3\], got None at \[1, 2, 0\]",
        ),
        (lambda d: d["trajectory"][0].__setitem__(0, "0,0"), r"plan\.trajectory: expected a numeric array .*ragged"),
        # item 5: a ragged sensing_power, huge integers, deep nesting, bad text
        (
            lambda d: d["sensing_power"][3][1].pop(),
            r"plan\.sensing_power: expected a numeric array of shape \[6, 3, 2, 3\], got ragged",
        ),
        (lambda d: d["sensing_power"][3][1][0].append(1.0), r"plan\.sensing_power: .*ragged"),
        (lambda d: d["delta"].__setitem__(1, 10**400), r"plan\.delta: expected a numeric array .*integer too large"),
        (lambda d: d.update(scheme="\ud800"), r"plan\.scheme: a lone surrogate is not allowed"),
        (lambda d: d.update(scheme="a\x00b"), r"plan\.scheme: a NUL character is not allowed"),
        (lambda d: d.update(note={"x": "\udfff"}), r"plan\.note\.x: a lone surrogate is not allowed"),
        (lambda d: d.update(metrics={"sum_rate": 10**400}), r"plan\.metrics\.sum_rate: integer too large"),
        (
            lambda d: d.update(extra=[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]),
            r"plan\.extra(\[0\])+: nested too deeply",
        ),
        (lambda d: d.update(delta=[[[[[[[[[0.5]]]]]]]]]), r"plan\.delta: expected a numeric array .*nested too deeply"),
        (lambda d: d["scenario"].update(duration_s="40"), r"plan\.scenario\.duration_s: expected a number, got '40'"),
        (
            lambda d: d["scenario"]["array"].update(wavelength_m=1e-300, spacing_m=1e300),
            r"plan\.scenario\.array\.spacing_m",
        ),
    ],
)
def test_garbage_in_a_plan_is_refused_not_coerced(tmp_path, plan_dict, edit, match):
    edit(plan_dict)
    with pytest.raises(InputError, match=match):
        Plan.from_dict(plan_dict)
    with pytest.raises(InputError, match=match):
        read_plan(_write(tmp_path, plan_dict))


def test_numpy_arrays_of_the_wrong_kind_are_refused(small):
    traj, n = straight_line_trajectory(small), small.num_slots
    args = (np.full(n, 0.5), np.ones((n, 3, 3)), np.ones((n, 3, 2, 3)))
    for bad, kind in ((np.full(n, True), "bool"), (np.full(n, 0.5 + 1j), "complex128"), (np.full(n, "0.5"), "<U3")):
        with pytest.raises(
            InputError, match=rf"plan\.delta: expected a numeric array of shape \[6\], got an array of dtype {kind}"
        ):
            Plan(small, traj, bad, *args[1:])
    with pytest.raises(InputError, match=r"plan\.scenario: expected a Scenario, got \{\}"):
        Plan({}, traj, *args)
    plan = Plan(small, traj.astype(np.float32), np.full(n, 1, dtype=np.int8), *args[1:])  # any real dtype
    assert plan.trajectory.dtype == float and plan.delta.tolist() == [1.0] * n


def test_absurd_plan_files(tmp_path, plan_dict, monkeypatch):
    deep = _write(tmp_path, "[" * 100_000 + "]" * 100_000, "deep.json")
    with pytest.raises(InputError, match=r"plan: nested too deeply"):
        read_plan(deep)
    with pytest.raises(InputError, match=r"plan: Exceeds the limit \(4300 digits\)"):
        read_plan(_write(tmp_path, "1" * 5000, "digits.json"))
    with pytest.raises(InputError, match=r"plan: a NUL character is not allowed in a path"):
        read_plan(str(tmp_path / "a\x00b.json"))
    with pytest.raises(InputError, match=r"plan: the path is not valid text"):
        read_plan("\ud800.json")
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match=r"plan: cannot read .*fifo\.json' \(a FIFO, not a regular file\)"):
        read_plan(fifo)  # refused without opening (an open would block)
    import coisac_env.validate as validate

    monkeypatch.setattr(validate, "MAX_FILE_BYTES", 1000)
    with pytest.raises(InputError, match=r"plan: .*big\.json' is \d+ bytes, above the 1000-byte limit"):
        read_plan(_write(tmp_path, plan_dict, "big.json"))


def _mode(path):
    return stat.S_IMODE(os.lstat(path).st_mode)


def test_out_refuses_what_is_not_a_regular_file(tmp_path):
    text = "new\n"
    (tmp_path / "dir").mkdir()
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "file").write_text("x")
    cases = {
        tmp_path / "dir": "is a directory",
        tmp_path / "fifo": "is a FIFO",
        Path(os.devnull): "is a device",
        tmp_path / "file" / "below.json": "is not a folder",
        str(tmp_path / "nul\x00.json"): "a NUL character is not allowed in a path",
    }
    for dest, match in cases.items():
        with pytest.raises(InputError, match=re.escape(match)):
            check_output_path(dest)
        with pytest.raises(InputError, match=re.escape(match)):
            write_text_atomic(dest, text)
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)  # the device is still a device
    assert stat.S_ISFIFO(os.lstat(tmp_path / "fifo").st_mode) and (tmp_path / "dir").is_dir()
    assert sorted(os.listdir(tmp_path)) == ["dir", "fifo", "file"]  # nothing else written


def test_out_symlink_needs_force_and_then_replaces_its_target(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old\n")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    with pytest.raises(InputError, match=r"--out: '.*link\.json' is a symbolic link; refusing to replace it"):
        write_text_atomic(link, "new\n")
    assert target.read_text() == "old\n"
    assert check_output_path(link, force=True) == target.resolve()
    write_text_atomic(link, "new\n", force=True)
    assert link.is_symlink() and target.read_text() == "new\n"
    # A link to a directory is still refused with --force.
    (tmp_path / "d").mkdir()
    (tmp_path / "dlink").symlink_to(tmp_path / "d")
    with pytest.raises(InputError, match=r"is a directory"):
        check_output_path(tmp_path / "dlink", force=True)


def test_out_keeps_the_mode_of_an_existing_file_and_follows_the_umask(tmp_path):
    old = tmp_path / "old.json"
    old.write_text("{}\n")
    os.chmod(old, 0o640)
    write_json_atomic(old, {"a": 1})
    assert _mode(old) == 0o640 and json.loads(old.read_text()) == {"a": 1}
    mask = os.umask(0o027)
    try:
        write_json_atomic(tmp_path / "new.json", {"b": 2})
        write_plan(tmp_path / "sub" / "plan.json", straight_plan(get_scenario("paper-1", num_slots=4)))
    finally:
        os.umask(mask)
    assert _mode(tmp_path / "new.json") == 0o640  # 0o666 & ~0o027, as open() would give (not mkstemp's 0o600)
    assert _mode(tmp_path / "sub" / "plan.json") == 0o640
    assert sorted(os.listdir(tmp_path)) == ["new.json", "old.json", "sub"]


def test_out_within_a_folder_refuses_escapes(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    assert check_output_path(out / "ppo.json", within=out) == out / "ppo.json"
    (out / "sub").mkdir()
    assert check_output_path(out / "sub" / "x.json", within=out) == out / "sub" / "x.json"
    for name in ("../x.json", "../../../x.json", "/etc/x.json"):
        with pytest.raises(InputError, match=r"is outside the output folder"):
            check_output_path(out / name, within=out)
    (out / "esc").symlink_to(tmp_path)
    with pytest.raises(InputError, match=r"is outside the output folder"):
        check_output_path(out / "esc" / "x.json", within=out)
