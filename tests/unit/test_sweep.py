"""The sweep engine (eval/sweep.py): keys, grid expansion, cache and resume, failures as rows,
identical points on every backend, and every number as the physics' evaluate gives it."""

from __future__ import annotations

import csv
import json
import sys

import numpy as np
import pytest

from coisac_env.errors import InputError
from coisac_env.plan import read_plan
from coisac_env.scenario import get_scenario
from eval import sweep
from eval.sweep import Point, expand_grid, point_key, run_sweep

#: A tiny mission (6 slots, 4 x 4 arrays, 12 beams): one solve takes about a second.
TINY = {"num_slots": 6, "array.nx": 4, "array.ny": 4, "codebook.q": 3, "codebook.l": 4, "mi_min_bits": 2.0}
FAST = {"search": "none", "max_iter": 1}


def tiny_points() -> list[Point]:
    return [Point(set=TINY, scheme=s, options=FAST) for s in ("static", "uniform-time")]


def _arrays(plan):
    return [plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power]


def _strip_timing(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k != "seconds"}


def test_key_is_the_resolved_point_and_the_code():
    a = Point(scenario="paper-1", set={"p_comm_max_w": 12.0}, scheme="proposed", options={"max_iter": 2})
    same = Point(scenario="paper-1", set={"p_comm_max_w": 12}, options={"search": "fast", "max_iter": 2})
    assert point_key(a, "c") == point_key(same, "c")  # 12 == 12.0 after validation; search default explicit
    # an override equal to the preset's value is the same point
    assert point_key(Point(set={"mi_min_bits": 100.0}), "c") == point_key(Point(), "c")
    # p_max_w sets both budgets, as coisac optimize --p-max does
    both = Point(set={"p_max_w": 12.0}, options={"max_iter": 2})
    explicit = Point(set={"p_comm_max_w": 12.0, "p_sense_max_w": 12.0}, options={"max_iter": 2})
    assert point_key(both, "c") == point_key(explicit, "c") != point_key(a, "c")
    keys = {
        point_key(a, "c"),
        point_key(a, "other code"),
        point_key(Point(set={"p_comm_max_w": 12.0}, scheme="static", options={"max_iter": 2}), "c"),
        point_key(Point(set={"p_comm_max_w": 12.0}, options={"max_iter": 3}), "c"),
        point_key(Point(set={"p_comm_max_w": 12.0}, options={"max_iter": 2}, seed=1), "c"),
        point_key(Point(scenario="paper-2", set={"p_comm_max_w": 12.0}, options={"max_iter": 2}), "c"),
    }
    assert len(keys) == 6
    # labels are not part of the point
    assert point_key(Point(labels={"figure": "x"}), "c") == point_key(Point(), "c")
    # a file scenario is hashed by content: the same scenario as the preset is the same key
    assert len(point_key(a, "c")) == 64 and int(point_key(a, "c"), 16) >= 0


def test_key_follows_the_file_content(tmp_path):
    f = tmp_path / "sc.json"
    f.write_text(get_scenario("paper-1").to_json())
    k1 = point_key(Point(scenario=str(f)), "c")
    assert k1 == point_key(Point(scenario="paper-1"), "c")
    f.write_text(get_scenario("paper-1", mi_min_bits=60.0).to_json())
    assert point_key(Point(scenario=str(f)), "c") != k1


def test_code_version_hashes_the_physics(monkeypatch):
    import agents.aosca as aosca

    base = sweep.code_version()
    assert base == sweep.code_version()
    assert base.endswith(sweep.RECORD_VERSION) and "coisac_env/physics" in aosca.PLAN_SOURCES
    # the physics' files are part of the hash: without them the version differs
    monkeypatch.setattr(aosca, "PLAN_SOURCES", tuple(s for s in aosca.PLAN_SOURCES if s != "coisac_env/physics"))
    assert sweep.code_version() != base


