"""coisac_env._kernel_calls: the per-call thread policy (batch size, free cores, override)."""

import os
import subprocess
import sys

import numpy as np
import pytest

from coisac_env import _kernel_calls
from coisac_env.allocation import optimize_comm_power
from coisac_env.errors import InputError
from coisac_env.physics import channel_gains
from coisac_env.scenario import get_scenario
from coisac_env.trajectories import greedy_trajectory


def serial():
    return "serial"


def threaded():
    return "threaded"


def test_threads_context_fixes_the_choice_and_nests():
    with _kernel_calls.threads(2):
        assert _kernel_calls.pick(serial, threaded, 10, 5) is threaded
        assert _kernel_calls.pick(serial, threaded, 4, 5) is serial  # below the threshold
        with _kernel_calls.serial():
            assert _kernel_calls.pick(serial, threaded, 10, 5) is serial
            with _kernel_calls.serial():
                assert _kernel_calls.pick(serial, threaded, 10, 5) is serial
            assert _kernel_calls.pick(serial, threaded, 10, 5) is serial
        assert _kernel_calls.pick(serial, threaded, 10, 5) is threaded
    with pytest.raises(InputError, match="threads"):
        with _kernel_calls.threads(0):
            pass


def test_serial_and_threaded_give_the_same_numbers():
    sc = get_scenario("paper-1")
    gains = channel_gains(np.repeat(greedy_trajectory(sc), 4, axis=0), sc)  # 160 slots
    with _kernel_calls.threads(2):
        eta_t, val_t = optimize_comm_power(gains, sc.p_comm_max_w, sc.noise_uav_w)
    with _kernel_calls.serial():
        eta_s, val_s = optimize_comm_power(gains, sc.p_comm_max_w, sc.noise_uav_w)
    np.testing.assert_array_equal(eta_t, eta_s)
    np.testing.assert_array_equal(val_t, val_s)


def _probe_with(monkeypatch, busy_s: float, own_s: float, wall_s: float, cores: int) -> int:
    """The automatic choice after a window of ``wall_s`` in which the machine was busy for
    ``busy_s`` CPU seconds, ``own_s`` of them this process's."""
    state = {"busy": 100.0, "own": 10.0}
    monkeypatch.setattr(_kernel_calls, "_machine_busy_s", lambda: state["busy"])
    monkeypatch.setattr(_kernel_calls, "_own_s", lambda: state["own"])
    monkeypatch.setattr(_kernel_calls, "_cores", cores)
    monkeypatch.setattr(_kernel_calls, "_window", None)
    _kernel_calls._probe(50.0)
    state["busy"] += busy_s
    state["own"] += own_s
    _kernel_calls._probe(50.0 + wall_s)
    return _kernel_calls._auto


def test_probe_counts_the_cores_the_other_processes_leave_free(monkeypatch):
    monkeypatch.setattr(_kernel_calls, "_auto", 1)
    # quiet machine, this process busy on one core: both cores usable
    assert _probe_with(monkeypatch, busy_s=1.05, own_s=1.0, wall_s=1.0, cores=2) == 2
    # another process keeps the second core busy: one thread
    assert _probe_with(monkeypatch, busy_s=2.0, own_s=1.0, wall_s=1.0, cores=2) == 1
    # this process ran two threads itself: not counted against it
    assert _probe_with(monkeypatch, busy_s=0.5, own_s=0.45, wall_s=0.25, cores=2) == 2
    # a competitor at 60 % of a core makes it busy (BUSY_CORE_FRACTION = 0.5), at 30 % it does not
    assert _probe_with(monkeypatch, busy_s=1.6, own_s=1.0, wall_s=1.0, cores=2) == 1
    assert _probe_with(monkeypatch, busy_s=1.3, own_s=1.0, wall_s=1.0, cores=2) == 2
    # 8 cores, others using 5.2 of them: 2.8 free, the third 80 % free, so 3 threads
    assert _probe_with(monkeypatch, busy_s=6.2, own_s=1.0, wall_s=1.0, cores=8) == 3
    # no /proc/stat: one thread
    monkeypatch.setattr(_kernel_calls, "_machine_busy_s", lambda: None)
    _kernel_calls._probe(99.0)
    assert _kernel_calls._auto == 1


def test_a_busy_second_core_turns_threads_off():
    """End to end, in a fresh process: with a competitor spinning on every other core, a large
    batch takes the serial kernels; COISAC_NUM_THREADS=2 forces the threaded ones."""
    code = (
        "import time; from coisac_env import _kernel_calls as k\n"
        "t = time.monotonic()\n"
        "while time.monotonic() - t < 3 * k.PROBE_S: pass\n"  # this process busy too
        "print(k.num_threads(), k.pick(min, max, 100, 1) is max)\n"
    )
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    env.pop("COISAC_NUM_THREADS", None)
    env.pop("NUMBA_NUM_THREADS", None)
    cores = len(os.sched_getaffinity(0))
    if cores < 2:
        pytest.skip("one core: nothing to thread")
    spinners = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(max(cores - 1, 1))]
    try:
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        assert out.stdout.split() == ["1", "False"]
        forced = {**env, "COISAC_NUM_THREADS": "2"}
        out = subprocess.run([sys.executable, "-c", code], env=forced, capture_output=True, text=True, check=True)
        assert out.stdout.split() == ["2", "True"]
    finally:
        for p in spinners:
            p.kill()
            p.wait()


def test_a_bad_override_warns_and_is_ignored():
    with pytest.warns(RuntimeWarning, match="COISAC_NUM_THREADS"):
        assert _kernel_calls._parse_threads("two") is None
    assert _kernel_calls._parse_threads("3") == 3
    assert _kernel_calls._parse_threads("") is None
