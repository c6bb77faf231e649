"""Fuzzing the library's input boundaries: InputError or a valid result, never another exception.

``Scenario.from_dict``, ``Scenario.with_overrides``, ``get_scenario``, ``parse_pairs``,
``Plan.from_dict`` and ``read_plan`` get hostile values (hypothesis) in every field; whatever
they accept must be a sane scenario or plan, and its evaluation never feasible with a
non-finite figure.
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from fuzz_common import (
    SCENARIO_KEYS,
    SMALL,
    check_evaluation,
    check_plan,
    check_scenario,
    count,
    fuzz,
    keys,
    known_keys,
    outcome,
    plausible,
    replace_numbers,
    scalars,
    set_path,
    small_plan_dict,
    small_scenario,
    values,
)
from hypothesis import given
from hypothesis import strategies as st

from coisac_env.errors import InputError
from coisac_env.plan import Plan, read_plan, straight_plan
from coisac_env.scenario import Scenario, get_scenario, parse_pairs
from coisac_env.validate import show

BASE_PLAN = small_plan_dict()
ARRAYS = ("trajectory", "delta", "comm_power", "sensing_power")


@fuzz(250)
@given(edits=st.lists(st.tuples(known_keys, values), min_size=1, max_size=3))
def test_scenario_from_dict(edits):
    count("Scenario.from_dict")
    doc = small_scenario().to_dict()
    for key, value in edits:
        set_path(doc, key, value)
    sc = outcome(Scenario.from_dict, doc)
    if sc is not None:
        check_scenario(sc)


@fuzz(150)
@given(doc=values)
def test_scenario_from_anything(doc):
    count("Scenario.from_dict")
    sc = outcome(Scenario.from_dict, doc)
    if sc is not None:
        check_scenario(sc)


@fuzz(250)
@given(edits=st.dictionaries(known_keys, values, min_size=1, max_size=3))
def test_with_overrides(edits):
    count("with_overrides")
    sc = outcome(small_scenario().with_overrides, **edits)
    if sc is not None:
        check_scenario(sc)


@fuzz(100)
@given(edits=st.dictionaries(known_keys, plausible, min_size=1, max_size=2))
def test_with_overrides_plausible(edits):
    """Plausible values: many pass, and each accepted scenario must then be sane."""
    count("with_overrides")
    sc = outcome(small_scenario().with_overrides, **edits)
    if sc is not None:
        check_scenario(sc)
        check_plan(straight_plan(sc))


@fuzz(80)
@given(edits=st.dictionaries(keys, values, min_size=1, max_size=3))
def test_with_overrides_any_key(edits):
    count("with_overrides")
    sc = outcome(small_scenario().with_overrides, **edits)
    if sc is not None:
        check_scenario(sc)


@fuzz(100)
@given(
    name=st.one_of(
        st.sampled_from(["paper-1", "paper-2", "paper-9", "", ".", "/", "/dev/null", "a\x00b", "\ud800"]),
        st.text(max_size=10),
    ),
    edits=st.dictionaries(st.sampled_from(SCENARIO_KEYS), scalars, max_size=2),
)
def test_get_scenario(name, edits):
    count("get_scenario")
    sc = outcome(get_scenario, name, **edits)
    if sc is not None:
        check_scenario(sc)


def _dumps(value) -> str:
    """JSON text of a generated value (Python's own tokens for NaN; ``str`` for what JSON cannot hold)."""
    try:
        return json.dumps(value, default=str)
    except (ValueError, RecursionError):
        return show(value)


pair_text = st.one_of(
    st.text(max_size=30),
    st.builds(lambda k, v: f"{k}={v}", keys, st.text(max_size=20)),
    st.builds(lambda k, v: f"{k}={_dumps(v)}", keys, values),
    st.builds(lambda k, d: f"{k}=" + "[" * d + "]" * d, keys, st.integers(1, 5000)),
    st.builds(lambda k, n: f"{k}=1" + "0" * n, keys, st.integers(300, 6000)),
)


@fuzz(200)
@given(items=st.lists(pair_text, max_size=4))
def test_parse_pairs_then_overrides(items):
    """``--set`` text end to end: parse_pairs, then with_overrides."""
    count("parse_pairs")
    pairs = outcome(parse_pairs, items, "--set")
    if pairs is None:
        return
    assert isinstance(pairs, dict) and all(isinstance(k, str) for k in pairs)
    json.dumps(pairs, allow_nan=False)  # whatever parses is strict JSON
    sc = outcome(small_scenario().with_overrides, **pairs)
    if sc is not None:
        check_scenario(sc)


@st.composite
def plan_edits(draw):
    """A valid small plan with one to three hostile edits."""
    doc = copy.deepcopy(BASE_PLAN)
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["element", "array", "ragged", "scenario", "top", "scale", "drop"]))
        name = draw(st.sampled_from(ARRAYS))
        if kind == "element":
            arr = np.asarray(BASE_PLAN[name])
            idx = tuple(int(draw(st.integers(0, s - 1))) for s in arr.shape)
            target = doc.get(name)
            for i in idx[:-1]:
                target = target[i] if isinstance(target, list) and i < len(target) else None
                if target is None:
                    break
            if isinstance(target, list) and idx[-1] < len(target):
                target[idx[-1]] = draw(values)
        elif kind == "array":
            doc[name] = draw(values)
        elif kind == "ragged":
            target = doc.get(name)
            while isinstance(target, list) and target and isinstance(target[0], list) and draw(st.booleans()):
                target = target[0]
            if isinstance(target, list) and target:
                target.pop() if draw(st.booleans()) else target.append(draw(scalars))
        elif kind == "scenario" and isinstance(doc.get("scenario"), dict):
            set_path(doc["scenario"], draw(keys), draw(values))
        elif kind == "top":
            doc[
                draw(st.sampled_from(["format", "scheme", "metrics", "extra", "scenario", draw(st.text(max_size=5))]))
            ] = draw(values)
        elif kind == "scale":  # extreme but finite numbers: the evaluator must stay honest
            factor = draw(st.sampled_from([1e300, -1e300, 1e-300, 1e154, 1e308]))
            with np.errstate(over="ignore"):
                doc[name] = (np.asarray(BASE_PLAN[name]) * factor).tolist()
        else:
            doc.pop(draw(st.sampled_from([*ARRAYS, "scenario", "format", "scheme"])), None)
    return doc


