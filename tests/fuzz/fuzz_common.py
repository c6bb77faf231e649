"""Shared pieces of the fuzz suite: a small valid scenario and plan, strategies for hostile values,
mutations of valid documents, and the checks every outcome must pass.

The contract under test (issue 10, docs/inputs.md): for any input, the library either raises
``InputError`` or returns a valid object; an evaluation is never feasible with a non-finite
figure; the CLI either exits 2 with exactly one stderr line ``coisac: error: ...`` or exits 0
with a valid result.
"""

from __future__ import annotations

import collections
import json
import math
import os

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from coisac_env.errors import InputError
from coisac_env.plan import Plan, straight_plan
from coisac_env.scenario import Scenario, get_scenario
from coisac_env.validate import MAX_BEAMS, MAX_BS, MAX_PLAN_VALUES, MAX_SLOTS, MAX_UAVS

#: ``COISAC_FUZZ_SCALE=10`` runs ten times the cases, with random (not fixed) seeds: a deeper
#: local hunt. The default (1) is the CI suite: fixed seeds, the same cases on every run.
SCALE = int(os.environ.get("COISAC_FUZZ_SCALE", "1"))


def fuzz(max_examples: int) -> settings:
    """Hypothesis settings for one fuzz test: ``max_examples`` cases (times :data:`SCALE`)."""
    return settings(
        max_examples=max_examples * SCALE,
        deadline=None,
        derandomize=SCALE == 1,
        database=None,  # nothing written to .hypothesis/
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large],
    )


CASES: collections.Counter[str] = collections.Counter()
#: Of those, the cases the library accepted (a valid result, checked): a fuzzer that only ever
#: produced InputError would test little.
ACCEPTED: collections.Counter[str] = collections.Counter()
_CURRENT: list[str] = [""]


def count(kind: str) -> None:
    """One generated case of ``kind`` (summed in the terminal summary)."""
    CASES[kind] += 1
    _CURRENT[0] = kind


#: A small scenario: every fuzz case evaluates in milliseconds.
SMALL = dict(
    num_slots=4,
    duration_s=4.0,
    altitude_m=[80.0, 90.0],
    bs_positions_m=[[50.0, 40.0], [80.0, -30.0]],
    start_m=[[0.0, 0.0], [0.0, 40.0]],
    end_m=[[60.0, 0.0], [60.0, 40.0]],
    array={"nx": 2, "ny": 2, "wavelength_m": 0.1, "spacing_m": 0.05},
    codebook={"q": 2, "l": 2, "zenith_deg": [0.0, 90.0], "azimuth_deg": [-180.0, 180.0]},
    mi_min_bits=0.5,
    v_max_mps=100.0,
)


def small_scenario() -> Scenario:
    return get_scenario("paper-1", **SMALL)


def small_plan_dict() -> dict:
    return straight_plan(small_scenario()).to_dict()


#: The small plan as a file's text.
BASE_PLAN_TEXT = json.dumps(small_plan_dict())


# --- hostile values ---------------------------------------------------------------------------
NASTY_FLOATS = [math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -0.0, 1e300, 1e-300, 1e12, 1e13]
NASTY_INTS = [10**400, -(10**400), 2**63, 2**1024, -1, 0, 1, 2, 3_000_000, 10**20, MAX_SLOTS, MAX_SLOTS + 1]
NASTY_STRINGS = ["0.5", "true", "", "\ud800", "a\x00b", "NaN", "[1, 2]", "09", "\udcff", "1e5", " 40 ", "null"]


def nest(depth: int, leaf=1) -> list:
    out = leaf
    for _ in range(depth):
        out = [out]
    return out


scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e3, max_value=1e3),
    st.text(max_size=8),
    st.sampled_from(NASTY_FLOATS),
    st.sampled_from(NASTY_INTS),
    st.sampled_from(NASTY_STRINGS),
    st.complex_numbers(max_magnitude=10),
)
#: Values a field might plausibly take (so that many cases pass validation and get checked).
plausible = st.one_of(
    st.floats(min_value=0.01, max_value=200.0),
    st.integers(1, 12),
    st.lists(st.floats(min_value=50.0, max_value=120.0), min_size=1, max_size=3),
    st.lists(st.lists(st.floats(min_value=-100.0, max_value=100.0), min_size=2, max_size=2), min_size=1, max_size=3),
    st.builds(lambda a, b: [a, a + b], st.floats(-180.0, 90.0), st.floats(1.0, 90.0)),
    st.fixed_dictionaries({"nx": st.integers(1, 6), "ny": st.integers(1, 6)}),
    st.fixed_dictionaries({"q": st.integers(1, 5), "l": st.integers(1, 5)}),
)
#: numpy arrays (the library's callers pass them): any dtype, 0-d to 3-d.
arrays = hnp.arrays(
    dtype=st.sampled_from(
        [np.float64, np.float32, np.int64, np.bool_, np.complex128, np.dtype("U3"), np.dtype(object)]
    ),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, max_side=4),
    elements=None,
)
values = st.one_of(
    plausible,
    scalars,
    arrays,
    st.recursive(
        scalars,
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
        max_leaves=12,
    ),
    st.integers(1, 3000).map(nest),
    st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=3), max_size=4),
)

