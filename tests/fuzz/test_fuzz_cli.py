"""Fuzzing the ``coisac`` command line in-process: exit 2 with one ``coisac: error:`` line, or exit 0
with a valid result (strict JSON, a readable plan file, never feasible with a non-finite figure).

The commands: ``evaluate`` (with and without ``--json``) on malformed plan files, ``scenario
show`` and ``plan straight`` with hostile ``--set`` values, ``plan straight --out`` on every
kind of destination, and a list of hand-made malformed files (each a named case, also given
to ``plot``).
"""

from __future__ import annotations

import json
import os
import stat
import tempfile

import numpy as np
import pytest
from fuzz_common import (
    BASE_PLAN_TEXT,
    check_cli,
    check_plan,
    check_scenario,
    count,
    fuzz,
    keys,
    known_keys,
    plausible,
    replace_numbers,
    small_plan_dict,
    small_scenario,
    strict_loads,
    values,
)
from hypothesis import given
from hypothesis import strategies as st

from coisac_env.cli import main
from coisac_env.plan import read_plan
from coisac_env.scenario import Scenario
from coisac_env.validate import show


def run(capsys, argv):
    capsys.readouterr()
    status = main(argv)
    out, err = capsys.readouterr()
    return status, out, err


def check_evaluate_output(out: str, as_json: bool) -> None:
    if as_json:
        doc = strict_loads(out)
        if doc["feasible"]:
            assert doc["sum_rate"] is not None and doc["radar_mi"] is not None
            assert all(x is not None for x in doc["rate_per_slot"])
            assert doc["violations"] == []
    else:
        assert out.startswith("plan: scheme=")


@pytest.fixture(scope="module")
def workdir():
    with tempfile.TemporaryDirectory(prefix="coisac-fuzz-") as d:
        yield d


def _new_path(workdir, name="case"):
    fd, path = tempfile.mkstemp(prefix=f"{name}-", suffix=".json", dir=workdir)
    os.close(fd)
    return path


# --- evaluate on generated files --------------------------------------------------------------
SNIPPETS = [
    "NaN", "Infinity", "-Infinity", "1e999", "1" + "0" * 400, '"\\ud800"', '"\\u0000"', "[" * 2000,
    "true", '"0.5"', "null", "{}", "[]", "1e308", "-1e308", "5e-324", '"x"',
]  # fmt: skip


@st.composite
def plan_files(draw):
    """Bytes of a plan file: the valid small plan with numbers replaced or text spliced in, or junk."""
    text = BASE_PLAN_TEXT
    kind = draw(st.sampled_from(["number", "number", "splice", "truncate", "bytes"]))
    if kind == "bytes":
        return draw(st.binary(max_size=100))
    if kind == "truncate":
        return text[: draw(st.integers(0, len(text)))].encode()
    if kind == "splice":
        pos = draw(st.integers(0, len(text)))
        return (text[:pos] + draw(st.sampled_from(SNIPPETS)) + text[pos:]).encode("utf-8", "surrogatepass")
    return replace_numbers(draw, text, SNIPPETS).encode("utf-8", "surrogatepass")


@fuzz(150)
@given(data=plan_files(), as_json=st.booleans())
def test_evaluate_on_generated_files(capsys, workdir, data, as_json):
    count("cli evaluate")
    path = _new_path(workdir)
    with open(path, "wb") as fh:
        fh.write(data)
    status, out, err = run(capsys, ["evaluate", path] + (["--json"] if as_json else []))
    if check_cli(status, out, err):
        check_evaluate_output(out, as_json)
        check_plan(read_plan(path))


@st.composite
def plan_docs(draw):
    """A plan document with a few hostile values in arrays and scenario (written as Python's JSON)."""
    doc = small_plan_dict()
    for _ in range(draw(st.integers(1, 2))):
        if draw(st.booleans()):
            name = draw(st.sampled_from(["trajectory", "delta", "comm_power", "sensing_power"]))
            arr = np.asarray(doc[name], dtype=object)
            flat = arr.reshape(-1)
            flat[draw(st.integers(0, flat.size - 1))] = draw(values)
            doc[name] = arr.tolist()
        else:
            key = draw(known_keys)
            head, _, sub = key.partition(".")
            value = draw(values)
            if sub:
                doc["scenario"][head] = {**doc["scenario"][head], sub: value}
            else:
                doc["scenario"][head] = value
    return doc


