"""The ``info`` of a step: one builder for CoISAC-v0, the PettingZoo env and the batched views.

:func:`info_columns` gives every environment's figures as arrays over the environments (the
Gymnasium vector env returns them so, with its ``_key`` masks); :func:`info_rows` turns them
into one dict of Python scalars per environment (CoISAC-v0's ``info``, every PettingZoo
agent's, the SB3 VecEnvs' ``infos[i]``). So the keys and their meanings are the same in every
view (``docs/envs.md``, "Info"):

=======================  =====================================================================
``mi_bits``              radar MI collected so far in the episode, bits
``mi_remaining_bits``    what the budget still needs, max(0, R_min - mi_bits), bits
``episode_sum_rate``     sum of R[n] so far, bits/s/Hz
``slot``                 the slot n this step evaluated (step only, as all below)
``rate_per_uav``         (K,) (1 - delta) log2(1 + gamma_k), bits/s/Hz
``sum_rate``             R[n], bits/s/Hz
``mi_slot_bits``         the slot's radar MI, bits
``delta``                the slot's sensing fraction, after the MI shield
``delta_raised``         how much the MI shield raised delta
``shield_m``             how far the motion shields moved the proposal, metres
``separation_m``         the D_min shortfall of the closest pair at slot n, metres
``separation_violation`` ``separation_m > 0``
``speed_violation``      always False (the reachability shield enforces V_max)
``mi_shortfall_bits``    on the last slot the budget's shortfall, else 0
=======================  =====================================================================
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from coisac_env.sim import Simulator, SlotResult

__all__ = ["RESET_INFO_KEYS", "STEP_INFO_KEYS", "info_columns", "info_rows"]

#: the keys of a reset's info
RESET_INFO_KEYS = ("mi_bits", "mi_remaining_bits", "episode_sum_rate")
#: the keys of a step's info, in order
STEP_INFO_KEYS = (
    *RESET_INFO_KEYS, "slot", "rate_per_uav", "sum_rate", "mi_slot_bits", "delta", "delta_raised", "shield_m",
    "separation_m", "separation_violation", "speed_violation", "mi_shortfall_bits",
)  # fmt: skip


def _columns(sim: Simulator, res: SlotResult | None) -> dict[str, np.ndarray]:
    """The info's arrays (E, ...) as they are (views of the simulator's and the result's)."""
    cols: dict[str, np.ndarray] = {
        "mi_bits": sim.mi_bits,
        "mi_remaining_bits": sim.mi_remaining(),
        "episode_sum_rate": sim.total_rate,
    }
    if res is None:
        return cols
    cols.update(
        slot=res.slot,
        rate_per_uav=res.rate_per_uav,
        sum_rate=res.sum_rate,
        mi_slot_bits=res.mi_bits,
        delta=res.delta,
        delta_raised=res.delta_raised,
        shield_m=res.shield_m,
        separation_m=res.separation_m,
        separation_violation=res.separation_m > 0,
        speed_violation=np.zeros(sim.n_envs, dtype=bool),
        mi_shortfall_bits=res.mi_shortfall_bits,
    )
    return cols


def info_columns(sim: Simulator, res: SlotResult | None = None) -> dict[str, np.ndarray]:
    """Every environment's info as fresh arrays with a leading axis E (``rate_per_uav`` (E, K)).

    Args:
        sim: the simulator after the step (or the reset).
        res: the step's result, or None for a reset's info (:data:`RESET_INFO_KEYS` only).
    """
    dtypes = {"slot": np.int64, "separation_violation": bool, "speed_violation": bool}
    return {k: np.array(v, dtype=dtypes.get(k, float)) for k, v in _columns(sim, res).items()}


def info_rows(sim: Simulator, res: SlotResult | None = None, envs: Sequence[int] | None = None) -> list[dict[str, Any]]:
    """One info dict per environment (of ``envs``, default all; an index may repeat): the
    values of :func:`info_columns` as Python floats, ints and bools (one ``tolist`` per key,
    not one conversion per entry), ``rate_per_uav`` a (K,) float64 array of its own."""
    mi, left, total = sim.mi_bits.tolist(), sim.mi_remaining().tolist(), sim.total_rate.tolist()
    idx = range(sim.n_envs) if envs is None else envs
    if res is None:
        return [{"mi_bits": mi[i], "mi_remaining_bits": left[i], "episode_sum_rate": total[i]} for i in idx]
    slot, rate, sum_rate, mi_slot = res.slot.tolist(), res.rate_per_uav, res.sum_rate.tolist(), res.mi_bits.tolist()
    delta, raised, shield = res.delta.tolist(), res.delta_raised.tolist(), res.shield_m.tolist()
    sep, short = res.separation_m.tolist(), res.mi_shortfall_bits.tolist()
    # the keys in STEP_INFO_KEYS' order; the two flags as info_columns derives them
    return [
        {"mi_bits": mi[i], "mi_remaining_bits": left[i], "episode_sum_rate": total[i], "slot": slot[i],
         "rate_per_uav": np.array(rate[i], dtype=float), "sum_rate": sum_rate[i], "mi_slot_bits": mi_slot[i],
         "delta": delta[i], "delta_raised": raised[i], "shield_m": shield[i], "separation_m": sep[i],
         "separation_violation": sep[i] > 0, "speed_violation": False, "mi_shortfall_bits": short[i]}
        for i in idx
    ]  # fmt: skip
