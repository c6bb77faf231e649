"""CoISAC-v0: the slot-level cooperative ISAC mission as a Gymnasium environment."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from coisac_env import _step_kernels as _kernels
from coisac_env._kernel_calls import as_rows
from coisac_env.allocation import POWER_MODES
from coisac_env.errors import InputError
from coisac_env.info import info_rows
from coisac_env.plan import Plan
from coisac_env.scenario import Scenario, get_scenario
from coisac_env.sim import CHANNEL_REDRAW_MODES, REPLAY_MODES, Randomizer, Simulator, SlotResult, mi_shield_mode

__all__ = [
    "CoISACEnv",
    "ObservationLayout",
    "ENV_OPTIONS",
    "action_array",
    "action_to_controls",
    "check_env_options",
    "check_reset_options",
    "controls_to_action",
    "make_simulator",
    "resolve_scenario",
    "step_rewards",
]

#: log2(1 + gamma) is divided by this in the observation.
RATE_NORM = 20.0
#: Normalised coordinates are clipped to [-POS_BOUND, POS_BOUND].
POS_BOUND = 10.0


#: The keyword options of every view of the simulator (CoISAC-v0, the PettingZoo env, the VecEnvs).
ENV_OPTIONS = ("scenario", "mi_min_bits", "power", "mi_shield", "randomize", "render_mode", "replay", "replay_mode",
               "rate_scale", "separation_penalty", "mi_penalty", "channel_redraw")  # fmt: skip
RENDER_MODES = ("rgb_array",)


def _weight(name: str, value: Any, allow_none: bool = False) -> None:
    """A finite real number >= 0 (bools, strings and huge integers refused)."""
    if value is None and allow_none:
        return
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    try:
        ok = ok and math.isfinite(float(value)) and float(value) >= 0
    except OverflowError:
        ok = False
    if not ok:
        raise InputError(f"{name}: expected a finite number >= 0{' or None' if allow_none else ''}, got {value!r}")


def check_env_options(options: Mapping[str, Any], extra: tuple[str, ...] = ()) -> None:
    """Check env keyword options by name and type, before anything is built.

    Args:
        options: option name -> value, names from :data:`ENV_OPTIONS` (plus ``extra``, which
            the caller checks itself).
        extra: further names the caller accepts (e.g. the VecEnvs' ``scheduler``).

    Raises:
        InputError: naming the option and its value, for an unknown name, a ``power``,
            ``replay_mode`` or ``render_mode`` not among the choices, a ``mi_shield`` that is
            neither a bool nor a mode of :data:`coisac_env.sim.MI_SHIELD_MODES`, a
            ``randomize`` that :meth:`coisac_env.sim.Randomizer.from_option` refuses, or a
            ``mi_min_bits``, ``rate_scale``, ``separation_penalty`` or ``mi_penalty`` that is not a finite number >= 0
            (``mi_min_bits`` and ``rate_scale`` may be None: the defaults), or a
            ``channel_redraw`` not in :data:`coisac_env.sim.CHANNEL_REDRAW_MODES`.
    """
    for name, value in options.items():
        if name not in ENV_OPTIONS and name not in extra:
            known = ", ".join((*ENV_OPTIONS, *extra))
            raise InputError(f"env option {name!r}={value!r}: unknown (known: {known})")
    o = options
    for name, choices in (("power", POWER_MODES), ("replay_mode", REPLAY_MODES)):
        if name in o and (not isinstance(o[name], str) or o[name] not in choices):
            raise InputError(f"{name}: expected one of {', '.join(choices)}, got {o[name]!r}")
    if o.get("render_mode") is not None and o["render_mode"] not in RENDER_MODES:
        raise InputError(f"render_mode: expected one of {', '.join(RENDER_MODES)} or None, got {o['render_mode']!r}")
    if "mi_shield" in o:
        mi_shield_mode(o["mi_shield"])
    if "channel_redraw" in o and (not isinstance(o["channel_redraw"], str) or o["channel_redraw"] not in
                                  CHANNEL_REDRAW_MODES):  # fmt: skip
        raise InputError(f"channel_redraw: expected one of {', '.join(CHANNEL_REDRAW_MODES)}, "
                         f"got {o['channel_redraw']!r}")  # fmt: skip
    if "randomize" in o:
        Randomizer.from_option(o["randomize"])
    if o.get("replay") is not None and not isinstance(o["replay"], (Plan, Mapping)):
        raise InputError(f"replay: expected a plan (or its dict), got {type(o['replay']).__name__}")
    for name in ("mi_min_bits", "rate_scale"):
        if name in o:
            _weight(name, o[name], allow_none=True)
    for name in ("separation_penalty", "mi_penalty"):
        if name in o:
            _weight(name, o[name])


def check_reset_options(options: Any, where: str = "reset") -> None:
    """None or an empty dict; anything else raises :class:`InputError` naming the option: no view
    of the simulator takes reset options (the scenario, the budget and the randomization are
    constructor options)."""
    if options is None or (isinstance(options, dict) and not options):
        return
    if not isinstance(options, dict):
        raise InputError(f"{where}: options must be a dict or None, got {type(options).__name__}")
    name = next(iter(options))
    raise InputError(f"{where}: options[{name!r}]={_short(options[name])}: CoISAC takes no reset options (the "
                     "scenario, the budget and the randomization are constructor options)")  # fmt: skip


def resolve_scenario(scenario: str | Scenario) -> Scenario:
    """A :class:`Scenario` from a preset name, a JSON file path or a Scenario."""
    return scenario if isinstance(scenario, Scenario) else get_scenario(str(scenario))


#: The keyword options of :func:`make_simulator` (the rest of an env's options are reward weights
#: and view settings); the batched views pick these out of their keyword arguments.
SIM_OPTIONS = ("scenario", "mi_min_bits", "power", "mi_shield", "randomize", "replay", "replay_mode", "channel_redraw")


def make_simulator(
    scenario: str | Scenario,
    n_envs: int = 1,
    mi_min_bits: float | None = None,
    power: str = "optimized",
    mi_shield: bool = False,
    randomize: bool | Randomizer | Mapping[str, Any] = False,
    replay: Plan | dict | None = None,
    replay_mode: str = "powers",
    channel_redraw: str = "slot",
) -> Simulator:
    """The :class:`~coisac_env.sim.Simulator` every env builds from its keyword arguments."""
    sc = resolve_scenario(scenario)
    if isinstance(replay, dict):
        replay = Plan.from_dict(replay)
    randomizer = Randomizer.from_option(randomize)
    return Simulator(
        sc,
        n_envs=n_envs,
        power=power,
        mi_min_bits=mi_min_bits,
        mi_shield=mi_shield,
        replay=replay,
        replay_mode=replay_mode,
        randomizer=randomizer,
        channel_redraw=channel_redraw,
    )


def action_array(action: Any, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """``action`` as an array of exactly ``shape`` with a real (integer or float) dtype.

    Raises:
        InputError: for strings, bools, complex numbers, objects, ragged sequences or another
            shape (never reshaped, even when the total size matches).
    """
    try:
        a = np.asarray(action)
    except (ValueError, TypeError) as exc:
        raise InputError(f"{name}: expected an array of shape {shape}, got {type(action).__name__} ({exc})") from None
    if a.dtype.kind not in "fiu":
        raise InputError(f"{name}: expected real numbers, got dtype {a.dtype} ({_short(action)})")
    if a.shape != shape:
        raise InputError(f"{name}: expected shape {shape}, got shape {a.shape}")
    return a


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def action_to_controls(
    action: np.ndarray, scenario: Scenario, describe: Callable[[int], str] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Map actions (E, 2K + 1) in [-1, 1] to velocities (E, K, 2) m/s and delta (E,).

    a[2k:2k+2] is UAV k's velocity in units of V_max (vectors longer than 1 are scaled back to
    the unit disc, so the speed is at most V_max); delta = (a[2K] + 1) / 2. Out-of-range
    entries are clipped to [-1, 1] first.

    Args:
        action: (..., 2K + 1) real numbers.
        scenario: gives K and V_max.
        describe: names the entry at a flat (row-major) index in error messages (default
            ``action[i, j]``); the envs name the agent or the env index.

    Raises:
        InputError: for a non-real dtype, a last axis other than 2K + 1 or a non-finite entry
            (nothing is computed from such an action, so the caller's state is untouched).
    """
    k = scenario.num_uavs
    a = np.asarray(action)
    if a.dtype.kind not in "fiu":
        raise InputError(f"action: expected real numbers, got dtype {a.dtype}")
    lead = a.shape[:-1]
    if a.ndim == 0 or a.shape[-1] != 2 * k + 1:
        raise InputError(f"action: expected {2 * k + 1} entries per environment, got shape {a.shape}")
    vel, delta = np.empty((*lead, k, 2)), np.empty(lead)
    rows = as_rows(a, a.shape, (-1, 2 * k + 1))
    bad = _kernels.action_controls(rows, k, float(scenario.v_max_mps), vel.reshape(-1, k, 2), delta.reshape(-1))
    if bad >= 0:
        where = describe(bad) if describe else "action[" + ", ".join(map(str, np.unravel_index(bad, a.shape))) + "]"
        raise InputError(f"{where}: must be finite, got {float(rows.flat[bad])!r}")
    return vel, delta


def _describe_single(i: int) -> str:
    return f"action[{i}]"


def controls_to_action(pos: np.ndarray, next_pos: np.ndarray, delta: np.ndarray, scenario: Scenario) -> np.ndarray:
    """The action (..., 2K + 1) that moves UAVs from ``pos`` toward ``next_pos`` (..., K, 2) with ``delta``.

    The inverse of :func:`action_to_controls` for feasible moves (||next - pos|| <= V_max tau).
    """
    step = (np.asarray(next_pos, dtype=float) - pos) / scenario.max_step_m
    a = np.concatenate([step.reshape(*step.shape[:-2], -1), (2.0 * np.asarray(delta) - 1.0)[..., None]], axis=-1)
    return np.clip(a, -1.0, 1.0).astype(np.float32)


class ObservationLayout:
    """The flat observation of :class:`CoISACEnv` (E, D) float32 and its normalization.

    Coordinates are normalised as (p - centre) / scale, where centre is the middle of the
    bounding box of the scenario's BSs, start and end points and scale is half its largest
    side plus 100 m (so the nominal layout lies within [-1, 1]).
    """

    def __init__(self, scenario: Scenario) -> None:
        pts = np.vstack([scenario.bs_xy, scenario.start_xy, scenario.end_xy])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        self.centre = 0.5 * (lo + hi)
        self.scale = float(0.5 * np.max(hi - lo) + 100.0)
        k, m = scenario.num_uavs, scenario.num_bs
        self.k, self.m = k, m
        self.size = 6 * k + 2 * m + 3
        low = np.concatenate([np.full(4 * k + 2 * m, -POS_BOUND), np.zeros(k), [0.0, 0.0], np.zeros(k), [0.0]]).astype(
            np.float32
        )
        high = np.concatenate(
            [np.full(4 * k + 2 * m, POS_BOUND), np.ones(k), [1.0, 1.0], np.full(k, 5.0), [1.0]]
        ).astype(np.float32)
        self.low, self.high = low, high

    def norm(self, p: np.ndarray) -> np.ndarray:
        return (p - self.centre) / self.scale

    def consts(self, sim: Simulator) -> np.ndarray:
        """(7,) float64 constants of the observation kernels: centre x, centre y, scale, max
        step (m), N, R^MI_min (bits), rate normalization (rebuilt when one of them changes)."""
        key = (sim.scenario.max_step_m, sim.num_slots, sim.mi_min_bits)
        if getattr(self, "_consts_key", None) != key:
            self._consts = np.array([*self.centre, self.scale, *key, RATE_NORM], dtype=np.float64)
            self._consts_key = key
        return self._consts

    def build(self, sim: Simulator) -> np.ndarray:
        """(E, D) observations of every environment of ``sim`` (one compiled loop)."""
        consts = self.consts(sim)
        out = np.empty((sim.n_envs, self.size), dtype=np.float32)
        _kernels.observation(
            sim.pos,
            sim.end,
            sim.bs,
            sim.slot,
            sim.mi_bits,
            sim.last_rate,
            sim.last_delta,
            consts,
            self.low,
            self.high,
            out,
        )
        return out


def step_rewards(
    res: SlotResult, sim: Simulator, rate_scale: float, separation_penalty: float, mi_penalty: float
) -> np.ndarray:
    """(E,) rewards of one step (see :class:`CoISACEnv`, "Rewards")."""
    sc = sim.scenario
    reward = rate_scale * res.sum_rate - separation_penalty * res.separation_m / max(sc.d_min_m, 1e-9)
    if sim.mi_min_bits > 0:
        reward = reward - mi_penalty * res.mi_shortfall_bits / sim.mi_min_bits
    return reward


def step_reward_one(res: SlotResult, sim: Simulator, rate_scale: float, separation_penalty: float,
                    mi_penalty: float) -> float:  # fmt: skip
    """:func:`step_rewards` of environment 0 as a Python float: the same IEEE operations in the
    same order (so the same bits), without numpy's per-call cost on one-element arrays."""
    reward = rate_scale * float(res.sum_rate[0]) - separation_penalty * float(res.separation_m[0]) / max(
        sim.scenario.d_min_m, 1e-9
    )
    if sim.mi_min_bits > 0:
        reward = reward - mi_penalty * float(res.mi_shortfall_bits[0]) / sim.mi_min_bits
    return reward


class CoISACEnv(gym.Env):
    """Cooperative ISAC mission of K UAVs served and sensed by M base stations, one slot per step.

    ## Description

    K UAVs fly from their start points q^I to their end points q^F over N time slots at fixed
    altitudes while M ground BSs with uniform planar arrays first scan a Q x L beam codebook
    (sensing, a fraction delta of the slot) and then serve every UAV with noncoherent
    cooperative MRT beams (communication, the rest of the slot), as in the paper
    "Cooperative ISAC for LAE" (Section II; ``docs/envs.md``). The agent steers the UAVs and
    picks each slot's delta; an inner allocator picks the slot's powers. The goal is the
    largest mission sum rate sum_n R[n] while the cumulative radar mutual information (MI)
    reaches the budget R^MI_min. All physics comes from :mod:`coisac_env.physics` through
    :class:`coisac_env.sim.Simulator`.

    Step n (n = 0..N-1) evaluates slot n at the current positions q[n] with the action's
    delta, then moves the UAVs to q[n+1] with the action's velocities; the last step's
    velocities are ignored. A reachability shield keeps every end point reachable and puts
    the last slot exactly on it, so start, end and speed constraints always hold.

    ## Action Space

    ``Box(-1, 1, (2K + 1,), float32)``:

    | Index       | Action                         | Mapping                                          |
    |-------------|--------------------------------|--------------------------------------------------|
    | 2k, 2k+1    | UAV k's velocity (x, y)        | V_max * a / max(1, ||a||)  (m/s; speed <= V_max)  |
    | 2K          | sensing fraction delta of slot | (a + 1) / 2, in [0, 1]                           |

    :meth:`action_for` gives the action that moves the UAVs to given next positions. An action
    is real numbers (integer or float dtype) of exactly this shape, every entry finite; any
    other (NaN, inf, strings, bools, complex, another shape) raises
    :class:`~coisac_env.errors.InputError` naming the entry, before anything changes, so the
    episode goes on as if that call had not been made.

    ## Observation Space

    ``Box((6K + 2M + 3,), float32)``; coordinates are normalised, (p - c) / s, with c the
    centre of the bounding box of BSs, start and end points and s half its largest side
    plus 100 m (``env.unwrapped.layout``); clipped to the bounds shown.

    | Index              | Observation                                         | Min | Max |
    |--------------------|-----------------------------------------------------|-----|-----|
    | 0 .. 2K-1          | UAV positions q_k[n], normalised (x, y per UAV)      | -10 | 10  |
    | 2K .. 4K-1         | end points q^F_k, normalised                         | -10 | 10  |
    | 4K .. 4K+2M-1      | BS positions v_m, normalised                         | -10 | 10  |
    | 4K+2M .. 5K+2M-1   | ||q^F_k - q_k|| / ((N-1-n) V_max tau) (1: must fly straight; 0 on the last slot) | 0 | 1 |
    | 5K+2M              | slot fraction n / (N - 1)                            | 0   | 1   |
    | 5K+2M+1            | remaining MI fraction max(0, R^MI_min - MI) / R^MI_min | 0 | 1   |
    | 5K+2M+2 .. 6K+2M+1 | last slot's log2(1 + gamma_k) / 20 (0 at reset)      | 0   | 5   |
    | 6K+2M+2            | last slot's delta (0 at reset)                       | 0   | 1   |

    ## Rewards

    r_n = rate_scale * R[n] - separation_penalty * sum_{i<j} max(0, D_min - d_ij[n]) / D_min
    - [n = N-1] mi_penalty * max(0, R^MI_min - MI) / R^MI_min, where
    R[n] = (1 - delta[n]) sum_k log2(1 + gamma_k[n]) in bits/s/Hz. Defaults: rate_scale =
    1 / (10 K), separation_penalty = 1, mi_penalty = 50 (missing the whole budget costs
    about as much as a typical mission's rate reward).

    ``info`` carries the raw figures: ``rate_per_uav`` (K,) bits/s/Hz, ``sum_rate`` (R[n]),
    ``mi_slot_bits``, ``mi_bits`` (so far), ``mi_remaining_bits``, ``delta`` (used),
    ``delta_raised`` (by the MI shield), ``shield_m`` (how far the reachability shield moved
    the proposed positions, m), ``separation_m`` (sum of D_min shortfalls, m),
    ``separation_violation`` (bool), ``speed_violation`` (always False: enforced),
    ``mi_shortfall_bits`` (at the end, else 0), ``slot`` (n), ``episode_sum_rate`` (so far).

    ## Starting State

    Every UAV at its start point q^I (slot 0), MI 0. With ``randomize=True`` start and end
    points are redrawn at every reset (:class:`coisac_env.sim.Randomizer`: uniform in
    +-50 m squares around the scenario's points, redrawn until separated and reachable),
    from the generator seeded by ``reset(seed=...)``.

    ## Episode End

    Termination after exactly N steps (the mission is over; the last slot is at q^F). There
    is no truncation; with ``gym.make`` no TimeLimit is added (the horizon is N).

    ## Arguments

    ``gym.make("CoISAC-v0", scenario="paper-1", mi_min_bits=None, power="optimized",
    mi_shield=False, randomize=False, render_mode=None, replay=None, replay_mode="powers",
    rate_scale=None, separation_penalty=1.0, mi_penalty=50.0, channel_redraw="slot")``

    * ``scenario``: a preset name (``paper-1``, ``paper-2``), a scenario/plan JSON path or a
      :class:`~coisac_env.scenario.Scenario`.
    * ``mi_min_bits``: the MI budget (default: the scenario's).
    * ``power``: ``"optimized"`` or ``"uniform"`` inner allocator (:mod:`coisac_env.allocation`).
    * ``mi_shield``: raise delta when needed to keep the MI budget reachable
      (:meth:`coisac_env.sim.Simulator.step`).
    * ``randomize``: True, a :class:`~coisac_env.sim.Randomizer` (e.g. with ``bs=True``), or
      an object of its fields (``--env-opt 'randomize={"bs": true, "bs_jitter_m": 80}'``).
    * ``render_mode``: None or ``"rgb_array"``.
    * ``replay``: a :class:`~coisac_env.plan.Plan` (or its dict): delta and powers come from
      it; with ``replay_mode="full"`` the trajectory too (actions ignored).
    * ``rate_scale``, ``separation_penalty``, ``mi_penalty``: the reward weights (finite, >= 0).
    * ``channel_redraw``: with a random ``scenario.channel`` (``--set channel.model=rician``),
      ``"slot"`` (fresh random numbers every slot) or ``"episode"`` (one set per episode);
      drawn from the generator seeded by ``reset(seed=...)`` (docs/channels.md, "In the
      environments"). The paper's model draws nothing.

    An unknown option or a bad value (``power="foo"``, ``mi_min_bits=nan``, ``mi_penalty=inf``)
    raises :class:`~coisac_env.errors.InputError` naming it (:func:`check_env_options`).

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenario: str | Scenario = "paper-1",
        mi_min_bits: float | None = None,
        power: str = "optimized",
        mi_shield: bool = False,
        randomize: bool | Randomizer = False,
        render_mode: str | None = None,
        replay: Plan | dict | None = None,
        replay_mode: str = "powers",
        rate_scale: float | None = None,
        separation_penalty: float = 1.0,
        mi_penalty: float = 50.0,
        channel_redraw: str = "slot",
        **unknown: Any,
    ) -> None:
        check_env_options({
            "mi_min_bits": mi_min_bits, "power": power, "mi_shield": mi_shield, "randomize": randomize,
            "render_mode": render_mode, "replay": replay, "replay_mode": replay_mode, "rate_scale": rate_scale,
            "separation_penalty": separation_penalty, "mi_penalty": mi_penalty, "channel_redraw": channel_redraw,
            **unknown,
        })  # fmt: skip
        self.render_mode = render_mode
        self.sim = make_simulator(scenario, 1, mi_min_bits, power, mi_shield, randomize, replay, replay_mode,
                                  channel_redraw=channel_redraw)  # fmt: skip
        sc = self.sim.scenario
        self.rate_scale = 1.0 / (10.0 * sc.num_uavs) if rate_scale is None else float(rate_scale)
        self.separation_penalty = float(separation_penalty)
        self.mi_penalty = float(mi_penalty)
        self.layout = ObservationLayout(sc)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2 * sc.num_uavs + 1,), dtype=np.float32)
        self.observation_space = spaces.Box(self.layout.low, self.layout.high, dtype=np.float32)
        self._last: SlotResult | None = None

    @property
    def scenario(self) -> Scenario:
        """The current episode's scenario (randomized start, end and BS points included)."""
        return self.sim.episode_scenario(0)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        check_reset_options(options)  # before anything changes
        super().reset(seed=seed)
        self.sim.reset(rngs=self.np_random)
        self._last = None
        return self.layout.build(self.sim)[0], self._info(None)

    def step(self, action):
        # checked before anything changes: a bad action raises InputError and the episode goes on
        a = action_array(action, self.action_space.shape)
        vel, delta = action_to_controls(a[None], self.sim.scenario, _describe_single)
        res = self.sim.step(vel, delta)
        self._last = res
        reward = step_reward_one(res, self.sim, self.rate_scale, self.separation_penalty, self.mi_penalty)
        obs = self.layout.build(self.sim)[0]
        return obs, reward, bool(res.done[0]), False, self._info(res)

    def _info(self, res: SlotResult | None) -> dict[str, Any]:
        return info_rows(self.sim, res)[0]  # the one info builder of every view

    def action_for(self, next_pos: np.ndarray, delta: float) -> np.ndarray:
        """The action moving the UAVs from their current positions to ``next_pos`` (K, 2) with ``delta``."""
        return controls_to_action(self.sim.pos[0], next_pos, np.asarray(delta), self.sim.scenario)

    def episode_plan(self, scheme: str = "env") -> Plan:
        """The episode so far as a ``coisac-plan/1`` :class:`~coisac_env.plan.Plan` (``.to_dict()`` for JSON).

        Its :meth:`~coisac_env.plan.Plan.evaluate` reproduces the episode's sum rate and MI.
        """
        return self.sim.episode_plan(0, scheme=scheme)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from coisac_env.render import render_frame

        return render_frame(self.sim, 0, self._last)
