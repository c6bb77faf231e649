"""Recorded physics outputs of commit 2208570 (before channel models existed), and the plans
they come from: ``tests/unit/test_recorded_physics.py`` checks that the ``paper`` channel model
still gives those numbers bit for bit.

Regenerate (only if the physics is meant to change, or to record on another machine) with this
file on that commit's code: ``git archive 2208570 | tar -x -C /tmp/c`` then
``PYTHONPATH=/tmp/c python tests/recorded_physics.py tests/data/recorded_physics_2208570.json``.
"""

from __future__ import annotations

import numpy as np

from coisac_env.plan import Plan, straight_plan
from coisac_env.scenario import get_scenario
from coisac_env.trajectories import greedy_trajectory


def recorded_plans():
    """(label, plan): straight plans and bs-visit paths with random powers and delta, both presets."""
    rng = np.random.default_rng(5)
    for name in ("paper-1", "paper-2"):
        sc = get_scenario(name, mi_min_bits=60.0)
        traj = greedy_trajectory(sc)
        cp = rng.uniform(0, 1, (sc.num_slots, sc.num_bs, sc.num_uavs)) * sc.p_comm_max_w / sc.num_uavs
        sp = rng.uniform(0, 1, (sc.num_slots, sc.num_bs, sc.num_beams)) * sc.p_sense_max_w / sc.num_beams
        delta = rng.uniform(0.05, 0.6, sc.num_slots)
        yield f"{name}/straight", straight_plan(sc)
        yield f"{name}/bs-visit-random-powers", Plan(sc, traj, delta, cp, sp, "x")


ARRAYS = ("rate_per_uav", "comm_sinr", "mi_per_slot", "gains", "signal", "cross")


def arrays(plan):
    from coisac_env.physics import channel_gains, sensing_coefficients

    ev = plan.evaluate()
    c = sensing_coefficients(plan.trajectory, plan.scenario)
    return {
        "sum_rate": np.array(ev.sum_rate),
        "radar_mi": np.array(ev.radar_mi),
        "rate_per_uav": ev.rate_per_uav,
        "comm_sinr": ev.comm_sinr,
        "mi_per_slot": ev.mi_per_slot,
        "gains": channel_gains(plan.trajectory, plan.scenario),
        "signal": c.signal,
        "cross": c.cross,
    }


def machine():
    """What the last bits depend on: numpy's and numba's versions, the CPU LLVM compiles numba's
    kernels for, and the SIMD extensions numpy dispatches its loops to (an AVX-512 machine rounds
    some sums and logs differently from an AVX2 one)."""
    import llvmlite.binding as llvm
    import numba

    try:
        from numpy._core._multiarray_umath import __cpu_features__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__
    return {
        "numpy": np.__version__,
        "numba": numba.__version__,
        "cpu": llvm.get_host_cpu_name(),
        "simd": sorted(k for k, on in __cpu_features__.items() if on),
    }


def digest(a):
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(a, dtype="<f8").tobytes()).hexdigest()[:32]


def figures(plan):
    """Every output as an exact float64 digest, plus 16 evenly spaced samples (hex) of each."""
    out = {}
    for name, a in arrays(plan).items():
        flat = np.ravel(a)
        idx = np.linspace(0, flat.size - 1, min(16, flat.size)).astype(int)
        out[name] = {"digest": digest(a), "index": idx.tolist(), "values": [float(x).hex() for x in flat[idx]]}
    return out


if __name__ == "__main__":
    import json
    import sys

    data = {
        "versions": machine(),
        "plans": {label: figures(plan) for label, plan in recorded_plans()},
    }
    with open(sys.argv[1], "w") as f:
        json.dump(data, f, indent=1, sort_keys=True)