#: Keys of the scenario object, nested ones dotted.
SCENARIO_KEYS = [
    "num_slots", "duration_s", "altitude_m", "bs_positions_m", "start_m", "end_m", "v_max_mps", "d_min_m",
    "array", "codebook", "beta0", "radar_ref_gain", "p_comm_max_w", "p_sense_max_w", "noise_uav_dbm",
    "noise_bs_dbm", "mi_min_bits", "array.nx", "array.ny", "array.wavelength_m", "array.spacing_m",
    "codebook.q", "codebook.l", "codebook.zenith_deg", "codebook.azimuth_deg",
]  # fmt: skip
known_keys = st.sampled_from(SCENARIO_KEYS)
JUNK_KEYS = ["", ".", "array.", "beta0.x", "nosuch", "a\nb", "\ud800", "array.nosuch", "codebook.q.x", "x\x00"]
keys = st.one_of(known_keys, st.sampled_from(JUNK_KEYS), st.text(max_size=6))


def set_path(doc: dict, key: str, value) -> None:
    """``doc[key] = value`` with ``array.nx`` addressing a nested field (a non-dict parent is replaced)."""
    head, _, sub = key.partition(".")
    if sub:
        parent = doc.get(head)
        doc[head] = {**parent, sub: value} if isinstance(parent, dict) else {sub: value}
    else:
        doc[head] = value


# --- checks -----------------------------------------------------------------------------------
def check_scenario(sc: Scenario) -> None:
    """A scenario that validation let through is sane: sizes within limits, finite, strict JSON."""
    assert isinstance(sc, Scenario)
    assert 2 <= sc.num_slots <= MAX_SLOTS and 1 <= sc.num_uavs <= MAX_UAVS and 1 <= sc.num_bs <= MAX_BS
    assert 1 <= sc.num_beams <= MAX_BEAMS and sc.num_slots * sc.num_bs * sc.num_beams <= MAX_PLAN_VALUES
    stack = list(sc.to_dict().items())
    while stack:
        name, value = stack.pop()
        if isinstance(value, dict):
            stack += [(f"{name}.{k}", v) for k, v in value.items()]
        elif isinstance(value, list):
            stack += [(f"{name}[{i}]", v) for i, v in enumerate(value)]
        else:  # every leaf a finite int or float: nothing coerced from a string or a bool
            assert type(value) in (int, float) and math.isfinite(value), (name, value)
    assert math.isfinite(sc.noise_uav_w) and sc.noise_uav_w > 0 and math.isfinite(sc.noise_bs_w) and sc.noise_bs_w > 0
    assert Scenario.from_dict(json.loads(sc.to_json())) == sc  # strict JSON round trip


def check_evaluation(plan: Plan) -> None:
    """Never feasible with a non-finite figure; the metrics are strict JSON."""
    ev = plan.evaluate()
    doc = ev.to_dict()
    json.dumps(doc, allow_nan=False)
    figures = np.concatenate(
        [[ev.sum_rate, ev.radar_mi], np.ravel(ev.rate_per_slot), np.ravel(ev.rate_per_uav), np.ravel(ev.mi_per_slot)]
    )
    if not np.all(np.isfinite(figures)):
        assert not ev.feasible and ev.violations and doc["feasible"] is False
    if doc["feasible"]:
        assert doc["sum_rate"] is not None and doc["radar_mi"] is not None


def check_plan(plan: Plan) -> None:
    assert isinstance(plan, Plan)
    check_scenario(plan.scenario)
    for arr in (plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power):
        assert arr.dtype == float and np.all(np.isfinite(arr))
    assert np.all(plan.comm_power >= 0) and np.all(plan.sensing_power >= 0)
    json.dumps(plan.to_dict(), allow_nan=False)
    check_evaluation(plan)


def outcome(func, *args, **kwargs):
    """Call ``func``: its result, or None when it raised InputError (any other exception propagates)."""
    try:
        out = func(*args, **kwargs)
    except InputError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, msg
        return None
    ACCEPTED[_CURRENT[0]] += 1
    return out


def check_cli(status: int, out: str, err: str) -> bool:
    """Exit 2 with one ``coisac: error:`` line, or exit 0 with nothing on stderr; True when 0."""
    assert "Traceback" not in err and "Traceback" not in out
    if status == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("coisac: error: "), err
        return False
    assert status == 0, (status, err)
    assert err == "", err
    ACCEPTED[_CURRENT[0]] += 1
    return True


def strict_loads(text: str):
    def refuse(token):
        raise AssertionError(f"non-JSON token {token} in the output")

    return json.loads(text, parse_constant=refuse)


def replace_numbers(draw, text: str, snippets: list[str]) -> str:
    """``text`` with 1-3 of its numbers (from a random point on) replaced by drawn snippets."""
    for _ in range(draw(st.integers(1, 3))):
        start = draw(st.integers(0, len(text) - 1))
        pos = next((i for i in range(start, len(text)) if text[i].isdigit()), None)
        if pos is None:
            break
        end = pos
        while end < len(text) and (text[end].isdigit() or text[end] in ".e-+"):
            end += 1
        text = text[:pos] + draw(st.sampled_from(snippets)) + text[end:]
    return text