def _dumps(doc) -> bytes:
    try:
        return json.dumps(doc, default=str).encode("utf-8", "surrogatepass")
    except (ValueError, RecursionError):
        return b"{}"


@fuzz(150)
@given(doc=plan_docs(), as_json=st.booleans())
def test_evaluate_on_hostile_values(capsys, workdir, doc, as_json):
    count("cli evaluate")
    path = _new_path(workdir)
    with open(path, "wb") as fh:
        fh.write(_dumps(doc))
    status, out, err = run(capsys, ["evaluate", path] + (["--json"] if as_json else []))
    if check_cli(status, out, err):
        check_evaluate_output(out, as_json)


# --- --set ----------------------------------------------------------------------------------
def _set_text(key, value) -> str:
    try:
        return f"{key}={json.dumps(value, default=str)}"
    except (ValueError, RecursionError):
        return f"{key}={show(value)}"


set_items = st.one_of(
    st.builds(_set_text, known_keys, values),
    st.builds(_set_text, known_keys, plausible),
    st.builds(_set_text, keys, values),
    st.builds(lambda k, v: f"{k}={v}", known_keys, st.text(max_size=12)),
    st.text(max_size=20),
)


@pytest.fixture(scope="module")
def small_file(workdir):
    path = os.path.join(workdir, "small-scenario.json")
    with open(path, "w") as fh:
        fh.write(small_scenario().to_json())
    return path


@fuzz(150)
@given(items=st.lists(set_items, min_size=1, max_size=3))
def test_scenario_show_with_set(capsys, small_file, items):
    count("cli scenario show")
    argv = ["scenario", "show", small_file]
    for item in items:
        argv += ["--set", item]
    status, out, err = run(capsys, argv)
    if check_cli(status, out, err):
        check_scenario(Scenario.from_dict(strict_loads(out)))


@fuzz(60)
@given(items=st.lists(st.builds(_set_text, known_keys, plausible), min_size=1, max_size=2))
def test_plan_straight_with_plausible_set(capsys, workdir, small_file, items):
    """Plausible values: many pass; each written plan must then be valid and honestly evaluated."""
    count("cli plan straight")
    out_path = os.path.join(tempfile.mkdtemp(dir=workdir), "plan.json")
    argv = ["plan", "straight", "--scenario", small_file, "--out", out_path]
    for item in items:
        argv += ["--set", item]
    status, out, err = run(capsys, argv)
    if check_cli(status, out, err):
        check_plan(read_plan(out_path))
        status, out, err = run(capsys, ["evaluate", out_path, "--json"])
        assert check_cli(status, out, err)
        check_evaluate_output(out, as_json=True)
    else:
        assert not os.path.exists(out_path)


@fuzz(120)
@given(
    items=st.lists(set_items, min_size=1, max_size=2),
    mi=st.one_of(st.none(), st.sampled_from(["0", "1e999", "nan", "-1", "0.1", "x"])),
)
def test_plan_straight_with_set(capsys, workdir, small_file, items, mi):
    count("cli plan straight")
    out_path = os.path.join(tempfile.mkdtemp(dir=workdir), "plan.json")
    argv = ["plan", "straight", "--scenario", small_file, "--out", out_path]
    for item in items:
        argv += ["--set", item]
    if mi is not None:
        argv += ["--mi-min", mi]
    status, out, err = run(capsys, argv)
    if check_cli(status, out, err):
        assert out.startswith("wrote ")
        plan = read_plan(out_path)
        check_plan(plan)
        assert stat.S_IMODE(os.stat(out_path).st_mode) == 0o666 & ~_umask()
    else:
        assert not os.path.exists(out_path)  # nothing written on bad input


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# --- --out destinations ---------------------------------------------------------------------
DESTINATIONS = [
    "new",
    "existing",
    "dir",
    "fifo",
    "link",
    "dangling-link",
    "link-to-dir",
    "devnull",
    "nul",
    "under-file",
    "deep-new",
]


