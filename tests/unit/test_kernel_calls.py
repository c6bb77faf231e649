"""coisac_env._kernel_calls.serial: inside it every compiled loop runs its serial variant."""

import numpy as np

from coisac_env import _kernel_calls
from coisac_env.allocation import optimize_comm_power
from coisac_env.physics import channel_gains
from coisac_env.scenario import get_scenario
from coisac_env.trajectories import greedy_trajectory


def test_serial_context_picks_serial_and_nests():
    def serial():
        return "serial"

    def threaded():
        return "threaded"

    assert _kernel_calls.pick(serial, threaded, 10, 5) is threaded
    with _kernel_calls.serial():
        assert _kernel_calls.pick(serial, threaded, 10, 5) is serial
        with _kernel_calls.serial():
            assert _kernel_calls.pick(serial, threaded, 10, 5) is serial
        assert _kernel_calls.pick(serial, threaded, 10, 5) is serial
    assert _kernel_calls.pick(serial, threaded, 10, 5) is threaded


def test_serial_and_threaded_give_the_same_numbers():
    sc = get_scenario("paper-1")
    gains = channel_gains(np.repeat(greedy_trajectory(sc), 4, axis=0), sc)  # 160 slots: threaded outside
    eta_t, val_t = optimize_comm_power(gains, sc.p_comm_max_w, sc.noise_uav_w)
    with _kernel_calls.serial():
        eta_s, val_s = optimize_comm_power(gains, sc.p_comm_max_w, sc.noise_uav_w)
    np.testing.assert_array_equal(eta_t, eta_s)
    np.testing.assert_array_equal(val_t, val_s)
