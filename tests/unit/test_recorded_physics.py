"""The paper's channel model gives the numbers of commit 2208570 (recorded before channel
models existed): bit for bit on the recording's numpy, numba and CPU (``recorded_physics.machine``),
to 1e-12 otherwise."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from recorded_physics import ARRAYS, arrays, digest, machine, recorded_plans

RECORDED = json.loads((Path(__file__).resolve().parents[1] / "data" / "recorded_physics_2208570.json").read_text())
SAME_VERSIONS = RECORDED["versions"] == machine()


@pytest.mark.parametrize("label, plan", list(recorded_plans()), ids=lambda x: x if isinstance(x, str) else "")
def test_paper_model_reproduces_the_recording(label, plan):
    want = RECORDED["plans"][label]
    got = arrays(plan)
    assert set(got) == set(want) and set(ARRAYS) <= set(got)
    for name, a in got.items():
        flat = np.ravel(a)
        values = np.array([float.fromhex(v) for v in want[name]["values"]])
        sample = flat[want[name]["index"]]
        if SAME_VERSIONS:
            assert digest(a) == want[name]["digest"], name
            np.testing.assert_array_equal(sample, values, err_msg=name)
        else:  # another numpy, numba or CPU may round differently in the last bits
            np.testing.assert_allclose(sample, values, rtol=1e-12, atol=1e-300, err_msg=name)