def _destination(root: str, kind: str) -> str:
    base = os.path.join(root, kind)
    if kind == "existing":
        with open(base, "w") as fh:
            fh.write("old\n")
        os.chmod(base, 0o640)
    elif kind == "dir":
        os.mkdir(base)
    elif kind == "fifo":
        os.mkfifo(base)
    elif kind == "link":
        with open(base + ".target", "w") as fh:
            fh.write("old\n")
        os.symlink(base + ".target", base)
    elif kind == "dangling-link":
        os.symlink(base + ".nowhere", base)
    elif kind == "link-to-dir":
        os.mkdir(base + ".d")
        os.symlink(base + ".d", base)
    elif kind == "devnull":
        return os.devnull
    elif kind == "nul":
        return base + "\x00x"
    elif kind == "under-file":
        with open(base, "w") as fh:
            fh.write("x")
        return os.path.join(base, "plan.json")
    elif kind == "deep-new":
        return os.path.join(base, "a", "b", "plan.json")
    return base


@fuzz(60)
@given(kind=st.sampled_from(DESTINATIONS), force=st.booleans())
def test_plan_straight_out_destinations(capsys, workdir, kind, force):
    count("cli --out")
    root = tempfile.mkdtemp(dir=workdir)
    dest = _destination(root, kind)
    before = {name: os.lstat(os.path.join(root, name)).st_mode for name in os.listdir(root)}
    argv = ["plan", "straight", "--scenario", "paper-1", "--set", "num_slots=4", "--set", "codebook.q=2", "--out", dest]
    status, out, err = run(capsys, argv + (["--force"] if force else []))
    ok = check_cli(status, out, err)
    expect_ok = kind in ("new", "existing", "deep-new") or (force and kind in ("link", "dangling-link"))
    assert ok == expect_ok, (kind, force, err)
    if ok:
        real = os.path.realpath(dest)
        assert stat.S_ISREG(os.stat(real).st_mode) and read_plan(real).scheme == "straight"
        if kind == "existing":
            assert stat.S_IMODE(os.stat(real).st_mode) == 0o640
        if kind in ("link", "dangling-link"):
            assert os.path.islink(dest)
    else:
        after = {name: os.lstat(os.path.join(root, name)).st_mode for name in os.listdir(root)}
        assert after == before  # nothing created, nothing replaced
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)


# --- named malformed files -------------------------------------------------------------------
def _doc(edit):
    doc = small_plan_dict()
    edit(doc)
    return json.dumps(doc).encode()


