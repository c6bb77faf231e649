"""``coisac paper-figures`` on a tiny grid: every figure, points.csv rows whose plans ``coisac evaluate``
finds feasible, the generated fidelity report, the cache on rerun; plan summaries against loops."""

from __future__ import annotations

import csv
import itertools
import json
import math

import numpy as np
import pytest

from coisac_env.cli import main
from coisac_env.plan import straight_plan
from coisac_env.scenario import get_scenario
from eval import paper_figures as pf
from eval import sweep

TINY = {"num_slots": 6, "array.nx": 4, "array.ny": 4, "codebook.q": 3, "codebook.l": 4}
FIGURES = ("trajectories", "slots", "rate_vs_power", "rate_vs_mi", "mi_sensitivity", "k_sensitivity",
           "k_trajectories", "radar_gain")  # fmt: skip


def tiny_grid() -> pf.Grid:
    return pf.Grid(
        options={"search": "none", "max_iter": 1},
        powers_w=(2.0, 10.0),
        mi_bits=(2.0, 5.0, 200.0),  # 200 bits: infeasible for every scheme on this mission
        mi_sens_bits=(2.0, 5.0),
        gains=(1000.0, 0.1),
        gain_powers={"uniform-power": (2.0, 10.0), "proposed": (10.0,)},
        overrides=TINY,
        traj_mi_bits=(2.0, 3.0),
        power_mi_bits=2.0,
        k_mi_bits=3.0,
    )


@pytest.fixture(scope="module")
def figures_run(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setitem(pf.GRIDS, "quick", tiny_grid())
    out = tmp_path_factory.mktemp("figs")
    doc = out / "doc" / "fidelity.md"
    argv = ["paper-figures", "--quick", "--out", str(out), "--workers", "2", "--no-progress", "--fidelity", str(doc)]
    try:
        status = main(argv)
        again = main(argv)
    finally:
        mp.undo()
    return out, doc, status, again


def test_figures_tables_and_report(figures_run, capsys):
    out, doc, status, again = figures_run
    assert status == 0 and again == 0
    for name in FIGURES:
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000, name
    with open(out / "points.csv") as fh:
        rows = list(csv.DictReader(fh))
    points = pf.figure_points(tiny_grid())
    assert len(rows) == len(points) and [r["figure"] for r in rows] == [p.labels["figure"] for p in points]
    assert set(FIGURES) - {"k_trajectories"} == {r["figure"] for r in rows}
    for col in ("figure", "scheme", "p_max_w", "mi_min_bits", "num_uavs", "radar_ref_gain", "sum_rate", "radar_mi",
                "feasible", "status", "seconds", "plan"):  # fmt: skip
        assert col in rows[0]
    feasible = [r for r in rows if r["feasible"] == "true"]
    assert len(feasible) >= 20
    capsys.readouterr()
    for r in feasible:  # every plan is feasible by `coisac evaluate`, with the row's numbers
        assert main(["evaluate", str(out / r["plan"]), "--json"]) == 0
        ev = json.loads(capsys.readouterr().out)
        assert ev["feasible"] is True and ev["sum_rate"] == float(r["sum_rate"]) and ev["scheme"] == r["scheme"]
    infeasible = [r for r in rows if r["figure"] == "rate_vs_mi" and r["mi_min_bits"] == "200.0"]
    assert len(infeasible) == 5 and all(r["feasible"] == "false" and r["plan"] == "" for r in infeasible)
    assert all(r["status"] == "infeasible" for r in infeasible)
    # the radar-gain probes report the largest MI found, lower with a weaker radar gain
    probe = {(r["scheme"], float(r["radar_ref_gain"]), float(r["p_max_w"])): float(r["radar_mi"])
             for r in rows if r["figure"] == "radar_gain"}  # fmt: skip
    assert probe[("uniform-power", 0.1, 10.0)] < probe[("uniform-power", 1000.0, 10.0)]
    text = (out / "fidelity.md").read_text()
    assert doc.read_text() == text
    assert text.count("\n| IV-") >= 20 and "## Largest radar MI" in text
    for verdict in ("reproduced", "| not"):
        assert verdict in text


def test_rerun_reuses_every_point(figures_run):
    out, *_ = figures_run
    keys = {p.name[: -len(".json")] for p in (out / "points").glob("*.json") if not p.name.endswith(".plan.json")}
    distinct = {sweep.point_key(p) for p in pf.figure_points(tiny_grid())}
    assert keys == distinct  # one record per distinct point, none solved twice


def test_plan_summary_against_loops():
    sc = get_scenario("paper-1-k4")
    plan = straight_plan(sc)
    s = pf.plan_summary(plan)
    n_slots, k = sc.num_slots, sc.num_uavs
    traj = plan.trajectory
    for kk in range(k):  # constant speed on a straight line: leg length / tau
        leg = math.dist(sc.start_m[kk], sc.end_m[kk]) / (n_slots - 1)
        assert np.allclose(s["speed"][:, kk], leg / (sc.duration_s / n_slots))
    for n in (0, 7, n_slots - 1):
        pairs = [math.dist((*traj[n, i], sc.altitude_m[i]), (*traj[n, j], sc.altitude_m[j]))
                 for i, j in itertools.combinations(range(k), 2)]  # fmt: skip
        assert np.allclose(s["pair_dist"][n], pairs)
        for kk in range(k):
            assert math.isclose(s["bs_dist"][n, kk], min(math.dist(traj[n, kk], b) for b in sc.bs_positions_m))
        comm = [sum(plan.comm_power[n, m, kk] for kk in range(k)) for m in range(sc.num_bs)]
        assert math.isclose(s["comm_bs"][n], sum(comm) / sc.num_bs)
        beams = plan.sensing_power[n].reshape(sc.num_bs, -1)
        sense = [plan.delta[n] * beams[m].sum() / beams.shape[1] for m in range(sc.num_bs)]
        assert math.isclose(s["sense_bs"][n], sum(sense) / sc.num_bs)
        assert math.isclose(s["sense_bs"][n], plan.delta[n] * sc.p_sense_max_w)  # uniform: P^s on every beam
    ev = plan.evaluate()
    assert s["sum_rate"] == ev.sum_rate and np.array_equal(s["rate_uav"], ev.rate_per_uav)


def test_quick_grid_has_the_papers_axes():
    pts = pf.figure_points(pf.GRIDS["quick"])
    by = {}
    for p in pts:
        by.setdefault(p.labels["figure"], []).append(p)
    assert {p.scheme for p in by["rate_vs_power"]} == set(pf.SCHEMES_ORDER)
    assert sorted({p.set["mi_min_bits"] for p in by["mi_sensitivity"]}) == [60.0, 80.0, 100.0, 120.0]
    assert sorted(p.resolve().num_uavs for p in by["k_sensitivity"]) == [2, 3, 4]
    assert {p.set["mi_min_bits"] for p in by["rate_vs_power"]} == {60.0}
    assert {(p.scenario, p.set["mi_min_bits"]) for p in by["trajectories"]} == {
        (s, r) for s in ("paper-1", "paper-2") for r in (60.0, 100.0)
    }
    assert len({sweep.point_key(p, "c") for p in pts}) < len(pts)  # shared points are solved once