def test_expand_grid_routes_keys():
    pts = expand_grid(
        {"scheme": ["proposed", "static"], "max_iter": [1, 2], "p_max_w": [4.0], "array.nx": [4]},
        base={"scenario": "paper-2", "options": {"search": "none"}, "set": {"mi_min_bits": 60}},
        labels={"figure": "f"},
    )
    assert len(pts) == 4
    assert [(p.scheme, p.options["max_iter"]) for p in pts] == [("proposed", 1), ("proposed", 2), ("static", 1),
                                                                  ("static", 2)]  # fmt: skip
    p = pts[0]
    assert p.scenario == "paper-2" and p.options["search"] == "none"
    assert p.set == {"array.nx": 4, "mi_min_bits": 60, "p_max_w": 4.0}
    sc = p.resolve()
    assert (sc.p_comm_max_w, sc.p_sense_max_w, sc.array.nx, sc.mi_min_bits) == (4.0, 4.0, 4, 60.0)
    assert p.labels == {"figure": "f", "grid": {"scheme": "proposed", "max_iter": 1, "p_max_w": 4.0, "array.nx": 4}}


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"scheme": "nope"}, "scheme"),
        ({"options": {"bogus": 1}}, "options"),
        ({"options": {"search": "deep"}}, "options.search"),
        ({"seed": 1.5}, "seed"),
        ({"set": [1]}, "set"),
        ({"scenario": ""}, "scenario"),
        ({"set": {"x": float("nan")}}, "non-finite"),
    ],
)
def test_bad_points_name_the_field(kwargs, field):
    with pytest.raises(InputError, match=field):
        Point(**kwargs)


def test_bad_sweep_arguments(tmp_path):
    pts = tiny_points()
    with pytest.raises(InputError, match="--backend"):
        run_sweep(pts, tmp_path, backend="slurm")
    with pytest.raises(InputError, match="--workers"):
        run_sweep(pts, tmp_path, workers=0)
    with pytest.raises(InputError, match="--address"):
        run_sweep(pts, tmp_path, address="1.2.3.4:6379")
    bad = Point(set={"num_slots": 1})
    with pytest.raises(InputError, match="point 1 .*num_slots"):
        run_sweep([bad], tmp_path)
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        run_sweep(pts, tmp_path / "file")
    assert not (tmp_path / "points").exists() or not list((tmp_path / "points").iterdir())


def test_ray_missing_is_an_input_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(InputError, match="ray package is not installed"):
        run_sweep(tiny_points(), tmp_path, backend="ray", progress=False)


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return out, run_sweep(tiny_points(), out, workers=1, progress=False)


def test_records_are_the_physics_of_the_plan_files(serial_run):
    out, res = serial_run
    assert res.solved == 2 and res.cached == 0
    for rec, key in zip(res.records, res.keys, strict=True):
        assert rec["key"] == key and rec["status"] in ("converged", "max_iter") and rec["feasible"] is True
        assert rec["plan"] == f"points/{key}.plan.json"
        plan = read_plan(out / rec["plan"])
        ev = plan.evaluate()  # independently: the plan file judged by the physics
        assert ev.feasible and rec["sum_rate"] == ev.sum_rate and rec["radar_mi"] == ev.radar_mi
        assert ev.radar_mi >= TINY["mi_min_bits"] * (1 - 1e-6)
        assert rec["num_uavs"] == 3 and rec["mi_min_bits"] == 2.0 and rec["p_max_w"] == 10.0
        assert json.loads((out / "points" / f"{key}.json").read_text()) == rec
    static, utime = res.records
    assert utime["sum_rate"] >= static["sum_rate"]  # the trajectory freedom cannot hurt from the same start
    # uniform-time: one delta for every slot
    d = read_plan(out / utime["plan"]).delta
    assert np.allclose(d, d[0])