MALFORMED = {
    "empty": b"",
    "whitespace": b"   \n",
    "bom": "\ufeff".encode() + BASE_PLAN_TEXT.encode(),
    "utf16": BASE_PLAN_TEXT.encode("utf-16"),
    "latin1": b'{"format": "coisac-plan/1", "scheme": "\xe9"}',
    "deep-list": b"[" * 5000 + b"]" * 5000,
    "deep-dict": b'{"a":' * 5000 + b"1" + b"}" * 5000,
    "deep-extra": _doc(lambda d: d.update(extra=[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]]])),
    "huge-int-5000": b"1" + b"0" * 5000,
    "huge-int-delta": _doc(lambda d: d["delta"].__setitem__(0, 10**400)),
    "huge-int-num-slots": _doc(lambda d: d["scenario"].update(num_slots=10**400)),
    "nan-token": BASE_PLAN_TEXT.replace('"delta": [', '"delta": [NaN, ', 1).encode(),
    "infinity-scenario": _doc(lambda d: d["scenario"].update(beta0=float("inf"))),
    "string-in-delta": _doc(lambda d: d["delta"].__setitem__(1, "0.5")),
    "true-in-trajectory": _doc(lambda d: d["trajectory"][0][0].__setitem__(0, True)),
    "null-in-power": _doc(lambda d: d["comm_power"][0][0].__setitem__(0, None)),
    "ragged-sensing": _doc(lambda d: d["sensing_power"][1][0].pop()),
    "sensing-flat-beams": _doc(
        lambda d: d.update(sensing_power=np.asarray(d["sensing_power"]).reshape(4, 2, 4).tolist())
    ),
    "surrogate-scheme": _doc(lambda d: d.update(scheme="\ud800")),
    "surrogate-key": _doc(lambda d: d.update({"\udc80": 1})),
    "nul-scheme": _doc(lambda d: d.update(scheme="\x00")),
    "scheme-number": _doc(lambda d: d.update(scheme=3)),
    "scenario-list": _doc(lambda d: d.update(scenario=[1])),
    "string-duration": _doc(lambda d: d["scenario"].update(duration_s="40")),
    "string-altitude": _doc(lambda d: d["scenario"].update(altitude_m="999")),
    "string-zenith": _doc(lambda d: d["scenario"]["codebook"].update(zenith_deg="09")),
    "bool-nx": _doc(lambda d: d["scenario"]["array"].update(nx=True)),
    "degenerate-array": _doc(lambda d: d["scenario"]["array"].update(wavelength_m=1e-300, spacing_m=1e300)),
    "huge-noise": _doc(lambda d: d["scenario"].update(noise_uav_dbm=1e5)),
    "huge-codebook": _doc(lambda d: d["scenario"].update(codebook={"q": 100000})),
    "huge-slots": _doc(lambda d: d["scenario"].update(num_slots=3000000)),
    "delta-1e308": _doc(lambda d: d["delta"].__setitem__(0, 1e308)),
    "power-1e308": _doc(lambda d: d["comm_power"][0][0].__setitem__(0, 1e308)),
    "traj-1e300": _doc(lambda d: d["trajectory"][1][0].__setitem__(0, 1e300)),
    "sensing-1e308": _doc(lambda d: d["sensing_power"][0][0][0].__setitem__(0, 1e308)),
    "tiny-values": _doc(lambda d: d.update(comm_power=(np.asarray(d["comm_power"]) * 1e-300).tolist())),
    "negative-zero-power": _doc(lambda d: d["comm_power"][0][0].__setitem__(0, -0.0)),
    "metrics-nan": BASE_PLAN_TEXT.replace("{", '{"metrics": {"sum_rate": NaN}, ', 1).encode(),
    "format-missing": _doc(lambda d: d.pop("format")),
    "a-list": b"[1, 2, 3]",
    "a-string": b'"coisac-plan/1"',
}


@pytest.mark.parametrize("as_json", [False, True])
@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_named_malformed_files(capsys, workdir, name, as_json):
    count("cli malformed file")
    path = _new_path(workdir, name)
    with open(path, "wb") as fh:
        fh.write(MALFORMED[name])
    status, out, err = run(capsys, ["evaluate", path] + (["--json"] if as_json else []))
    if check_cli(status, out, err):
        check_evaluate_output(out, as_json)
        check_plan(read_plan(path))
    if name.startswith(("string-", "true-", "null-", "huge-", "deep-", "surrogate-", "nul-", "nan-", "degenerate")):
        assert status == 2, (name, out)  # garbage is refused, never coerced
    if name in ("delta-1e308", "power-1e308", "sensing-1e308") and as_json:
        assert status == 0 and strict_loads(out)["feasible"] is False  # evaluated; non-finite -> violation


@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_plot_on_named_malformed_files(capsys, workdir, name):
    """``coisac plot`` reads plans through the same boundary: one-line error, or a figure."""
    count("cli plot")
    path = _new_path(workdir, name)
    with open(path, "wb") as fh:
        fh.write(MALFORMED[name])
    fig = os.path.join(tempfile.mkdtemp(dir=workdir), "fig.svg")
    status, out, err = run(capsys, ["plot", f"x={path}", "--out", fig])
    if check_cli(status, out, err):
        with open(fig, "rb") as fh:
            assert b"<svg" in fh.read(4096)
    else:
        assert not os.path.exists(fig)