@fuzz(300)
@given(doc=plan_edits())
def test_plan_from_dict(doc):
    count("Plan.from_dict")
    plan = outcome(Plan.from_dict, doc)
    if plan is not None:
        check_plan(plan)


@fuzz(100)
@given(
    name=st.sampled_from(ARRAYS),
    factor=st.sampled_from([1e300, 1e200, 1e154, 1e100, -1e300, 1e-300]),
    where=st.integers(0, 3),
)
def test_evaluate_extreme_values_is_never_nan_feasible(name, factor, where):
    """Finite but absurd plan values: any non-finite figure comes with a violation."""
    count("evaluate")
    doc = copy.deepcopy(BASE_PLAN)
    arr = np.asarray(doc[name])
    with np.errstate(over="ignore"):
        arr[where] = arr[where] * factor if np.any(arr[where]) else factor
    doc[name] = arr.tolist()
    plan = outcome(Plan.from_dict, doc)
    if plan is not None:
        check_plan(plan)


SNIPPETS = [
    "NaN", "Infinity", "-Infinity", "1e999", "1" + "0" * 400, "1" + "0" * 5000, '"\\ud800"', '"\\u0000"',
    "[" * 3000, "]" * 50, "true", '"0.5"', "null", "{}", "[]", "\x00", "\ufeff", ",", ":", '"', "\\",
]  # fmt: skip


@st.composite
def plan_texts(draw):
    """A valid plan file's text, cut or spliced with hostile tokens; or raw bytes."""
    text = json.dumps(BASE_PLAN)
    kind = draw(st.sampled_from(["splice", "truncate", "bytes", "replace-number"]))
    if kind == "bytes":
        return draw(st.binary(max_size=200))
    if kind == "truncate":
        return text[: draw(st.integers(0, len(text)))].encode()
    if kind == "replace-number":
        return replace_numbers(draw, text, SNIPPETS).encode("utf-8", "surrogatepass")
    pos = draw(st.integers(0, len(text)))
    return (text[:pos] + draw(st.sampled_from(SNIPPETS)) + text[pos:]).encode("utf-8", "surrogatepass")


@fuzz(200)
@given(data=plan_texts())
def test_read_plan_on_malformed_files(tmp_path, data):
    count("read_plan")
    path = tmp_path / "plan.json"
    path.write_bytes(data)
    plan = outcome(read_plan, path)
    if plan is not None:
        check_plan(plan)


def test_the_base_cases_are_valid():
    """The fuzzers start from valid documents (else every case would be a trivial InputError)."""
    check_plan(Plan.from_dict(copy.deepcopy(BASE_PLAN)))
    check_scenario(Scenario.from_dict(small_scenario().to_dict()))
    assert small_scenario().num_slots == SMALL["num_slots"]
    with pytest.raises(InputError):
        Plan.from_dict({**BASE_PLAN, "delta": [math.nan] * 4})
    check_evaluation(Plan.from_dict(BASE_PLAN))
