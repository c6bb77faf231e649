"""``coisac sweep``: a tiny grid in-process, a spec file, the cache on rerun, one-line errors."""

from __future__ import annotations

import csv
import json

import pytest

from coisac_env.cli import main
from coisac_env.plan import read_plan

TINY_SET = ["--set", "num_slots=6", "--set", "array.nx=4", "--set", "array.ny=4", "--set", "codebook.q=3",
            "--set", "codebook.l=4", "--mi-min", "2"]  # fmt: skip


def test_grid_sweep_and_rerun(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["sweep", *TINY_SET, "--scheme", "static", "--grid", "p_max_w=5,10", "--search", "none",
            "--max-iter", "1", "--workers", "1", "--no-progress", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    first = capsys.readouterr().out
    assert "2 points (2 solved, 0 from the cache)" in first and "2 feasible, 0 failed" in first
    with open(out / "points.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["p_max_w"]) for r in rows] == [5.0, 10.0]
    for r in rows:
        ev = read_plan(out / r["plan"]).evaluate()
        assert float(r["sum_rate"]) == ev.sum_rate and r["feasible"] == "true"
    assert float(rows[1]["sum_rate"]) > float(rows[0]["sum_rate"])  # more power, more rate (static path)
    assert main(args) == 0
    assert "2 points (0 solved, 2 from the cache)" in capsys.readouterr().out


def test_spec_file(tmp_path, capsys):
    spec = {
        "base": {
            "set": {"num_slots": 6, "array.nx": 4, "array.ny": 4, "codebook.q": 3, "codebook.l": 4, "mi_min_bits": 2.0},
            "options": {"search": "none", "max_iter": 1},
            "scheme": "static",
        },
        "points": [{"seed": 3}],
        "grid": {"seed": [1]},
    }
    f = tmp_path / "spec.json"
    f.write_text(json.dumps(spec))
    assert main(["sweep", str(f), "--workers", "1", "--no-progress", "--out", str(tmp_path / "o")]) == 0
    data = json.loads((tmp_path / "o" / "points.json").read_text())
    assert [d["seed"] for d in data] == [1, 3]
    assert data[0]["sum_rate"] == data[1]["sum_rate"]  # the solver is deterministic: seeds replicate


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--grid", "p_max_w="], "--grid: expected key=v1,v2"),
        (["--grid", "bogus=1"], "unknown scenario field 'bogus'"),
        (["--scheme", "nope"], "scheme: expected one of"),
        (["--workers", "0", "--scheme", "static"], "--workers: expected a positive integer"),
        (["--backend", "slurm", "--scheme", "static"], "invalid choice"),
        (["--address", "x:1", "--scheme", "static"], "--address: only with --backend ray"),
        (["--scheme", "static", "--grid", "scheme=static"], "--scheme: scheme is also in --grid"),
        (["/nonexistent/spec.json"], "SPEC: '/nonexistent/spec.json': no such file"),
        ([], "give a SPEC file or at least one --grid"),
    ],
)
def test_bad_input_is_one_line(tmp_path, capsys, argv, needle):
    assert main(["sweep", *argv, "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("coisac: error:") and err.count("\n") == 1 and needle in err


def test_bad_spec_content(tmp_path, capsys):
    f = tmp_path / "spec.json"
    for content, needle in ((json.dumps([1]), "expected an object"), ("{", "not valid JSON"),
                            (json.dumps({"grid": {}, "extra": 1}), "unknown key(s) extra"),
                            (json.dumps({"points": [{"scheme": "x"}]}), "SPEC points[0]: scheme")):  # fmt: skip
        f.write_text(content)
        assert main(["sweep", str(f), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err


def test_parse_grid_values():
    from eval.sweep_cli import parse_grid

    grid = parse_grid(["p_max_w=2,10.5", "scheme=static,proposed", "start_m=[[[0,0]],[[0,10]]]", "screen=true,false"])
    assert grid == {
        "p_max_w": [2, 10.5],
        "scheme": ["static", "proposed"],
        "start_m": [[[0, 0]], [[0, 10]]],
        "screen": [True, False],
    }
    from coisac_env.errors import InputError

    for bad, needle in ((["a=1", "a=2"], "given twice"), (["a=1,,2"], "empty value"), (["=1"], "expected key")):
        with pytest.raises(InputError, match=needle):
            parse_grid(bad)


def test_paper_figures_bad_input_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    cases = [
        (["--out", str(tmp_path / "file")], "--out"),
        (["--out", str(tmp_path / "o"), "--workers", "0"], "--workers: expected a positive integer"),
        (["--out", str(tmp_path / "o"), "--fidelity", str(tmp_path)], "--fidelity"),
        (["--out", str(tmp_path / "o"), "--backend", "mpi"], "invalid choice"),
    ]
    for argv, needle in cases:
        assert main(["paper-figures", "--quick", "--no-progress", *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("coisac: error:") and err.count("\n") == 1 and needle in err, err
    assert main(["paper-figures", "--help"]) == 0 and "--quick" in capsys.readouterr().out
    assert main(["sweep", "--help"]) == 0 and "--grid" in capsys.readouterr().out
