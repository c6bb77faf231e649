"""Scenario: the paper's presets, the JSON form of MODEL.md, overrides and validation."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from coisac_env.errors import InputError
from coisac_env.scenario import (
    PRESETS,
    ArrayConfig,
    Scenario,
    get_scenario,
    load_scenario,
    parse_override,
    parse_pairs,
)

MODEL_MD = Path(__file__).resolve().parents[2].parent / "shared" / "MODEL.md"

# MODEL.md, "Plan files": the scenario object's keys (the format).
SCENARIO_KEYS = {
    "num_slots", "duration_s", "altitude_m", "bs_positions_m", "start_m", "end_m", "v_max_mps", "d_min_m",
    "array", "codebook", "beta0", "radar_ref_gain", "p_comm_max_w", "p_sense_max_w", "noise_uav_dbm",
    "noise_bs_dbm", "mi_min_bits",
}  # fmt: skip
ARRAY_KEYS = {"nx", "ny", "wavelength_m", "spacing_m"}
CODEBOOK_KEYS = {"q", "l", "zenith_deg", "azimuth_deg"}


@pytest.mark.parametrize("name", ["paper-1", "paper-2"])
def test_presets_hold_the_papers_shared_parameters(name):
    sc = get_scenario(name)
    assert (sc.num_uavs, sc.num_bs, sc.num_slots) == (3, 3, 40)
    assert sc.duration_s == 40.0 and sc.slot_s == 1.0
    assert (sc.array.nx, sc.array.ny, sc.array.wavelength_m, sc.array.spacing_m) == (8, 8, 0.1, 0.05)
    assert sc.array.num_elements == 64 and sc.array.spacing_wavelengths == 0.5
    assert sc.altitude_m == (80.0, 80.0, 80.0)
    assert sc.bs_positions_m == ((150.0, 250.0), (350.0, 100.0), (200.0, -75.0))
    assert (sc.v_max_mps, sc.d_min_m, sc.beta0) == (25.0, 20.0, 1.0)
    assert (sc.p_comm_max_w, sc.p_sense_max_w) == (10.0, 10.0)
    assert (sc.noise_uav_dbm, sc.noise_bs_dbm) == (-30.0, -30.0)
    assert sc.noise_uav_w == pytest.approx(1e-6, rel=1e-12) and sc.noise_bs_w == pytest.approx(1e-6, rel=1e-12)
    assert sc.mi_min_bits == 100.0
    assert (sc.codebook.q, sc.codebook.l, sc.num_beams) == (7, 16, 112)
    assert sc.codebook.zenith_deg == (0.0, 90.0) and sc.codebook.azimuth_deg == (-180.0, 180.0)
    assert sc.radar_ref_gain == 1000.0
    assert sc.max_step_m == 25.0


def test_preset_positions():
    one, two = get_scenario("paper-1"), get_scenario("paper-2")
    assert one.start_m == ((0.0, 0.0), (0.0, 150.0), (0.0, -150.0))
    assert one.end_m == ((500.0, 0.0), (500.0, 200.0), (500.0, -200.0))
    assert two.start_m == ((0.0, 250.0), (0.0, 100.0), (0.0, -50.0))
    assert two.end_m == ((500.0, 250.0), (500.0, 100.0), (500.0, -50.0))
    assert set(PRESETS) == {"paper-1", "paper-2", "paper-1-k2", "paper-1-k4"}
    assert load_scenario("paper-2") is PRESETS["paper-2"]


def test_derived_arrays_are_read_only():
    sc = get_scenario("paper-1")
    assert sc.bs_xy.shape == (3, 2) and sc.start_xy.shape == (3, 2) and sc.altitudes.shape == (3,)
    with pytest.raises(ValueError):
        sc.bs_xy[0, 0] = 1.0
    with pytest.raises(AttributeError):
        sc.num_slots = 3  # frozen


@pytest.mark.parametrize("name", ["paper-1", "paper-2"])
def test_to_dict_round_trip_and_key_set(name, random_scenario):
    import numpy as np

    scenarios = [get_scenario(name)] + [random_scenario(np.random.default_rng(s)) for s in range(3)]
    for sc in scenarios:
        data = sc.to_dict()
        assert set(data) == SCENARIO_KEYS
        assert set(data["array"]) == ARRAY_KEYS and set(data["codebook"]) == CODEBOOK_KEYS
        text = json.dumps(data, allow_nan=False)  # plain JSON
        back = Scenario.from_dict(json.loads(text))
        assert back == sc
        assert back.to_dict() == data
        assert Scenario.from_dict(json.loads(sc.to_json())) == sc


def test_key_set_equals_model_md():
    if not MODEL_MD.is_file():
        pytest.skip(f"{MODEL_MD} not present")
    text = MODEL_MD.read_text()
    block = text[text.index("Scenario object") :]
    block = block[block.index("```") + 3 :]
    block = block[: block.index("```")]
    doc = json.loads(block)
    assert set(doc) == SCENARIO_KEYS
    assert set(doc["array"]) == ARRAY_KEYS and set(doc["codebook"]) == CODEBOOK_KEYS
    assert Scenario.from_dict(doc) == get_scenario("paper-1")  # MODEL.md's example is setting 1
    assert Scenario.from_dict(doc).to_dict() == doc


def test_unknown_keys_are_ignored_and_missing_keys_defaulted():
    sc = Scenario.from_dict(
        {"num_slots": 20, "future_field": [1, 2], "array": {"nx": 4, "polarization": "h"}, "codebook": {"q": 3}}
    )
    default = Scenario()
    assert sc.num_slots == 20 and sc.array.nx == 4 and sc.codebook.q == 3
    assert sc.array.ny == default.array.ny and sc.codebook.l == default.codebook.l
    assert sc.start_m == default.start_m and sc.p_comm_max_w == default.p_comm_max_w
    assert Scenario.from_dict({}) == default
    # start_m without altitude_m: every UAV at the default 80 m.
    two = Scenario.from_dict({"start_m": [[0, 0], [0, 50]], "end_m": [[100, 0], [100, 50]]})
    assert two.altitude_m == (80.0, 80.0) and two.num_uavs == 2


def test_scalar_altitude_is_broadcast():
    sc = Scenario(altitude_m=95)
    assert sc.altitude_m == (95.0, 95.0, 95.0)


def test_with_overrides_flat_dotted_and_dict():
    sc = get_scenario("paper-1")
    flat = sc.with_overrides(p_comm_max_w=18, num_slots=30)
    assert flat.p_comm_max_w == 18.0 and flat.num_slots == 30 and isinstance(flat.num_slots, int)
    assert sc.p_comm_max_w == 10.0  # the original is untouched
    dotted = sc.with_overrides(**{"array.nx": 4, "codebook.l": 8})
    assert (dotted.array.nx, dotted.array.ny, dotted.codebook.l, dotted.codebook.q) == (4, 8, 8, 7)
    nested = sc.with_overrides(array={"ny": 2}, codebook={"zenith_deg": [10, 80]})
    assert (nested.array.nx, nested.array.ny) == (8, 2) and nested.codebook.zenith_deg == (10.0, 80.0)
    assert sc.with_overrides(array=ArrayConfig(nx=2, ny=3)).array == ArrayConfig(nx=2, ny=3)
    # A new K: altitudes follow unless given.
    k2 = sc.with_overrides(start_m=[[0, 0], [0, 100]], end_m=[[400, 0], [400, 100]])
    assert k2.num_uavs == 2 and k2.altitude_m == (80.0, 80.0)
    assert get_scenario("paper-2", **{"array.nx": 2}).array.nx == 2


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"nosuch": 1}, r"unknown scenario field 'nosuch'"),
        ({"array.nosuch": 1}, r"unknown scenario field 'array\.nosuch'"),
        ({"beta0.x": 1}, r"beta0\.x: beta0 has no sub-fields"),
    ],
)
def test_with_overrides_rejects_unknown_fields(overrides, match):
    with pytest.raises(InputError, match=match):
        get_scenario("paper-1").with_overrides(**overrides)


def test_parse_override():
    assert parse_override("array.nx=4") == ("array.nx", 4)
    assert parse_override("start_m=[[0,0],[1,1]]") == ("start_m", [[0, 0], [1, 1]])
    assert parse_override("scheme=abc") == ("scheme", "abc")
    with pytest.raises(InputError, match=r"--set: expected key=value, got 'novalue'"):
        parse_override("novalue")
    with pytest.raises(InputError, match=r"--set"):
        parse_override("=3")


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"num_slots": 1}, r"num_slots: must be >= 2, got 1"),
        ({"num_slots": 2.5}, r"num_slots: expected an integer, got 2\.5"),
        ({"num_slots": True}, r"num_slots: expected an integer, got True"),
        ({"duration_s": 0}, r"duration_s: must be > 0, got 0"),
        ({"duration_s": -4.0}, r"duration_s: must be > 0, got -4\.0"),
        ({"p_comm_max_w": 0.0}, r"p_comm_max_w: must be > 0, got 0\.0"),
        ({"p_sense_max_w": -1}, r"p_sense_max_w: must be > 0, got -1"),
        ({"v_max_mps": 0}, r"v_max_mps: must be > 0, got 0"),
        ({"beta0": -2}, r"beta0: must be > 0, got -2"),
        ({"radar_ref_gain": 0}, r"radar_ref_gain: must be > 0, got 0"),
        ({"d_min_m": -1}, r"d_min_m: must be >= 0, got -1"),
        ({"mi_min_bits": -5}, r"mi_min_bits: must be >= 0, got -5"),
        ({"array.nx": 0}, r"array\.nx: must be >= 1, got 0"),
        ({"array.ny": -3}, r"array\.ny: must be >= 1, got -3"),
        ({"array.wavelength_m": 0}, r"array\.wavelength_m: must be > 0, got 0"),
        ({"array.spacing_m": -0.05}, r"array\.spacing_m: must be > 0, got -0\.05"),
        ({"codebook.q": 0}, r"codebook\.q: must be >= 1, got 0"),
        ({"codebook.l": 0}, r"codebook\.l: must be >= 1, got 0"),
        ({"codebook.zenith_deg": [30, 30]}, r"codebook\.zenith_deg: empty range \[30\.0, 30\.0\]"),
        ({"codebook.azimuth_deg": [90, -90]}, r"codebook\.azimuth_deg: empty range \[90\.0, -90\.0\]"),
        ({"codebook.zenith_deg": [0]}, r"codebook\.zenith_deg: expected \[low, high\], got \[0\]"),
        ({"duration_s": math.nan}, r"duration_s: must be finite, got nan"),
        ({"beta0": math.inf}, r"beta0: must be finite, got inf"),
        ({"noise_uav_dbm": -math.inf}, r"noise_uav_dbm: must be finite, got -inf"),
        ({"noise_bs_dbm": "loud"}, r"noise_bs_dbm: expected a number, got 'loud'"),
        ({"altitude_m": [80, math.nan, 80]}, r"altitude_m\[1\]: must be finite, got nan"),
        ({"altitude_m": [80, 0, 80]}, r"altitude_m\[1\]: must be > 0, got 0"),
        ({"altitude_m": [80, 80]}, r"altitude_m: expected 3 altitudes \(one per UAV\), got 2"),
        ({"codebook.azimuth_deg": [0, math.inf]}, r"codebook\.azimuth_deg\[1\]: must be finite, got inf"),
        ({"num_slots": math.nan}, r"num_slots: expected an integer, got nan"),
        ({"bs_positions_m": [[0, math.nan]]}, r"bs_positions_m: must be finite"),
        ({"bs_positions_m": []}, r"bs_positions_m: expected a non-empty list of \[x, y\] points"),
        ({"bs_positions_m": [[0, 1, 2]]}, r"bs_positions_m: expected a non-empty list of \[x, y\] points"),
        ({"start_m": [[0, math.inf], [0, 150], [0, -150]]}, r"start_m: must be finite"),
        ({"end_m": [[500, 0], [500, 200]]}, r"end_m: expected 3 points, got 2"),
        ({"array": 5}, r"array: expected an object, got 5"),
    ],
)
def test_validation_names_the_field_and_value(overrides, match):
    with pytest.raises(InputError, match=match):
        get_scenario("paper-1").with_overrides(**overrides)


def test_start_and_end_separation_below_d_min():
    with pytest.raises(InputError, match=r"start_m: UAVs 0 and 1 are 15\.000 m apart, below d_min_m = 20\.0"):
        get_scenario("paper-1", start_m=[[0, 0], [0, 15], [0, -150]])
    with pytest.raises(InputError, match=r"end_m: UAVs 1 and 2 are 10\.000 m apart, below d_min_m = 20\.0"):
        get_scenario("paper-1", end_m=[[500, 0], [500, 200], [500, 210]])
    # Altitudes count: 15 m apart horizontally but 20 m vertically is 25 m, fine.
    sc = get_scenario("paper-1", start_m=[[0, 0], [0, 15], [0, -150]], altitude_m=[80, 100, 80])
    assert sc.start_m[1] == (0.0, 15.0)
    with pytest.raises(InputError, match=r"start_m: UAVs 0 and 1 are 18\.028 m apart"):
        get_scenario("paper-1", start_m=[[0, 0], [0, 15], [0, -150]], altitude_m=[80, 90, 80])


def test_unreachable_end_point_names_the_uav_and_both_distances():
    # paper-1: 25 m/s * 1 s * 39 moves = 975 m of reach.
    with pytest.raises(
        InputError,
        match=re.escape("end_m: UAV 2's end point is 1000.000 m from its start, but it can fly at most 975.000 m"),
    ):
        get_scenario("paper-1", end_m=[[500, 0], [500, 200], [1000, -150]])
    with pytest.raises(InputError, match=r"UAV 0's end point is 500\.000 m .* at most 487\.500 m"):
        get_scenario("paper-1", v_max_mps=12.5)
    assert get_scenario("paper-2", v_max_mps=500 / 39).num_uavs == 3  # exactly reachable is fine
    with pytest.raises(InputError, match=r"UAV 0's end point is 500\.000 m"):
        get_scenario("paper-2", v_max_mps=500 / 39 * (1 - 1e-6))


def test_load_scenario_from_files(tmp_path):
    path = tmp_path / "sc.json"
    path.write_text(get_scenario("paper-2").to_json())
    assert load_scenario(path) == get_scenario("paper-2")
    plan_like = tmp_path / "plan.json"
    plan_like.write_text(json.dumps({"format": "coisac-plan/1", "scenario": {"num_slots": 12}}))
    assert load_scenario(plan_like).num_slots == 12
    presets = r"\(paper-1, paper-2, paper-1-k2, paper-1-k4\)"
    with pytest.raises(InputError, match=rf"scenario: 'nope' is neither a preset {presets} nor a file"):
        load_scenario("nope")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match=r"scenario: cannot read .*bad\.json' as JSON"):
        load_scenario(bad)
    lst = tmp_path / "list.json"
    lst.write_text("[1, 2]")
    with pytest.raises(InputError, match=r"scenario: expected a JSON object, got list"):
        load_scenario(lst)


# --- issue 10: strict types, limits, absurd input (one InputError each, naming field and value) ---
HUGE = 10**400  # a 401-digit integer


@pytest.mark.parametrize(
    "overrides, match",
    [
        # item 6: strings are not numbers, and not lists
        ({"duration_s": "40"}, r"duration_s: expected a number, got '40'"),
        ({"altitude_m": "999"}, r"altitude_m: expected a number or a list of 3, got '999'"),
        ({"codebook.zenith_deg": "09"}, r"codebook\.zenith_deg: expected \[low, high\], got '09'"),
        ({"altitude_m": [80, "80", 80]}, r"altitude_m\[1\]: expected a number, got '80'"),
        ({"start_m": [[0, "0"], [0, 150], [0, -150]]}, r"start_m: expected a numeric array, got '0' at \[0, 1\]"),
        ({"bs_positions_m": "[[1, 2]]"}, r"bs_positions_m: expected a list of \[x, y\] points, got '\[\[1, 2\]\]'"),
        ({"array.nx": "8"}, r"array\.nx: expected an integer, got '8'"),
        # bools are not numbers
        ({"beta0": True}, r"beta0: expected a number, got True"),
        ({"codebook.q": np.bool_(True)}, r"codebook\.q: expected an integer, got .*True"),
        ({"end_m": [[500, 0], [500, True], [500, -200]]}, r"end_m: expected a numeric array, got True at \[1, 1\]"),
        # item 5: size limits instead of running out of memory
        ({"num_slots": 3_000_000}, r"num_slots: must be <= 10000 \(the size limit, docs/inputs\.md\), got 3000000"),
        ({"codebook.q": 100_000}, r"codebook\.q: must be <= 1024 \(the size limit.*got 100000"),
        ({"codebook": {"q": 100, "l": 100}}, r"codebook\.q: q \* l = 100 \* 100 = 10000 beams is above the limit"),
        ({"array.ny": 5000}, r"array\.ny: must be <= 1024"),
        ({"num_slots": 10_000, "codebook.q": 64, "codebook.l": 64}, r"num_slots: N \* M \* B = 122880000"),
        ({"bs_positions_m": [[float(i), 0.0] for i in range(65)]}, r"bs_positions_m: at most 64 points"),
        # item 5: a 400-digit integer anywhere
        ({"duration_s": HUGE}, r"duration_s: must be finite, got 1000.*\(too large for a float\)"),
        ({"num_slots": HUGE}, r"num_slots: must be <= 10000 .*got 1000000"),
        ({"array.nx": -HUGE}, r"array\.nx: must be >= 1, got -1000"),
        ({"altitude_m": HUGE}, r"altitude_m\[0\]: must be finite, got 1000"),
        ({"start_m": [[HUGE, 0], [0, 150], [0, -150]]}, r"start_m: expected a numeric array, got an integer too large"),
        # item 5: physically degenerate values that used to raise or give NaN
        ({"noise_uav_dbm": 1e5}, r"noise_uav_dbm: must be <= 300, got 100000\.0"),
        ({"noise_bs_dbm": -1e5}, r"noise_bs_dbm: must be >= -300, got -100000\.0"),
        ({"array.wavelength_m": 1e-300, "array.spacing_m": 1e300}, r"array\.spacing_m: must be <= 1e\+12, got 1e\+300"),
        (
            {"array.wavelength_m": 1e-300},
            r"array\.spacing_m: spacing / wavelength = 5e\+298 .* above the limit of 1e\+06",
        ),
        ({"v_max_mps": 1e300}, r"v_max_mps: must be <= 1e\+12, got 1e\+300"),
    ],
)
def test_strict_types_and_limits(overrides, match):
    with pytest.raises(InputError, match=match):
        get_scenario("paper-1").with_overrides(**overrides)
    # The same through the JSON form.
    data = get_scenario("paper-1").to_dict()
    for key, value in overrides.items():
        head, _, sub = key.partition(".")
        if sub:
            data[head] = {**data[head], sub: value}
        elif isinstance(value, dict):
            data[head] = {**data[head], **value}
        else:
            data[head] = value
    with pytest.raises(InputError, match=match):
        Scenario.from_dict(data)


def test_numbers_of_every_real_type_are_accepted_unchanged():

    sc = get_scenario(
        "paper-1", num_slots=np.int64(20), duration_s=np.float32(40.0), p_comm_max_w=12, **{"codebook.q": 4.0}
    )
    assert (sc.num_slots, sc.duration_s, sc.p_comm_max_w, sc.codebook.q) == (20, 40.0, 12.0, 4)
    assert type(sc.num_slots) is int and type(sc.duration_s) is float and type(sc.codebook.q) is int
    assert get_scenario("paper-1", start_m=np.array(get_scenario("paper-1").start_m)) == get_scenario("paper-1")
    # The limits themselves are allowed (a 1024-beam codebook, the largest array side).
    assert (
        get_scenario("paper-1", num_slots=10, **{"codebook.q": 32, "codebook.l": 32, "array.nx": 1024}).num_beams
        == 1024
    )


@pytest.mark.parametrize(
    "text, match",
    [
        ("duration_s=NaN", r"--set duration_s: must be finite, got nan"),
        ("duration_s=-Infinity", r"--set duration_s: must be finite, got -inf"),
        ("start_m=" + "[" * 5000 + "]" * 5000, r"--set start_m: nested too deeply"),
        ("start_m=" + "[" * 40 + "]" * 40, r"--set start_m(\[0\])+: nested too deeply"),
        ('scheme="\\ud800"', r"--set scheme: a lone surrogate is not allowed"),
        ('scheme="a\\u0000b"', r"--set scheme: a NUL character is not allowed"),
        ("duration_s=1" + "0" * 5000, r"--set duration_s: Exceeds the limit \(4300 digits\)"),
        ("duration_s=1" + "0" * 400, r"--set duration_s: integer too large"),
        ("a\udc80=1", r"--set: a lone surrogate is not allowed"),
    ],
)
def test_parse_override_refuses_what_json_cannot_mean(text, match):
    with pytest.raises(InputError, match=match):
        parse_override(text)
    with pytest.raises(InputError, match=match.replace("--set", "--hp")):
        parse_pairs([text], "--hp")


def test_parse_pairs_keeps_plain_strings_and_refuses_non_lists():
    assert parse_pairs(["policy=ppo", "lr=3e-4", "x=[1, 2]"], "--hp") == {"policy": "ppo", "lr": 3e-4, "x": [1, 2]}
    assert parse_pairs(None, "--set") == {}
    with pytest.raises(InputError, match=r"--set: expected a list of key=value strings, got 'a=1'"):
        parse_pairs("a=1", "--set")
    with pytest.raises(InputError, match=r"--set: expected a string, got 3"):
        parse_pairs([3], "--set")


def test_scenario_files_that_are_not_scenarios(tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError, match=r"scenario: nested too deeply"):
        load_scenario(deep)
    nested = tmp_path / "nested.json"
    nested.write_text(
        json.dumps({"num_slots": 20, "future": [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]})
    )
    with pytest.raises(InputError, match=r"scenario\.future(\[0\])+: nested too deeply"):
        load_scenario(nested)
    surrogate = tmp_path / "sur.json"
    surrogate.write_text('{"num_slots": 20, "note": "\\udc00"}')
    with pytest.raises(InputError, match=r"scenario\.note: a lone surrogate is not allowed"):
        load_scenario(surrogate)
    huge = tmp_path / "huge.json"
    huge.write_text('{"num_slots": 1' + "0" * 400 + "}")
    with pytest.raises(InputError, match=r"scenario\.num_slots: integer too large"):
        load_scenario(huge)
    with pytest.raises(InputError, match=r"scenario: a NUL character is not allowed in a path"):
        load_scenario(str(tmp_path / "a\x00b.json"))
    with pytest.raises(InputError, match=r"scenario: cannot read .* \(a directory, not a regular file\)"):
        load_scenario(tmp_path)
    with pytest.raises(InputError, match=r"scenario: expected a path, got 3"):
        get_scenario(3)
