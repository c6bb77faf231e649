"""The slot-level simulator under every CoISAC environment (batched over environments).

One :class:`Simulator` holds the state of ``n_envs`` independent missions of the same
scenario, each with an environment axis first, and advances all of them by one slot per
:meth:`Simulator.step` with one vectorized physics call. The Gymnasium env is the batch of 1;
the PettingZoo env and the VecEnvs use the same class, so there is one code path for the
physics (always :mod:`coisac_env.physics`, never a second implementation).

Slots and steps
---------------

A mission has N slots n = 0..N-1 with positions q[0..N-1] (q[0] = q^I: N positions, N-1
moves). An episode has exactly N steps, one per slot. Step n

1. takes delta[n] (clipped to [0, 1]; raised by the MI shield when it is on; taken from the
   plan in replay mode) and the velocities v_k[n] (m/s, speed clipped to V_max);
2. evaluates slot n at the current positions q[n]: the inner allocator
   (:mod:`coisac_env.allocation`) picks the slot's powers, the physics gives the rates and
   the slot's radar MI;
3. moves the UAVs: q[n+1] = shield(q[n] + v[n] tau), where the reachability shield projects
   the proposal onto {||p - q[n]|| <= V_max tau} intersected with
   {||q^F - p|| <= (N - 2 - n) V_max tau}, so that the end point stays reachable; the move
   into the last slot lands exactly on q^F. The last step's velocities are ignored (no move).

So every episode's trajectory meets the start, end and speed constraints whatever the
actions. The separation shield (on by default) then keeps the UAVs D_min apart, guaranteed
whenever flying straight to the end points from the start keeps them apart (see
:meth:`Simulator.step`); any residual is measured (``separation_m``).

The MI budget R^MI_min is part of the state (``mi_bits``, ``mi_min_bits``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from coisac_env import _allocation_kernels, _kernel_calls
from coisac_env import _step_kernels as _kernels
from coisac_env._kernel_calls import as_rows
from coisac_env.allocation import (
    DELTA_FLOOR,
    POWER_MODES,
    _cached_subsets,
    optimize_comm_power,
    optimize_sensing_power,
    uniform_comm_power,
    uniform_sensing_power,
)
from coisac_env.errors import InputError
from coisac_env.physics import _kernels as _physics_kernels
from coisac_env.physics.channels import ChannelDraw, ChannelVariates, apply_variates, draw_variates
from coisac_env.physics.channels.csi import estimated_gains
from coisac_env.physics.comm import channel_gains, comm_sinr, uav_rates
from coisac_env.physics.geometry import codebook_directions, slot_geometry
from coisac_env.physics.sensing import SensingCoefficients, sensing_coefficients, sensing_sinr, slot_mi
from coisac_env.plan import Plan
from coisac_env.scenario import Scenario

__all__ = [
    "Randomizer",
    "Simulator",
    "SlotResult",
    "project_two_discs",
    "REPLAY_MODES",
    "MI_SHIELD_MODES",
    "CHANNEL_REDRAW_MODES",
    "mi_shield_mode",
]

REPLAY_MODES = ("powers", "full")
#: The MI shield's modes: ``off``, ``latest`` (latest-safe, the default of ``mi_shield=True``)
#: and ``paced`` (the earlier front-loaded pacing, kept for comparison).
MI_SHIELD_MODES = ("off", "latest", "paced")
#: When the environments draw the random numbers of ``scenario.channel`` (docs/channels.md,
#: "In the environments"): fresh ones for every slot (the default, as ``evaluate_draws``) or one
#: set per episode, applied at every slot's geometry.
CHANNEL_REDRAW_MODES = ("slot", "episode")


def mi_shield_mode(value: bool | str) -> str:
    """The MI shield mode of an ``mi_shield`` option: False -> ``off``, True -> ``latest``, or
    one of :data:`MI_SHIELD_MODES` by name.

    Raises:
        InputError: for anything else, naming the value.
    """
    if isinstance(value, (bool, np.bool_)):
        return "latest" if value else "off"
    if isinstance(value, str) and value in MI_SHIELD_MODES:
        return value
    raise InputError(f"mi_shield: expected true, false or one of {', '.join(MI_SHIELD_MODES)}, got {value!r}")


def project_two_discs(p: np.ndarray, ca: np.ndarray, ra: np.ndarray, cb: np.ndarray, rb: np.ndarray) -> np.ndarray:
    """Euclidean projection of points onto the intersection of two discs.

    Args:
        p: (..., 2) points.
        ca, cb: (..., 2) disc centres; ra, rb: (...) radii (broadcastable), with
            ||cb - ca|| <= ra + rb (the intersection is not empty).

    Returns:
        (..., 2) projected points. If rounding leaves a point outside either disc, it is
        replaced by the point on the segment ca -> cb at distance min(ra, ||cb - ca||), which
        lies in both discs.
    """
    p = np.asarray(p, dtype=float)
    lead = p.shape[:-1]
    out = np.empty(p.shape)
    _kernels.project_points(
        as_rows(p, p.shape, (-1, 2)),
        as_rows(ca, p.shape, (-1, 2)),
        as_rows(ra, lead, (-1,)),
        as_rows(cb, p.shape, (-1, 2)),
        as_rows(rb, lead, (-1,)),
        out.reshape(-1, 2),
    )
    return out


@dataclass(frozen=True)
class Randomizer:
    """Per-reset scenario randomization (``randomize=True``).

    Every UAV's start point is drawn uniformly from the square of half-side ``jitter_m``
    around the scenario's start point, and its end point likewise around the scenario's end
    point; with ``bs=True`` every BS position is drawn from the square of half-side
    ``bs_jitter_m`` around its nominal position (per environment, in batches too). A draw is
    rejected and redrawn (up to ``max_tries`` times, then the nominal points are used) unless
    all starts and all ends are at least D_min apart and every end point is reachable,
    ||q^F - q^I|| <= (N - 1) V_max tau.

    All randomness comes from the generator passed to :meth:`draw` (the env's ``np_random``).
    """

    jitter_m: float = 50.0
    bs: bool = False
    bs_jitter_m: float = 50.0
    max_tries: int = 100

    @classmethod
    def from_option(cls, value: Any) -> Randomizer | None:
        """The randomizer an env's ``randomize`` option asks for (None: no randomization).

        ``value``: a bool, a :class:`Randomizer`, or a mapping of its fields (the JSON form of
        ``--env-opt randomize={"bs": true, "bs_jitter_m": 80}``). Raises InputError naming
        the field and the value otherwise.
        """
        if isinstance(value, cls):
            return value
        if isinstance(value, (bool, np.bool_)):
            return cls() if value else None
        if not isinstance(value, Mapping):
            raise InputError(f"randomize: expected true, false, a Randomizer or an object of its fields, got {value!r}")
        fields = ("jitter_m", "bs", "bs_jitter_m", "max_tries")
        for key, v in value.items():
            if key not in fields:
                raise InputError(f"randomize.{key}: unknown (known: {', '.join(fields)})")
            if key == "bs" and not isinstance(v, (bool, np.bool_)):
                raise InputError(f"randomize.bs: expected true or false, got {v!r}")
            if key == "max_tries" and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
                raise InputError(f"randomize.max_tries: expected an integer >= 1, got {v!r}")
            if key in ("jitter_m", "bs_jitter_m") and (
                isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not np.isfinite(v) or v < 0
            ):
                raise InputError(f"randomize.{key}: expected a finite number >= 0 (metres), got {v!r}")
        return cls(**{k: (bool(v) if k == "bs" else v) for k, v in value.items()})

    def draw(self, scenario: Scenario, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """One (start (K, 2), end (K, 2), bs (M, 2) or None) draw, always valid."""
        k = scenario.num_uavs
        alt = scenario.altitudes
        reach = scenario.max_step_m * (scenario.num_slots - 1)
        i, j = np.triu_indices(k, 1)
        for _ in range(self.max_tries):
            start = scenario.start_xy + rng.uniform(-self.jitter_m, self.jitter_m, size=(k, 2))
            end = scenario.end_xy + rng.uniform(-self.jitter_m, self.jitter_m, size=(k, 2))
            bs = None
            if self.bs:
                bs = scenario.bs_xy + rng.uniform(-self.bs_jitter_m, self.bs_jitter_m, size=scenario.bs_xy.shape)
            ok = np.all(np.linalg.norm(end - start, axis=-1) <= reach * (1 - 1e-9))
            for pts in (start, end):
                sep = np.sqrt(np.sum((pts[i] - pts[j]) ** 2, axis=-1) + (alt[i] - alt[j]) ** 2)
                ok = ok and bool(np.all(sep >= scenario.d_min_m * (1 + 1e-9)))
            if ok:
                return start, end, bs
        return scenario.start_xy.copy(), scenario.end_xy.copy(), None


class SlotResult(NamedTuple):
    """What one :meth:`Simulator.step` did, per environment (leading axis E).

    Attributes:
        slot: (E,) the slot n just evaluated.
        rate_per_uav: (E, K) (1 - delta) log2(1 + gamma_k), bits/s/Hz.
        sum_rate: (E,) R[n], bits/s/Hz.
        mi_bits: (E,) radar MI collected in slot n, bits.
        delta: (E,) the delta used (after clipping, shield or replay).
        delta_raised: (E,) how much the MI shield raised delta.
        shield_m: (E,) total distance the shields (reachability, separation, and the MI shield's
            backup moves) moved the UAVs' proposals, m.
        separation_m: (E,) sum over UAV pairs of max(0, D_min - distance) at slot n, m.
        done: (E,) True after the last slot.
        mi_shortfall_bits: (E,) max(0, R^MI_min - MI) at the end of the episode (0 before).
    """

    slot: np.ndarray
    rate_per_uav: np.ndarray
    sum_rate: np.ndarray
    mi_bits: np.ndarray
    delta: np.ndarray
    delta_raised: np.ndarray
    shield_m: np.ndarray
    separation_m: np.ndarray
    done: np.ndarray
    mi_shortfall_bits: np.ndarray


class Simulator:
    """Slot-level state of ``n_envs`` missions and their one-slot step.

    Args:
        scenario: the system (shared by all environments).
        n_envs: number of environments E.
        power: ``"optimized"`` or ``"uniform"`` inner allocator (:mod:`coisac_env.allocation`).
        mi_min_bits: the MI budget (default: the scenario's ``mi_min_bits``).
        mi_shield: the MI shield (see :meth:`step`): False/``"off"``, True/``"latest"``
            (latest-safe: raises delta only by what the rest of the mission could not provide),
            ``"paced"`` (the earlier front-loaded pacing).
        separation_shield: enforce D_min between the UAVs by projecting the proposed positions
            (see :meth:`step`); on by default, like the reachability shield.
        replay: a :class:`~coisac_env.plan.Plan` whose delta and powers are used instead of the
            actions' delta and the allocator (the plan's scenario must match in N, K, M, B).
        replay_mode: ``"powers"`` (delta and powers from the plan, motion from the actions) or
            ``"full"`` (the trajectory from the plan too; actions ignored).
        randomizer: per-reset start/end (and BS) randomization, or None.
        comm_iterations, comm_starts: the optimized communication allocator's effort.
        channel_redraw: with a random ``scenario.channel``, ``"slot"`` (fresh random numbers
            every slot) or ``"episode"`` (one set per episode, applied at each slot's geometry);
            see :meth:`_channel_reset`. Ignored for the paper's model.

    State (all with the environment axis first): ``pos`` (E, K, 2) m, ``bs`` (E, M, 2) m (the
    BS layout of each environment: the scenario's, or drawn by the randomizer), ``slot`` (E,),
    ``mi_bits`` (E,), ``total_rate`` (E,), ``start``/``end`` (E, K, 2) m, ``last_rate`` (E, K)
    (log2(1 + gamma_k) of the previous slot, without the (1 - delta) factor) and
    ``last_delta`` (E,); the episode so far in ``history_*`` arrays (E, N, ...), valid for the
    slots played, ``[:slot]`` (later slots hold an earlier episode's values: resets do not
    clear them; :meth:`episode_plan` zeroes them).
    """

    MI_SHIELD_PACE = 0.5
    #: The latest-safe MI shield's backup rules (:meth:`_set_waypoints`): every UAV holds its
    #: position, flies to its end point, or visits the BS nearest to its start-end segment
    #: (each hovering there until it must leave for its end point).
    BACKUPS = ("hold", "end", "visit")
    #: Relative safety margin of the latest-safe shield (what the rest could provide is taken
    #: as (1 - margin) times its computed value; rounding is many orders below it).
    MI_SHIELD_MARGIN = 1e-9
    #: Rounds of pairwise pushes of the separation shield.
    SEPARATION_SWEEPS = 50
    #: Entries of the latest-safe shield's memo of unit MIs (:meth:`_unit_mi`) before it is cleared.
    UNIT_MEMO_MAX = 200_000
    #: Batches from which the one-call step leaves the slot MI (336 log2 per environment on
    #: paper-1) to numpy, whose vectorized log2 is faster there (measured 1.8 against 0.75 us
    #: per environment at 256 environments; the compiled sum wins for one environment).
    MI_NUMPY_FROM = 8

    def __init__(
        self,
        scenario: Scenario,
        n_envs: int = 1,
        power: str = "optimized",
        mi_min_bits: float | None = None,
        mi_shield: bool | str = False,
        replay: Plan | None = None,
        replay_mode: str = "powers",
        randomizer: Randomizer | None = None,
        comm_iterations: int = 8,
        comm_starts: int = 2,
        separation_shield: bool = True,
        channel_redraw: str = "slot",
    ) -> None:
        if power not in POWER_MODES:
            raise InputError(f"power: expected one of {POWER_MODES}, got {power!r}")
        if replay_mode not in REPLAY_MODES:
            raise InputError(f"replay_mode: expected one of {REPLAY_MODES}, got {replay_mode!r}")
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise InputError(f"n_envs: expected an integer >= 1, got {n_envs!r}")
        self.base_scenario = scenario
        self.scenario = scenario
        self.n_envs = int(n_envs)
        self.power = power
        self.mi_min_bits = float(scenario.mi_min_bits if mi_min_bits is None else mi_min_bits)
        if not (np.isfinite(self.mi_min_bits) and self.mi_min_bits >= 0):
            raise InputError(f"mi_min_bits: expected a finite number >= 0, got {mi_min_bits!r}")
        self.mi_shield_mode = mi_shield_mode(mi_shield)
        self.mi_shield = self.mi_shield_mode != "off"
        self.separation_shield = bool(separation_shield)
        self.randomizer = randomizer
        self.comm_iterations = int(comm_iterations)
        self.comm_starts = int(comm_starts)
        self.replay = replay
        self.replay_mode = replay_mode
        if replay is not None:
            r = replay.scenario
            same = (r.num_slots, r.num_uavs, r.num_bs, r.num_beams) == (
                scenario.num_slots,
                scenario.num_uavs,
                scenario.num_bs,
                scenario.num_beams,
            )
            if not same:
                raise InputError("replay: the plan's scenario differs from the env's in N, K, M or Q*L")
            self._replay_sense = replay.sensing_power.reshape(scenario.num_slots, scenario.num_bs, -1)
        self._codebook = codebook_directions(scenario)  # the same beams whatever the BS layout
        e, n, k, m, b = self.n_envs, scenario.num_slots, scenario.num_uavs, scenario.num_bs, scenario.num_beams
        # per-step buffers of the largest arrays (E M M B floats): reused, not reallocated
        self._coef_buf = SensingCoefficients(np.empty((e, m, b)), np.empty((e, m, m, b)), scenario.noise_bs_w)
        self._sense_buf, self._sinr_buf = np.empty((e, m, b)), np.empty((e, m, b))
        self.pos = np.zeros((e, k, 2))
        self.bs = np.broadcast_to(scenario.bs_xy, (e, m, 2)).copy()
        self.start = np.broadcast_to(scenario.start_xy, (e, k, 2)).copy()
        self.end = np.broadcast_to(scenario.end_xy, (e, k, 2)).copy()
        self.slot = np.zeros(e, dtype=np.int64)
        self.mi_bits = np.zeros(e)
        self.total_rate = np.zeros(e)
        self.last_rate = np.zeros((e, k))
        self.last_delta = np.zeros(e)
        self.history_traj = np.zeros((e, n, k, 2))
        self.history_delta = np.zeros((e, n))
        self.history_comm = np.zeros((e, n, m, k))
        self.history_sense = np.zeros((e, n, m, b))
        self.history_rate = np.zeros((e, n, k))
        self.history_mi = np.zeros((e, n))
        self._rows = np.arange(e)
        self._altitudes = np.ascontiguousarray(scenario.altitudes, dtype=float)
        self._fast: dict | None = None  # the one-call slot's buffers, made on first use
        # the separation shield's horizontal distances: sqrt(D_min^2 - (H_i - H_j)^2), 0 on the diagonal
        dh2 = (self._altitudes[:, None] - self._altitudes[None, :]) ** 2
        self._hreq = np.sqrt(np.maximum(scenario.d_min_m**2 - dh2, 0.0))
        np.fill_diagonal(self._hreq, 0.0)
        # the latest-safe MI shield's backup waypoints (E, C, K, 2), set at reset
        self._waypoints = np.zeros((e, len(self.BACKUPS), k, 2))
        self._waypoints_due = np.ones(e, dtype=bool)  # set on first use after a reset (_backup_paths)
        self._best_backup = np.full(e, self.BACKUPS.index("visit"))
        # capacity_bits() of the current positions, as the latest-safe shield's last step found it (NaN: not known)
        self._capacity = np.full(e, np.nan)
        # the uniform sensing powers at delta = 1 (M, B) W, as uniform_sensing_power gives them
        self._unit_power = np.ascontiguousarray(uniform_sensing_power(np.ones(1), scenario)[0])
        self._unit_memo: dict[bytes, float] = {}  # (positions, BS layout) bytes -> unit MI, bits
        self._channel_init(channel_redraw)
        self.reset()

    # --- state ---------------------------------------------------------------------------
    @property
    def num_slots(self) -> int:
        return self.scenario.num_slots

    def reset(
        self,
        mask: np.ndarray | None = None,
        rngs: np.random.Generator | Sequence[np.random.Generator | None] | None = None,
    ) -> None:
        """Start a new mission in the environments selected by ``mask`` (default all).

        Args:
            mask: (E,) boolean, or None for all.
            rngs: the generator(s) the randomizer draws from: one per environment (a
                sequence of length E), or one for a single environment. Without generators
                (or without a randomizer) the start and end points are left as they are.
        """
        idx = np.arange(self.n_envs) if mask is None else np.flatnonzero(mask)
        if self.randomizer is not None and rngs is not None:
            if isinstance(rngs, np.random.Generator):
                rngs = [rngs] * self.n_envs
            for i in idx:
                start, end, bs = self.randomizer.draw(self.base_scenario, rngs[i])
                self.start[i], self.end[i] = start, end
                self.bs[i] = self.base_scenario.bs_xy if bs is None else bs
        if self.replay is not None and self.replay_mode == "full":
            self.start[idx] = self.replay.trajectory[0]
            self.end[idx] = self.replay.trajectory[-1]
        self.pos[idx] = self.start[idx]
        self.slot[idx] = 0
        self.mi_bits[idx] = 0.0
        self.total_rate[idx] = 0.0
        self.last_rate[idx] = 0.0
        self.last_delta[idx] = 0.0
        self._channel_reset(idx, rngs)
        self._waypoints_due[idx] = True  # the backup waypoints follow on first use
        self._capacity[idx] = np.nan
        # history_* rows are not cleared: slots >= slot hold an earlier episode's values

    def mi_remaining(self) -> np.ndarray:
        """(E,) max(0, R^MI_min - MI so far), bits."""
        return np.maximum(self.mi_min_bits - self.mi_bits, 0.0)

    def moves_left(self) -> np.ndarray:
        """(E,) moves from the current slot to the last one, N - 1 - n."""
        return self.num_slots - 1 - self.slot

    def _set_waypoints(self, idx: np.ndarray) -> None:
        """The backup waypoints of environments ``idx`` (their start, end and BS points)."""
        wp = self._waypoints
        wp[idx, 0] = np.nan  # hold
        wp[idx, 1] = self.end[idx]
        # visit: the BS nearest to the segment start -> end of each UAV
        a, b = self.start[idx][:, :, None, :], self.end[idx][:, :, None, :]  # (I, K, 1, 2)
        v = self.bs[idx][:, None, :, :]  # (I, 1, M, 2)
        ab = b - a
        t = np.clip(np.sum((v - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-300), 0.0, 1.0)
        dist = np.linalg.norm(a + t[..., None] * ab - v, axis=-1)  # (I, K, M)
        nearest = np.argmin(dist, axis=-1)  # (I, K)
        wp[idx, 2] = np.take_along_axis(self.bs[idx], nearest[..., None], axis=1)

    def _unit_mi(self, pos: np.ndarray, bs: np.ndarray) -> np.ndarray:
        """Radar MI at delta = 1 with uniform sensing powers, (P,) bits, at positions (P, K, 2)
        with BS layouts (P, M, 2): a lower bound of what the shielded slot collects there."""
        sc = self.scenario
        p = len(pos)
        if p == 0:
            return np.zeros(0)
        if self._fast is None or self._fast["power"] != self.power:
            self._fast = self._fast_buffers()
        # a memo keyed by the exact (positions, BS layout) bytes: the backup paths of successive
        # steps revisit many configurations (hovering at a BS, the forced legs to the end)
        rows = np.concatenate([np.reshape(pos, (p, -1)), np.reshape(bs, (p, -1))], axis=1, dtype=np.float64)
        keys = rows.view(np.dtype((np.void, rows.shape[1] * 8))).ravel().tolist()
        memo = self._unit_memo
        if len(memo) > self.UNIT_MEMO_MAX:
            memo.clear()
        out = np.array([memo.get(key, np.nan) for key in keys])
        new = np.flatnonzero(np.isnan(out))
        if len(new):
            c = self._fast["consts"]
            sinr = np.empty((len(new), sc.num_bs, sc.num_beams))
            # one compiled loop over the positions (serial: mid-size batches every step), the same
            # numbers as sensing_coefficients and sensing_sinr of the uniform powers at delta = 1
            _kernels.uniform_sensing_sinr(
                np.ascontiguousarray(np.reshape(pos, (p, -1, 2))[new], dtype=np.float64),
                np.ascontiguousarray(np.reshape(bs, (p, -1, 2))[new], dtype=np.float64), *c[:7], c[8], c[9],
                self._unit_power, float(sc.noise_bs_w), sinr,
            )  # fmt: skip
            mi = slot_mi(sinr, np.ones(len(new)))
            out[new] = mi
            memo.update(zip([keys[i] for i in new], mi.tolist(), strict=True))
        return out

    def _backup_mi(
        self, envs: np.ndarray, first: np.ndarray, first_slot: np.ndarray, only: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """What each backup rule collects at delta = 1 (uniform powers) from ``first`` (I, K, 2)
        in slot ``first_slot`` (I,) on: (I, C) bits (slots first_slot .. N-1), and the paths
        (I, C, N, K, 2) (rows first_slot.. valid). ``only`` (I,): one rule per environment
        instead of all (then C = 1)."""
        sc, n_slots = self.scenario, self.num_slots
        due = envs[self._waypoints_due[envs]]
        if len(due):
            self._set_waypoints(due)
            self._waypoints_due[due] = False
        wp = self._waypoints[envs] if only is None else self._waypoints[envs, only][:, None]
        c = wp.shape[1]
        paths = np.zeros((len(envs), c, n_slots, sc.num_uavs, 2))
        _kernels.waypoint_paths(
            np.ascontiguousarray(first), first_slot, np.ascontiguousarray(self.end[envs]),
            np.ascontiguousarray(wp), n_slots, sc.max_step_m, self._hreq,
            self.separation_shield, self.SEPARATION_SWEEPS, paths,
        )  # fmt: skip
        slots = np.arange(n_slots)
        valid = slots[None, None, :] >= first_slot[:, None, None]  # (I, 1, N)
        # hovering repeats positions: evaluate each run of equal positions once
        same = np.zeros((len(envs), c, n_slots), dtype=bool)
        same[:, :, 1:] = np.all(paths[:, :, 1:] == paths[:, :, :-1], axis=(-2, -1))
        fresh = valid & ~(same & (slots[None, None, :] > first_slot[:, None, None]))
        ii, cc, jj = np.nonzero(fresh)
        mu = np.zeros((len(envs), c, n_slots))
        mu[ii, cc, jj] = self._unit_mi(paths[ii, cc, jj], self.bs[envs][ii])
        # forward fill the repeated slots from the last fresh one
        last = np.where(fresh, slots[None, None, :], 0)
        np.maximum.accumulate(last, axis=-1, out=last)
        filled = np.take_along_axis(mu, last, axis=-1)
        total = np.where(np.broadcast_to(valid, filled.shape), filled, 0.0).sum(axis=-1)
        return total, paths

    def unit_mi_bits(self) -> np.ndarray:
        """(E,) radar MI the current slot collects at delta = 1 with uniform sensing powers at the
        current positions, bits (the latest-safe shield's per-slot unit; memoized)."""
        return self._unit_mi(self.pos, self.bs)

    def capacity_bits(self, where: np.ndarray | None = None) -> np.ndarray:
        """(E,) bits a backup rule still collects from the current positions and slot at delta = 1
        (uniform powers): a lower bound of :meth:`mi_backup_bits` (equal to it where the
        latest-safe shield needed all rules), taken from the shield's last step where it ran
        (free), else computed as :meth:`mi_backup_bits` does (2-3 ms per environment at K = M = 4).

        Args:
            where: optional (E,) bool: only these environments (the others are NaN).
        """
        want = np.ones(self.n_envs, dtype=bool) if where is None else np.asarray(where, dtype=bool)
        out = np.where(want, self._capacity, np.nan)
        over = want & (self.slot >= self.num_slots)
        out[over] = 0.0
        miss = np.flatnonzero(want & ~over & ~np.isfinite(out))
        if len(miss):
            out[miss] = self._best_backup_bits(miss)
        return out

    def mi_backup_bits(self) -> np.ndarray:
        """(E,) the most radar MI one of the backup rules (:data:`BACKUPS`) collects from the
        current positions and slot to the end at delta = 1 (uniform powers), bits: with the
        latest-safe shield, the budget is met whenever this is >= the remaining budget at the
        start of the episode (and, with the separation shield, the backup paths need no
        unresolved separation; see :meth:`step`)."""
        envs = np.flatnonzero(self.slot < self.num_slots)
        out = np.zeros(self.n_envs)
        out[envs] = self._best_backup_bits(envs)
        return out

    def _best_backup_bits(self, envs: np.ndarray) -> np.ndarray:
        """(I,) the best backup rule's bits from the current positions and slots of ``envs``."""
        return self._backup_mi(envs, self.pos[envs], self.slot[envs])[0].max(axis=1)

    # --- powers --------------------------------------------------------------------------
    def _sensing(self, coef, delta, out=None):
        if self.power == "optimized":
            return optimize_sensing_power(coef, delta, self.scenario, exact_value=False, out=out)[0]
        return uniform_sensing_power(delta, self.scenario)

    def _comm(self, gains):
        sc = self.scenario
        if self.power == "optimized":
            return optimize_comm_power(
                gains,
                sc.p_comm_max_w,
                sc.noise_uav_w,
                iterations=self.comm_iterations,
                num_starts=self.comm_starts,
            )[0]
        return uniform_comm_power(gains, sc.p_comm_max_w)

    # --- the one-call slot ---------------------------------------------------------------
    def _fast_buffers(self) -> dict:
        """Buffers and constants of :func:`coisac_env._step_kernels.slot_physics`."""
        sc = self.scenario
        e, m, k = self.n_envs, sc.num_bs, sc.num_uavs
        arr = sc.array
        subsets = _cached_subsets(m, k, float(sc.p_comm_max_w))
        mek = (e, m, k)
        buf = {
            "phi": np.empty(mek), "omega": np.empty(mek), "dist": np.empty(mek), "phases": np.empty((8, e * m * k)),
            "sq": np.empty(mek), "beta": np.empty(mek), "inv_d2": np.empty(mek), "gains": np.empty((e, m, k, k)),
            "comm": np.empty(mek), "comm_val": np.empty(e), "budget": np.empty(e), "sense_val": np.empty(e),
        }  # fmt: skip
        buf["consts"] = (
            self._altitudes,
            float(np.pi * arr.spacing_wavelengths),  # as direction_phases: u / 2
            float(arr.nx),
            float(arr.ny),
            arr.nx,
            arr.ny,
            1.0 / arr.num_elements,
            sc.beta0,
            np.ascontiguousarray(self._codebook.weights, dtype=np.float64),
            sc.radar_ref_gain,
            float(sc.p_comm_max_w),
            float(sc.noise_uav_w),
            subsets,
            min(self.comm_starts, len(subsets) ** m if len(subsets) else 0),
            self.comm_iterations,
            self.power == "optimized",
        )
        buf["power"] = self.power
        coef = self._coef_buf
        buf["after_delta"] = (
            sc.num_beams * sc.p_sense_max_w,  # as allocation.sensing_budget
            DELTA_FLOOR,
            float(coef.noise_w),
            2,  # water-filling rounds (optimize_sensing_power's default)
            *(buf[name] for name in ("phi", "omega", "dist", "phases", "sq", "beta", "inv_d2", "gains")),
            coef.signal, coef.cross, buf["comm"], buf["comm_val"], buf["budget"], self._sense_buf, buf["sense_val"],
            self._sinr_buf,
        )  # fmt: skip
        buf["result"] = (buf["gains"], coef, buf["comm"], self._sense_buf, self._sinr_buf)
        # the batch sizes from which pick() would thread a loop (then the Python path runs)
        b = sc.num_beams
        buf["threaded_from"] = min(
            _allocation_kernels.PARALLEL_FROM, -(-_physics_kernels.PARALLEL_FROM // max(m * k * b, m * m * b, 1))
        )
        return buf

    def _fast_slot(self, delta: np.ndarray):
        """(gains, coef, comm, sense, sensing SINR) of the current slot in one compiled call
        (:func:`coisac_env._step_kernels.slot_physics`, with this slot's channel draw), or None
        where :meth:`step` takes the Python path: a replay, the MI shield (see
        :meth:`_shield_slot_at_one`), a draw the kernel does not take (:meth:`_channel_compiled`)
        or a batch the thread policy splits over threads. Without a random channel :meth:`step`
        runs :meth:`_step_fused` instead (see :meth:`_fused_ok`)."""
        if self.replay is not None or self.mi_shield or not self._channel_compiled():
            return None
        f = self._serial_slot_buffers()
        if f is None:
            return None
        pos = np.ascontiguousarray(self.pos, dtype=np.float64)  # no copy: it always is
        _kernels.slot_physics(pos, self.bs, *f["consts"], delta, *f["after_delta"], *self._channel_factors())
        return f["result"]

    def _serial_slot_buffers(self):
        """The one-call slot's buffers (rebuilt when the power mode changed), or None where the
        thread policy splits this batch over threads (then the Python path runs)."""
        if self._fast is None or self._fast["power"] != self.power:
            self._fast = self._fast_buffers()
        if self.n_envs >= self._fast["threaded_from"] and _kernel_calls.num_threads() > 1:
            return None
        return self._fast

    def _shield_slot_at_one(self):
        """With the MI shield (no replay), the slot's (gains, coef, comm, sensing powers and
        SINRs at delta = 1) from one compiled call (:func:`coisac_env._step_kernels.slot_physics`
        at delta = 1 with this slot's channel draw, bit for bit the functions the Python path
        calls), where the thread policy keeps the batch on one thread and the kernel takes the
        draw; else None."""
        if not self.mi_shield or self.replay is not None or not self._channel_compiled():
            return None
        f = self._serial_slot_buffers()
        if f is None:
            return None
        _kernels.slot_physics(
            self.pos, self.bs, *f["consts"], np.ones(self.n_envs), *f["after_delta"], *self._channel_factors()
        )
        return f["result"]

    def _fused_ok(self) -> bool:
        """Whether :meth:`step` runs as compiled calls (delta clipping,
        :func:`~coisac_env._step_kernels.slot_physics`, then everything else in
        :func:`~coisac_env._step_kernels.finish_step`): no replay, no MI shield, and a batch
        that the thread policy keeps on one thread (a
        batch it would split over threads takes the Python path, where each kernel's threaded
        variant is faster than one parallel loop over the environments running the whole
        slot: measured 24k against 14k env-steps/s at 256 envs, two threads), and no random
        channel (its draw runs through :meth:`_fast_slot` or the Python path)."""
        if self.replay is not None or self.mi_shield or self.channel_random:
            return False
        if self._fast is None or self._fast["power"] != self.power:
            self._fast = self._fast_buffers()
        return self.n_envs < self._fast["threaded_from"] or _kernel_calls.num_threads() <= 1

    def _step_fused(self, velocity: np.ndarray, delta: np.ndarray) -> SlotResult:
        """:meth:`step` in three compiled calls (the same rules; the rates, and below
        :data:`MI_NUMPY_FROM` environments the MI, to about 1e-15 relative of the numpy
        formulas, see :func:`coisac_env._step_kernels.slot_tail`)."""
        sc, f, e = self.scenario, self._fast, self.n_envs
        n = self.slot
        if n.max() >= self.num_slots:
            raise RuntimeError("step: episode is over; call reset() first")
        vel = velocity
        if not (type(vel) is np.ndarray and vel.dtype == np.float64 and vel.shape == self.pos.shape):
            vel = as_rows(velocity, np.shape(velocity), self.pos.shape)
        din = delta
        if not (type(din) is np.ndarray and din.dtype == np.float64 and din.shape == (e,)):
            din = np.asarray(delta, dtype=float).reshape(e)
        out_delta, shield_m, sum_rate, mi, separation, shortfall = (np.empty(e) for _ in range(6))
        nxt, log_rate, rate = np.empty_like(self.pos), np.empty((e, sc.num_uavs)), np.empty((e, sc.num_uavs))
        new_slot, done = np.empty(e, dtype=np.int64), np.empty(e, dtype=bool)
        with_mi = e < self.MI_NUMPY_FROM
        pos = self.pos
        if not (pos.dtype == np.float64 and pos.flags.c_contiguous):  # e.g. assigned from outside
            pos = self.pos = np.ascontiguousarray(pos, dtype=np.float64)
        _kernels.clip_delta(din, out_delta)
        _kernels.slot_physics(pos, self.bs, *f["consts"], out_delta, *f["after_delta"], *self._no_channel)
        gains, coef, comm, sense, sinr_s = f["result"]
        _kernels.finish_step(
            pos, self.end, n, np.ascontiguousarray(vel), out_delta, gains, comm, sense, sinr_s, self.num_slots,
            sc.v_max_mps, sc.slot_s, sc.max_step_m, self._hreq, self.separation_shield, self.SEPARATION_SWEEPS,
            self._altitudes, sc.d_min_m, self.mi_min_bits, float(sc.noise_uav_w), self.mi_bits, self.total_rate,
            self.history_traj, self.history_delta, self.history_comm, self.history_sense, self.history_rate,
            self.history_mi, nxt, shield_m, log_rate, rate, sum_rate, mi, separation, new_slot, done, shortfall,
            with_mi,
        )  # fmt: skip
        if not with_mi:  # numpy's vectorized log2 is faster on large batches (and these are its bits)
            mi = slot_mi(self._sinr_buf, out_delta)
            self.history_mi[self._rows, n] = mi
            self.mi_bits += mi
            shortfall = np.where(done, self.mi_remaining(), 0.0)
        self.last_rate = log_rate
        self.last_delta = out_delta
        self.pos = nxt
        self.slot = new_slot
        self._capacity[:] = np.nan  # no MI shield on this path: capacity_bits() computes
        return SlotResult(n, rate, sum_rate, mi, out_delta, np.zeros(e), shield_m, separation, done, shortfall)

    # --- one slot ------------------------------------------------------------------------
    def step(self, velocity: np.ndarray, delta: np.ndarray) -> SlotResult:
        """Evaluate the current slot of every environment and move to the next.

        Args:
            velocity: (E, K, 2) m/s; each UAV's speed is clipped to V_max. Ignored on the last
                slot and in replay mode ``"full"``.
            delta: (E,) sensing fractions, clipped to [0, 1] (NaN reads as 0, as a non-finite
                velocity entry does: one bad value never poisons the episode; the envs refuse
                non-finite actions before they get here). Ignored in replay mode.

        The motion is shielded first (before the slot is evaluated: the latest-safe MI shield
        looks at the next positions). The reachability shield projects each UAV's proposal (see
        the module docstring); then, with ``separation_shield``, every pair of UAVs is kept at
        a 3-D distance >= D_min (:func:`coisac_env._step_kernels.separation_shield`): the next
        positions are made D_min apart by pairwise pushes, each followed by the projection of
        both UAVs back onto their reachable discs, and kept only if the straight-to-end backup
        from them (every UAV straight to its end point at full speed, then hovering) keeps
        D_min in every later slot; otherwise the UAVs move to the nearest safe blend toward
        that backup's own next step. A proposal that keeps D_min now and along that backup is
        left as it is (bitwise). Guaranteed: start, end and speed always hold, and D_min holds
        in every slot whenever the straight-to-end backup from the start points keeps it (then
        the backup's next step is always safe, by induction). Not guaranteed otherwise (routes
        that must cross): the shield then does its best one step at a time and the residual
        is reported in ``separation_m``.

        With ``mi_shield="latest"`` (or True), delta is raised only by what the rest of the
        mission could not provide (latest-safe). Let V(q, n + 1) be the most MI one of the
        backup rules (:data:`BACKUPS`: hold, fly to the end point, visit the nearest BS; each
        a deterministic motion rule through the same shields) collects in slots n + 1 .. N-1
        from the next positions q at delta = 1 with uniform sensing powers, and m1 the MI of
        this slot at delta = 1 (the best of the allocator's powers and uniform powers). The
        slot must collect need = remaining - (1 - 1e-9) V(q[n+1], n + 1), so delta >=
        min(1, need / m1) (the slot MI is at least delta m1: concave in delta, MI(0) = 0).
        If need > m1, the proposed motion cannot keep the budget reachable: the UAVs follow
        the best backup rule instead for this move (the shield overrides their velocities) and
        the slot collects what that backup's remainder does not. By induction the remaining
        budget never exceeds V at the current positions, so the budget is met whenever it
        was at most V(q^I, 0) at the start (:meth:`mi_backup_bits`; exact up to the margin
        1e-9 and rounding), whatever the actions. A budget above that is pursued by the same
        rule (delta = 1 and the best backup motion), without a guarantee.
        Under a random ``scenario.channel``, V is the nominal (paper) model's while this slot's
        m1 is its realization's: each slot still collects what the nominal remainder asks of it
        when its realization can, but the guarantee is lost, since later slots may realize less
        than V (docs/channels.md, "In the environments").

        With ``mi_shield="paced"``, delta is raised, when needed, to collect at least this slot's share
        of the remaining budget, need = remaining / ceil(MI_SHIELD_PACE (N - n)) with
        MI_SHIELD_PACE = 0.5: pacing that aims to finish the budget within the first half of
        the remaining slots, which leaves a margin for slots (typically late, far from the
        BSs) that cannot deliver their share even at delta = 1; on the last slot need is the
        whole remainder. With m1 the MI this slot would collect at
        delta = 1, delta >= min(1, need / m1) suffices: the slot MI is concave in delta with
        MI(0) = 0 (the powers of the delta = 1 solution, rescaled to delta's budget, are used
        when they collect more than the allocator's).

        Returns:
            A :class:`SlotResult`.

        Raises:
            RuntimeError: if an environment's episode is already over (call :meth:`reset`).
        """
        if self._fused_ok():
            return self._step_fused(velocity, delta)
        sc = self.scenario
        n = self.slot
        if (n >= self.num_slots).any():
            raise RuntimeError("step: episode is over; call reset() first")
        rows = self._rows
        if self.replay is not None:
            delta = self.replay.delta[n]
        # fmax/fmin: NaN reads as 0 (as non-finite velocities do), so delta is always in [0, 1]
        delta = np.fmin(np.fmax(np.asarray(delta, dtype=float).reshape(self.n_envs), 0.0), 1.0)
        geo = self._channel_slot(n)  # this slot's channel realization, if scenario.channel is random
        fast = self._fast_slot(delta)
        at_one = self._shield_slot_at_one() if fast is None else None
        alloc_gains = None  # the gains the comm allocator sees, when not the true ones (CSI error)
        if fast is not None:  # the same numbers in one compiled call
            gains, coef, comm, sense, sinr_s = fast
        elif at_one is not None:  # the same numbers, and the comm and sensing at delta = 1, in one call
            gains, coef, comm_at_one, sense_at_one, sinr_at_one = at_one
        elif self._draw is not None:
            gains, coef, alloc_gains = self._channel_slot_gains(geo)
        else:
            # the environments' current positions (E, K, 2) take the place of the slot axis
            geo = slot_geometry(self.pos, sc, self.bs)  # shared by the comm and the sensing gains
            gains = channel_gains(self.pos, sc, geo)  # (E, M, K, K)
            coef = sensing_coefficients(self.pos, sc, self._codebook, geo, self._coef_buf)  # (E, M, B), (E, M, J, B)
        # motion to slot n + 1, shielded (environments on their last slot stay put)
        if self.replay is not None and self.replay_mode == "full":
            moving = (n < self.num_slots - 1)[:, None, None]
            nxt = np.where(moving, self.replay.trajectory[np.minimum(n + 1, self.num_slots - 1)], self.pos)
            shield_m = np.zeros(self.n_envs)
        else:
            vel = as_rows(velocity, np.shape(velocity), (self.n_envs, sc.num_uavs, 2))
            nxt, shield_m = np.empty_like(self.pos), np.empty(self.n_envs)
            _kernels.shielded_move(
                self.pos, vel, self.end, n, self.num_slots, sc.v_max_mps, sc.slot_s, sc.max_step_m,
                self._hreq, self.separation_shield, self.SEPARATION_SWEEPS, nxt, shield_m,
            )  # fmt: skip
        raised = np.zeros(self.n_envs)
        capacity = np.full(self.n_envs, np.nan)  # what the latest-safe shield finds from the next positions
        if self.replay is not None:
            comm = self.replay.comm_power[n]
            sense = self._replay_sense[n]
        elif fast is None:
            comm = self._comm(gains if alloc_gains is None else alloc_gains) if at_one is None else comm_at_one.copy()
            if self.mi_shield:
                ones = np.ones(self.n_envs)
                if at_one is None:
                    sense1 = self._sensing(coef, ones)
                    m1 = slot_mi(sensing_sinr(coef, sense1), ones)
                else:
                    sense1 = sense_at_one.copy()
                    m1 = slot_mi(sinr_at_one, ones)
                remaining = self.mi_remaining()
                if self.mi_shield_mode == "paced":
                    need = remaining / np.ceil(self.MI_SHIELD_PACE * (self.num_slots - n))
                else:
                    unif1 = uniform_sensing_power(ones, sc)
                    mu1 = slot_mi(sensing_sinr(coef, unif1), ones)
                    sense1 = np.where((mu1 > m1)[:, None, None], unif1, sense1)
                    m1 = np.maximum(m1, mu1)
                    need, nxt, shield_m, capacity = self._latest_safe_need(n, remaining, m1, nxt, shield_m)
                req = np.where(m1 > 0, np.minimum(need / np.maximum(m1, 1e-300), 1.0), np.where(need > 0, 1.0, 0.0))
                new = np.maximum(delta, req)
                raised = new - delta
                delta = new
                sense = self._sensing(coef, delta)
                # the delta = 1 shape rescaled to delta's budget: MI >= delta * m1 by concavity
                scaled = sense1 * (uniform_sensing_power(delta, sc) / uniform_sensing_power(ones, sc))
                mi_a = slot_mi(sensing_sinr(coef, sense), delta)
                mi_b = slot_mi(sensing_sinr(coef, scaled), delta)
                sense = np.where((mi_b > mi_a)[:, None, None], scaled, sense)
            else:
                sense = self._sensing(coef, delta, self._sense_buf)
        sinr = comm_sinr(gains, comm, sc.noise_uav_w)  # (E, K)
        rate = uav_rates(sinr, delta)  # (E, K)
        mi = slot_mi(sensing_sinr(coef, sense, self._sinr_buf) if fast is None else sinr_s, delta)  # (E,)
        slot_rate = rate.sum(axis=-1)
        # bookkeeping
        if self.n_envs == 1:  # plain indices: fancy indexing costs microseconds per array
            i = int(n[0])
            self.history_traj[0, i] = self.pos[0]
            self.history_delta[0, i] = delta[0]
            self.history_comm[0, i] = comm[0]
            self.history_sense[0, i] = sense[0]
            self.history_rate[0, i] = rate[0]
            self.history_mi[0, i] = mi[0]
        else:
            self.history_traj[rows, n] = self.pos
            self.history_delta[rows, n] = delta
            self.history_comm[rows, n] = comm
            self.history_sense[rows, n] = sense
            self.history_rate[rows, n] = rate
            self.history_mi[rows, n] = mi
        self.mi_bits += mi
        self.total_rate += slot_rate
        self.last_rate = np.log2(1.0 + sinr)
        self.last_delta = delta
        # separation at slot n
        separation = np.empty(self.n_envs)
        _kernels.separation_shortfall(self.pos, self._altitudes, sc.d_min_m, separation)
        self._capacity = capacity  # capacity_bits() of the new positions
        self.pos = nxt
        self.slot = n + 1
        done = self.slot >= self.num_slots
        shortfall = np.where(done, self.mi_remaining(), 0.0)
        return SlotResult(
            slot=n,
            rate_per_uav=rate,
            sum_rate=slot_rate,
            mi_bits=mi,
            delta=delta,
            delta_raised=raised,
            shield_m=shield_m,
            separation_m=separation,
            done=done,
            mi_shortfall_bits=shortfall,
        )

    def _latest_safe_need(
        self, n: np.ndarray, remaining: np.ndarray, m1: np.ndarray, nxt: np.ndarray, shield_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The latest-safe MI shield's need (E,) bits for slot n, the next positions (E, K, 2)
        and shield distances (E,), overridden by the best backup where the proposed motion cannot
        keep the budget reachable (see :meth:`step`), and the bits (E,) the backup it judged by
        collects from those positions (NaN where it judged none: budget met, last slot)."""
        need = remaining.copy()
        capacity = np.full(self.n_envs, np.nan)
        envs = np.flatnonzero((n < self.num_slots - 1) & (remaining > 0))
        if len(envs) == 0:
            return need, nxt, shield_m, capacity
        keep = 1.0 - self.MI_SHIELD_MARGIN
        # the backup that was best last time first: when it covers the budget, need = 0 whatever
        # the others give (the same need as from all of them, at a third of the cost)
        one, _ = self._backup_mi(envs, nxt[envs], n[envs] + 1, only=self._best_backup[envs])
        need[envs] = np.maximum(remaining[envs] - keep * one[:, 0], 0.0)
        capacity[envs] = one[:, 0]
        short = envs[need[envs] > 0]
        if len(short):
            later, _ = self._backup_mi(short, nxt[short], n[short] + 1)
            need[short] = np.maximum(remaining[short] - keep * later.max(axis=1), 0.0)
            self._best_backup[short] = np.argmax(later, axis=1)
            capacity[short] = later.max(axis=1)
        stuck = envs[need[envs] > m1[envs]]
        if len(stuck):
            nxt, shield_m = nxt.copy(), shield_m.copy()
            own, paths = self._backup_mi(stuck, self.pos[stuck], n[stuck])
            # the backups' MI from slot n + 1 on: drop this slot's (the same for every backup)
            here = self._unit_mi(self.pos[stuck], self.bs[stuck])
            best = np.argmax(own, axis=1)
            step_to = paths[np.arange(len(stuck)), best, n[stuck] + 1]
            shield_m[stuck] += np.linalg.norm(step_to - nxt[stuck], axis=-1).sum(axis=-1)
            nxt[stuck] = step_to
            capacity[stuck] = own[np.arange(len(stuck)), best] - here
            need[stuck] = np.maximum(remaining[stuck] - keep * capacity[stuck], 0.0)
        return need, nxt, shield_m, capacity

    # --- channel realizations (scenario.channel; docs/channels.md, "In the environments") ---
    def _channel_init(self, redraw: str) -> None:
        """Check ``channel_redraw`` and prepare the channel's state (the random numbers are
        drawn at every reset, :meth:`_channel_reset`)."""
        if not isinstance(redraw, str) or redraw not in CHANNEL_REDRAW_MODES:
            raise InputError(f"channel_redraw: expected one of {', '.join(CHANNEL_REDRAW_MODES)}, got {redraw!r}")
        self.channel_redraw = redraw
        #: True when ``scenario.channel`` is random: then every step applies a realization.
        self.channel_random = self.scenario.channel.random
        self._variates: ChannelVariates | None = None  # per field (E, S, ...), S = N ("slot") or 1
        self._draw: ChannelDraw | None = None  # the current slot's realization, fields (E, ...)
        self._channel_rng = np.random.default_rng()  # for resets without generators
        #: The realizations of the slots played, fields (E, N, ...) (None: the paper's model, or
        #: no step yet).
        self.history_channel: ChannelDraw | None = None
        self._no_channel = (np.empty((0, 0, 0)), np.empty((0, 0, 0)), np.empty((0, 0)))

    def _channel_reset(self, idx: np.ndarray, rngs) -> None:
        """Draw the random numbers of the new episodes of environments ``idx``.

        :func:`~coisac_env.physics.channels.draw_variates` for slots (N,) with
        ``channel_redraw="slot"`` (independent per slot: slot n's realization is slot n of
        ``draw_channel`` of the episode's trajectory with the same generator state), or (1,)
        with ``"episode"`` (the same numbers at every slot: Rician block fading, the 3GPP
        LoS variate and shadowing, a CSI position error and the RCS factors held for the
        episode; the factors still follow each slot's geometry). Drawn from the environment's
        generator (after the randomizer), so the same reset seed gives the same realization;
        nothing is drawn for the paper's model (its generator stream is untouched).
        """
        if not self.channel_random:
            return
        if rngs is None or isinstance(rngs, np.random.Generator):
            gens = [self._channel_rng if rngs is None else rngs] * self.n_envs
        else:
            gens = [self._channel_rng if g is None else g for g in rngs]
        length = self.num_slots if self.channel_redraw == "slot" else 1
        for i in idx:
            v = draw_variates((length,), self.scenario, gens[i])
            if self._variates is None:
                self._variates = ChannelVariates(*(None if a is None else np.zeros((self.n_envs, *a.shape)) for a in v))
            for store, a in zip(self._variates, v, strict=True):
                if a is not None:
                    store[i] = a

    def _channel_slot(self, n: np.ndarray):
        """Set this slot's realization of every environment (``self._draw``; recorded in
        :attr:`history_channel`) from the episode's random numbers at the current positions.
        Returns the geometry it used (None when the model needs none or is the paper's)."""
        self._draw = None
        if not self.channel_random:
            return None
        sc, rows = self.scenario, self._rows
        col = n if self.channel_redraw == "slot" else np.zeros_like(n)
        v = ChannelVariates(*(None if a is None else a[rows, col] for a in self._variates))
        geo = slot_geometry(self.pos, sc, self.bs) if sc.channel.model != "paper" else None
        draw = apply_variates(v, self.pos, sc, geo)
        if self.history_channel is None:
            n_slots = self.num_slots
            self.history_channel = ChannelDraw(
                *(None if a is None else np.zeros((self.n_envs, n_slots, *a.shape[1:])) for a in draw)
            )
        for store, a in zip(self.history_channel, draw, strict=True):
            if a is not None:
                store[rows, n] = a
        self._draw = draw
        return geo

    def _channel_compiled(self) -> bool:
        """False when this slot's draw needs the Python path: a CSI error (allocation on the
        estimates, mispointed beams) or a Swerling II target (an RCS per beam dwell)."""
        d = self._draw
        return d is None or (d.beam_traj is None and (d.target_gain is None or d.target_gain.ndim == 2))

    def _channel_factors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The channel inputs of :func:`coisac_env._step_kernels.slot_physics`: link (E, M, K),
        leg (E, M, K) and sqrt(rho) (E, K), empty arrays where the draw has none."""
        d = self._draw
        if d is None:
            return self._no_channel
        none = self._no_channel
        link = none[0] if d.link_gain is None else np.ascontiguousarray(d.link_gain, dtype=np.float64)
        leg = none[1] if d.leg_gain is None else np.ascontiguousarray(d.leg_gain, dtype=np.float64)
        rho = none[2] if d.target_gain is None else np.ascontiguousarray(np.sqrt(d.target_gain), dtype=np.float64)
        return link, leg, rho

    def _channel_slot_gains(self, geo):
        """(true gains (E, M, K, K), sensing coefficients, the gains the comm allocator sees or
        None) of the current slot under its draw, on the Python path. With a CSI error the
        beams point at each BS's estimates (the true, mispointed gains give the rates) and the
        allocator sees :func:`~coisac_env.physics.channels.csi.estimated_gains`."""
        sc, d = self.scenario, self._draw
        geo = slot_geometry(self.pos, sc, self.bs) if geo is None else geo
        gains = channel_gains(self.pos, sc, geo, link_gain=d.link_gain, beam_traj=d.beam_traj, bs_xy=self.bs)
        alloc = None if d.beam_traj is None else estimated_gains(d.beam_traj, sc, self.bs, d.link_gain)
        coef = sensing_coefficients(self.pos, sc, self._codebook, geo, self._coef_buf, leg_gain=d.leg_gain,
                                    target_gain=d.target_gain)  # fmt: skip
        return gains, coef, alloc

    def channel_draw(self, env: int = 0) -> ChannelDraw | None:
        """Environment ``env``'s channel realization of its episode, fields with a slot axis
        (N, ...) as :func:`~coisac_env.physics.channels.draw_channel` returns them (rows of
        slots not yet played hold an earlier episode's); None for the paper's model (and
        before the first step)."""
        if self.history_channel is None:
            return None
        return ChannelDraw(*(None if a is None else a[env].copy() for a in self.history_channel))

    # --- plans ---------------------------------------------------------------------------
    def episode_scenario(self, env: int = 0) -> Scenario:
        """The scenario of environment ``env``'s episode (its start/end points, BS layout and MI budget)."""
        sc = self.scenario
        start, end, bs = self.start[env], self.end[env], self.bs[env]
        overrides = {}
        if not (np.array_equal(start, sc.start_xy) and np.array_equal(end, sc.end_xy)):
            overrides.update(start_m=start.tolist(), end_m=end.tolist())
        if not np.array_equal(bs, sc.bs_xy):
            overrides["bs_positions_m"] = bs.tolist()
        if self.mi_min_bits != sc.mi_min_bits:
            overrides["mi_min_bits"] = self.mi_min_bits
        return sc.with_overrides(**overrides) if overrides else sc

    def episode_plan(self, env: int = 0, scheme: str = "env") -> Plan:
        """Environment ``env``'s episode so far as a ``coisac-plan/1`` :class:`~coisac_env.plan.Plan`.

        Slots not yet played are filled by holding the current position with delta = 0 and
        zero powers, so the plan of an unfinished episode evaluates to the totals so far; the
        plan of a finished episode is complete. ``extra["episode"]`` records the slots played.
        """
        sc = self.episode_scenario(env)
        played = int(self.slot[env])
        traj = self.history_traj[env].copy()
        traj[played:] = self.pos[env]
        delta, comm, sense = (h[env].copy() for h in (self.history_delta, self.history_comm, self.history_sense))
        for h in (delta, comm, sense):
            h[played:] = 0.0  # slots not played (the history holds an earlier episode there)
        return Plan(
            scenario=sc,
            trajectory=traj,
            delta=delta,
            comm_power=comm,
            sensing_power=sense.reshape(sc.num_slots, sc.num_bs, sc.codebook.q, sc.codebook.l),
            scheme=scheme,
            extra={
                "episode": {
                    "slots_played": played,
                    "sum_rate": float(self.total_rate[env]),
                    "radar_mi": float(self.mi_bits[env]),
                    "power": self.power,
                    "mi_shield": self.mi_shield,
                    "mi_shield_mode": self.mi_shield_mode,
                }
            },
        )