def test_rerun_and_resume_use_the_cache(serial_run, tmp_path):
    out, first = serial_run
    again = run_sweep(tiny_points(), out, workers=1, progress=False)
    assert again.solved == 0 and again.cached == 2 and again.records == first.records
    # a sweep killed after its first point: the rerun solves only the other one
    dest = tmp_path / "killed"

    def stop(_rec):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(tiny_points(), dest, workers=1, progress=False, on_record=stop)
    assert len(sweep.load_records(dest)) == 1
    resumed = run_sweep(tiny_points(), dest, workers=1, progress=False)
    assert resumed.solved == 1 and resumed.cached == 1
    assert [_strip_timing(r) for r in resumed.records] == [_strip_timing(r) for r in first.records]
    # a record whose plan file vanished is solved again; duplicates are solved once
    (dest / resumed.records[0]["plan"]).unlink()
    dup = run_sweep([tiny_points()[0]] * 3, dest, workers=1, progress=False)
    assert dup.solved == 1 and len(dup.records) == 3 and dup.records[0] == dup.records[2]


def test_backends_give_identical_points(serial_run, tmp_path):
    out, first = serial_run
    runs = {"pool": run_sweep(tiny_points(), tmp_path / "pool", workers=2, progress=False)}
    pytest.importorskip("ray")
    runs["ray"] = run_sweep(tiny_points(), tmp_path / "ray", backend="ray", workers=2, progress=False)
    for name, res in runs.items():
        assert res.solved == 2, name
        assert res.keys == first.keys
        for a, b in zip(first.records, res.records, strict=True):
            assert _strip_timing(a) == _strip_timing(b), name
            pa, pb = read_plan(out / a["plan"]), read_plan(tmp_path / name / b["plan"])
            for x, y in zip(_arrays(pa), _arrays(pb), strict=True):
                assert np.array_equal(x, y), name  # bitwise
            assert pa.metrics == pb.metrics


def test_infeasible_and_failed_points_are_rows(monkeypatch, tmp_path):
    import optimizer

    hopeless = Point(set={**TINY, "mi_min_bits": 1e6}, scheme="static", options=FAST)
    real_solve = optimizer.solve

    def flaky(sc, scheme, **kw):
        if scheme == "uniform-time":
            raise ArithmeticError("solver blew up")
        return real_solve(sc, scheme, **kw)

    monkeypatch.setattr(optimizer, "solve", flaky)
    pts = [hopeless, tiny_points()[1], tiny_points()[0]]
    res = run_sweep(pts, tmp_path, workers=1, progress=False)
    inf, err, ok = res.records
    assert inf["status"] == "infeasible" and inf["feasible"] is False and inf["plan"] == ""
    assert inf["sum_rate"] is None and 0 < inf["best_mi"] < 1e6 and inf["radar_mi"] == inf["best_mi"]
    assert err["status"] == "error: ArithmeticError" and "solver blew up" in err["error"] and not err["feasible"]
    assert ok["feasible"] is True
    # errors are cached (never solved twice) unless asked again
    monkeypatch.setattr(optimizer, "solve", real_solve)
    assert run_sweep(pts, tmp_path, workers=1, progress=False).solved == 0
    retry = run_sweep(pts, tmp_path, workers=1, progress=False, retry_errors=True)
    assert retry.solved == 1 and retry.records[1]["feasible"] is True


def test_worker_with_other_code_refuses(tmp_path):
    p = tiny_points()[0]
    out = sweep.run_point(p.to_dict(), "k", "not-this-code")
    assert out["plan"] is None and out["record"]["status"] == "error: RuntimeError"
    assert "code version" in out["record"]["error"]


def test_tables(serial_run, tmp_path):
    _, res = serial_run
    pts = [Point(**{**p.to_dict(), "labels": {"figure": "demo", "grid": {"scheme": p.scheme}}}) for p in tiny_points()]
    cols, rows = sweep.table_rows(pts, res.records, grid_keys=["scheme"])
    assert cols[0] == "figure" and cols.count("scheme") == 1
    csv_path, json_path = sweep.write_tables(tmp_path, cols, rows)
    with open(csv_path) as fh:
        read = list(csv.DictReader(fh))
    assert [r["scheme"] for r in read] == ["static", "uniform-time"]
    assert float(read[0]["sum_rate"]) == res.records[0]["sum_rate"]  # repr round-trips exactly
    assert read[0]["feasible"] == "true" and read[0]["figure"] == "demo"
    assert json.loads(json_path.read_text())[1]["plan"] == res.records[1]["plan"]


def test_k_presets_extend_setting_1():
    one = get_scenario("paper-1")
    for name, k in (("paper-1-k2", 2), ("paper-1-k4", 4)):
        sc = get_scenario(name)
        assert sc.num_uavs == k and sc.altitude_m == (80.0,) * k
        # everything but the UAVs is setting 1
        assert sc.bs_positions_m == one.bs_positions_m and sc.num_slots == one.num_slots
        assert sc.mi_min_bits == one.mi_min_bits and sc.p_comm_max_w == one.p_comm_max_w
        shared = min(k, 3)
        assert sc.start_m[:shared] == one.start_m[:shared] and sc.end_m[:shared] == one.end_m[:shared]
        leg = np.linalg.norm(sc.end_xy - sc.start_xy, axis=1)
        assert np.all(leg <= sc.v_max_mps * sc.slot_s * (sc.num_slots - 1))
        for pts in (sc.start_xy, sc.end_xy):
            gaps = np.linalg.norm(pts[:, None] - pts[None], axis=-1)[np.triu_indices(k, 1)]
            assert gaps.min() >= 150.0  # the lanes' spacing


def test_unreachable_ray_address_fails_fast(tmp_path):
    import socket
    import time

    pytest.importorskip("ray")
    with socket.socket() as sock:  # a port nobody listens on: bound, never listening
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        t0 = time.perf_counter()
        with pytest.raises(InputError, match="--address: cannot reach Ray at '127.0.0.1:"):
            run_sweep(tiny_points(), tmp_path, backend="ray", address=f"127.0.0.1:{port}", progress=False)
    assert time.perf_counter() - t0 < 10
    with pytest.raises(InputError, match="expected host:port"):
        run_sweep(tiny_points(), tmp_path, backend="ray", address="nonsense", progress=False)


def test_paper_figures_warm_start_where_a_benchmark_leads(tmp_path):
    """Where a benchmark's feasible plan beats proposed at a figure point, proposed is solved
    again from that plan (init_plan); points where proposed leads, or no rival is feasible, are left."""
    from eval.paper_figures import warm_start_points

    def pt(scheme, p):
        return Point(scenario="paper-1", set={"p_max_w": p}, scheme=scheme, options={"search": "none"},
                     labels={"figure": "rate_vs_power"})  # fmt: skip

    points = [pt("proposed", 2.0), pt("best-server", 2.0), pt("proposed", 10.0), pt("best-server", 10.0),
              pt("proposed", 18.0), pt("static", 18.0)]  # fmt: skip
    records = [
        {"sum_rate": 100.0, "feasible": True, "plan": "points/a.plan.json"},
        {"sum_rate": 110.0, "feasible": True, "plan": "points/b.plan.json"},  # leads: warm start
        {"sum_rate": 120.0, "feasible": True, "plan": "points/c.plan.json"},
        {"sum_rate": 119.0, "feasible": True, "plan": "points/d.plan.json"},  # behind: nothing
        {"sum_rate": None, "feasible": False, "plan": ""},
        {"sum_rate": None, "feasible": False, "plan": ""},  # nothing feasible: nothing
    ]
    warm = warm_start_points(points, records, tmp_path)
    assert [i for i, _ in warm] == [0]
    p = warm[0][1]
    assert p.scheme == "proposed" and p.set == points[0].set and p.labels == points[0].labels
    assert p.options["init_plan"] == str((tmp_path / "points/b.plan.json").resolve())
    assert p.options["search"] == "none"
