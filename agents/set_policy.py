"""A K/M/N-agnostic policy: per-UAV entity features, deep sets over the BSs and the other UAVs.

The flat observation of CoISAC-v0 (6K + 2M + 3 numbers) fixes K and M. This policy sees the
mission as sets instead, so the same weights act on any number of UAVs K, BSs M and slots N:

* **UAV i itself** (:data:`UAV_FEATURES`): (q^F_i - q_i) / L, ||q^F_i - q_i|| / ((N-1-n) V_max tau)
  (1: it must fly straight now), last slot's log2(1 + gamma_i) / 20; L = V_max tau (N - 1),
  the mission's reach, is the length unit (so N and the slot length drop out);
* **the BSs**, a set: (v_m - q_i) / L and ||v_m - q_i|| / L for every BS m, encoded by one
  shared network and pooled (masked mean and max): invariant to the BS order and size;
* **the other UAVs**, a set: (q_j - q_i) / L, ||q_j - q_i|| / D_min - 1 (clipped), pooled the same;
* **globals** (:data:`GLOBAL_FEATURES`): time to go (N-1-n)/(N-1), budget to go
  max(0, R^MI_min - MI) / R^MI_min, budget pace (budget to go over time to go, clipped), last delta.

Per UAV, an MLP of [self, pooled BSs, pooled UAVs, globals] gives a latent z_i; a shared head
maps z_i to UAV i's velocity (2, in units of V_max) and a delta vote; delta is the mean vote
(the MI budget and delta are shared by all UAVs). The critic pools the z_i. So the actor is
equivariant to permutations of the UAVs and invariant to the order of the BSs (tested).

For SB3's PPO the sets are padded to ``k_max`` UAVs and ``m_max`` BSs with validity masks
(:class:`SetLayout`); :class:`SetActorCriticPolicy` is an SB3 ``ActorCriticPolicy`` whose
networks are those above; :class:`SetVecEnv` steps a batch of missions whose K, M, BS layout,
start and end points and budget are redrawn at every reset (:class:`ScenarioSampler`,
``--env-opt randomize={"k": [2, 3, 4], "m": [2, 3, 4]}``); :class:`SetPolicy` runs a trained
network on any scenario (``run_episode``), unpadded.

With ``prior="ascent"`` (``--env-opt prior=ascent``) the network is a residual over
:func:`prior_actions`: the velocity a UAV flies is the one-step rate ascent's
(:mod:`agents.ascent`, a state-feedback rule computed from the same state) plus the network's
output, clipped to V_max, and delta is a capacity-paced rule's plus the network's vote; cloning
then fits the plan's tracking velocity and delta minus the prior's. Both heads start at zero,
so an untrained network is the prior itself, under the env's shields.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from agents._set_kernels import actor_weight_count, flat_weights, set_actor, set_inputs
from coisac_env.ascent import AscentRule
from coisac_env.errors import InputError
from coisac_env.scenario import Scenario
from coisac_env.sim import Simulator

__all__ = [
    "GLOBAL_FEATURES",
    "HELDOUT_SEED0",
    "UAV_FEATURES",
    "ScenarioSampler",
    "SetLayout",
    "SetNet",
    "SetActorCriticPolicy",
    "SetPolicy",
    "SetVecEnv",
    "CompiledSetNet",
    "SetDemonstrations",
    "pretrain_set",
    "read_set_plans",
    "set_demonstrations",
    "set_features",
    "check_set_env_options",
    "make_set_ppo",
    "set_sizes",
    "set_unit",
    "build_set_policy",
    "randomize_sampler",
    "set_training_env",
    "PRIORS",
    "check_prior",
    "check_prior_rule",
    "check_prior_fallback",
    "check_prior_portfolio",
    "portfolio_rules",
    "PORTFOLIO",
    "rule_options",
    "prior_actions",
]

UAV_FEATURES = ("to_end_x", "to_end_y", "reach_used", "last_rate")
GLOBAL_FEATURES = ("time_to_go", "budget_to_go", "budget_pace", "last_delta")
#: Raw per-UAV inputs of the network: position / L (2), end / L (2), reach used, last rate.
_UAV_RAW = 6
#: Scenario seeds of the held-out scenarios start here; training draws (the VecEnv's resets and
#: the behaviour-cloning pool) use seeds below it, so the two sets are disjoint by construction.
HELDOUT_SEED0 = 1_000_000
#: Network sizes (hidden units of the entity encoders and of the per-UAV MLP).
HIDDEN = 64
RATE_NORM = 20.0
#: Priors a set policy's actions are residuals over (``--env-opt prior=...``).
PRIORS = ("none", "ascent")
#: The ascent prior's delta, min(1, PACE (B / C) (u / (C / S)) ** EFFICIENCY_POWER) (see
#: :func:`prior_actions`). Picked on 50 training-side scenarios (cloning-pool seeds 0-39 and the
#: benchmark's 10 moved-BS layouts; mean share of their AO-SCA plans, the ascent motion, the
#: latest-safe shield under it): the shield alone 94.6 %; power 0 (pacing by capacity only) at
#: PACE 0.25 / 0.5 / 0.75 / 1: 95.5 / 96.8 / 97.3 / 96.6 %; power 1 at 0.5 / 0.75 / 1: 98.7 /
#: 98.8 / 98.3 %; power 2 at 0.25 / 0.35 / 0.5 / 0.75: 97.9 / 99.0 / 99.3 / 99.1 %; power 3 at
#: 0.25 / 0.35 / 0.5: 98.9 / 99.2 / 99.2 %. (The same trajectories with the optimizer's delta
#: schedule: 100.3 %.)
PACE, EFFICIENCY_POWER = 0.5, 2.0
#: The ascent prior's motion rule: :class:`~coisac_env.ascent.AscentRule`'s defaults (see there for how
#: they were chosen on the same 50 training-side scenarios). Models trained before 2026-12-24 late
#: with ``prior=ascent`` were trained under :data:`coisac_env.ascent.PLAIN_RULE` (evening) or
#: ``AscentRule(screen=12, refine=True)`` (night) and now fly this rule under their residual.
PRIOR_RULE = AscentRule()
#: Variants of the prior's rule (fields that differ from the run's rule) that a set policy with
#: ``prior_portfolio=true`` also flies: it plays the mission once under the run's rule and once
#: under each variant on its own simulator (the nominal model of the mission: the policy knows the
#: scenario), and keeps the best episode (:meth:`SetPolicy.run_episode`). The rule's outcome moves
#: by a few points between close settings (each setting wins on some missions), so the best of a
#: few is worth more than any one. Picked greedily on the same 50 training-side scenarios (prior
#: alone, mean over the scenarios of the best episode's share of their AO-SCA plans; each variant
#: alone is within 1.6 points of the run's rule): the rule alone 103.2 % (lowest 91.9 %); with the
#: first variant 104.3; two 104.7 (lowest 94.7 %); three 105.0; five 105.3 (95.1 %); all seven
#: 105.5 %. Of 27 variants tried (attraction 2-8, slack 0-2, 12 or 24 headings, a third step length,
#: one or three passes, 2-6 ascent steps, screens 0-16, no refine, a spare UAV aiming at its end,
#: the delta pacing's constants), these came first.
PORTFOLIO = ({"screen": 0}, {"directions": 24}, {"slack": 1.5}, {"scales": (1.0, 0.5, 0.25)}, {"slack": 2.0},
             {"attraction": 3.0}, {"screen": 16})  # fmt: skip


def check_prior(prior: Any) -> str:
    """``prior`` if it is one of :data:`PRIORS`, else :class:`InputError` naming the option and the value."""
    if prior not in PRIORS:
        raise InputError(f"prior: expected one of {', '.join(PRIORS)}, got {prior!r}")
    return prior


def _rule_fields(value: Any, where: str) -> dict[str, Any]:
    """The AscentRule fields of the JSON object ``value`` (lists as tuples, ints as floats where the
    field is a length), names checked; :class:`InputError` naming ``where`` otherwise."""
    if not isinstance(value, Mapping):
        raise InputError(f"{where}: expected an object of AscentRule fields, got {value!r}")
    known = [f.name for f in dataclasses.fields(AscentRule)]
    for key in value:
        if key not in known:
            raise InputError(f"{where}.{key}: unknown (known: {', '.join(known)})")
    fields = dict(value)

    def as_float(v: Any) -> Any:  # JSON's 0 is an int; the rule's lengths are floats
        return float(v) if isinstance(v, int) and not isinstance(v, bool) else v

    if isinstance(fields.get("scales"), list):  # JSON has no tuples
        fields["scales"] = tuple(as_float(x) for x in fields["scales"])
    for key in ("attraction", "slack"):
        if key in fields:
            fields[key] = as_float(fields[key])
    return fields


def _rule_with(base: AscentRule, fields: Mapping[str, Any], where: str) -> AscentRule:
    """``base`` with ``fields`` replaced; the rule checks its own fields (:class:`InputError` naming ``where``)."""
    try:
        return dataclasses.replace(base, **fields)
    except ValueError as exc:
        raise InputError(f"{where}.{exc}") from None


def check_prior_rule(value: Any) -> AscentRule:
    """The ascent prior's rule from the run option ``prior_rule``: None (:data:`PRIOR_RULE`) or an
    object of :class:`~coisac_env.ascent.AscentRule` fields (the others at their defaults).

    Raises:
        InputError: naming the field and the value.
    """
    if value is None:
        return PRIOR_RULE
    if isinstance(value, AscentRule):
        return value
    return _rule_with(AscentRule(), _rule_fields(value, "prior_rule"), "prior_rule")


def _portfolio_off(value: Any) -> bool:
    """``prior_portfolio`` asks for no variant: None, false or an empty list (not 0: ``0 == False``)."""
    return value is None or value is False or (isinstance(value, list) and not value)


def _portfolio(value: Any, rule: AscentRule) -> list[tuple[dict[str, Any], AscentRule]]:
    """Each variant of the run option ``prior_portfolio`` as (its JSON object, ``rule`` with it):
    checked by entry, field and value (:func:`check_prior_portfolio`)."""
    if _portfolio_off(value):
        return []
    if value is True:
        value = [dict(v) for v in PORTFOLIO]
    if not isinstance(value, list) or len(value) > 16:
        raise InputError(f"prior_portfolio: expected true, false or a list of at most 16 objects of AscentRule "
                         f"fields, got {value!r}")  # fmt: skip
    out = []
    for i, variant in enumerate(value):
        where = f"prior_portfolio[{i}]"
        varied = _rule_with(rule, _rule_fields(variant, where), where)  # checked against the run's rule
        out.append(({k: list(v) if isinstance(v, tuple) else v for k, v in variant.items()}, varied))
    return out


def check_prior_portfolio(value: Any, rule: AscentRule = PRIOR_RULE) -> list[dict[str, Any]]:
    """The run option ``prior_portfolio`` as a list of rule variants (JSON objects of
    :class:`~coisac_env.ascent.AscentRule` fields that differ from the run's ``rule``): None or
    false, none (the run's rule alone); true, :data:`PORTFOLIO`; or such a list (at most 16).

    Raises:
        InputError: naming the entry, the field and the value.
    """
    return [fields for fields, _ in _portfolio(value, rule)]


def check_prior_fallback(value: Any) -> bool:
    """The run option ``prior_fallback`` (None: false): with it, a set policy's episodes also fly
    each of their rules with the prior alone (the residual off) and keep the best episode
    (:meth:`SetPolicy.run_episode`).

    Raises:
        InputError: not true, false or null.
    """
    if value is None or isinstance(value, bool):
        return bool(value)
    raise InputError(f"prior_fallback: expected true or false, got {value!r}")


def _fallback_on(kw: Mapping[str, Any]) -> bool:
    """Whether the options ``kw`` of a set policy's episodes ask for the fallback
    (:func:`check_prior_fallback`); :class:`InputError` if they do without ``prior="ascent"``."""
    on = check_prior_fallback(kw.get("prior_fallback"))
    if on and kw.get("prior", "none") != "ascent":
        raise InputError(f"prior_fallback: only with prior=ascent, got true with prior={kw.get('prior', 'none')}")
    return on


def portfolio_rules(rule: AscentRule, portfolio: Any) -> tuple[AscentRule, ...]:
    """``rule`` and its variants of the run option ``prior_portfolio`` (:func:`check_prior_portfolio`),
    each rule once (a variant equal to the run's rule or to an earlier variant would only play the
    same episode again)."""
    return tuple(dict.fromkeys([rule, *(varied for _, varied in _portfolio(portfolio, rule))]))


def rule_options(rule: AscentRule) -> dict[str, Any]:
    """``rule`` as the JSON object a run's config records (``prior_rule``)."""
    d = dataclasses.asdict(rule)
    d["scales"] = list(d["scales"])
    return d


def prior_actions(sim: Simulator, prior: str, k_max: int, rule: AscentRule | None = None) -> np.ndarray | None:
    """The prior's padded actions (E, 2 k_max + 1) for every environment of ``sim`` in action
    units (velocity / V_max; delta's action 2 delta - 1 last); None for ``prior="none"``.

    ``"ascent"``: the one-step rate ascent's velocities (:func:`coisac_env.ascent.ascent_velocities`
    with ``rule``, default :data:`PRIOR_RULE`) and delta = min(1, :data:`PACE` (B / C) (u / (C / S))
    ** :data:`EFFICIENCY_POWER`), with B the remaining MI budget, C what a backup rule still
    collects from here at delta = 1 (:meth:`~coisac_env.sim.Simulator.capacity_bits`), S the slots
    left (this one included) and u this slot's MI at delta = 1
    (:meth:`~coisac_env.sim.Simulator.unit_mi_bits`): sensing paced by how much of the remaining
    capacity the budget needs, weighted toward the slots where sensing is cheap (near the BSs),
    instead of all at the end (the latest-safe shield alone) or all at the start (pacing by time).
    The latest-safe shield still raises delta where needed.
    """
    if check_prior(prior) == "none":
        return None
    from coisac_env.ascent import ascent_velocities

    k = sim.scenario.num_uavs
    out = np.zeros((sim.n_envs, 2 * k_max + 1))
    vel = ascent_velocities(sim, PRIOR_RULE if rule is None else rule)
    out[:, : 2 * k] = (vel / sim.scenario.v_max_mps).reshape(sim.n_envs, 2 * k)
    need = sim.mi_remaining()
    delta = np.zeros(sim.n_envs)
    due = need > 0
    if due.any():
        cap = sim.capacity_bits(due)[due]
        unit = sim.unit_mi_bits()[due]
        slots_left = (sim.num_slots - sim.slot[due]).astype(float)
        weight = (unit / np.maximum(cap / slots_left, 1e-300)) ** EFFICIENCY_POWER
        pace = PACE * need[due] / np.maximum(cap, 1e-300) * weight
        delta[due] = np.where(cap > 0, np.minimum(1.0, pace), 1.0)
    out[:, -1] = 2.0 * delta - 1.0
    return out


def set_features(sim: Simulator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The entity inputs of every environment of ``sim``.

    Returns:
        uav (E, K, 6): q_k / L (2), q^F_k / L (2), ||q^F_k - q_k|| / ((N-1-n) V_max tau) (0 on
        the last slot), log2(1 + gamma_k) / 20 of the last slot; bs (E, M, 2): v_m / L;
        glob (E, 4): :data:`GLOBAL_FEATURES`. L = V_max tau (N - 1), metres. Positions are
        absolute here; the network only uses differences (translation invariant).
    """
    e, k, m = sim.n_envs, sim.scenario.num_uavs, sim.bs.shape[1]
    uav, bs = np.empty((e, k, _UAV_RAW), np.float32), np.empty((e, m, 2), np.float32)
    glob = np.empty((e, len(GLOBAL_FEATURES)), np.float32)
    # one compiled call (agents._set_kernels.set_inputs): the numpy version's arithmetic, 1/7 of its time
    set_inputs(np.asarray(sim.pos, dtype=float), np.asarray(sim.end, dtype=float), np.asarray(sim.slot),
               np.asarray(sim.last_rate, dtype=float), np.asarray(sim.bs, dtype=float), sim.mi_remaining(),
               float(sim.mi_min_bits), np.asarray(sim.last_delta, dtype=float), int(sim.num_slots),
               float(sim.scenario.max_step_m), float(RATE_NORM), uav, bs, glob)  # fmt: skip
    return uav, bs, glob


def _mlp(i: int, h: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, h), nn.Tanh(), nn.Linear(h, o), nn.Tanh())


def _pool(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Masked mean and max over axis -2: x (..., S, H), mask (..., S) -> (..., 2H); zeros for empty sets."""
    m = mask.unsqueeze(-1)
    count = m.sum(-2).clamp(min=1.0)
    mean = (x * m).sum(-2) / count
    big = torch.where(m > 0, x, torch.full_like(x, -1e9)).max(-2).values
    big = torch.where(m.sum(-2) > 0, big, torch.zeros_like(big))
    return torch.cat([mean, big], -1)


class SetNet(nn.Module):
    """The entity networks: per-UAV latents z (B, K, H), velocity means (B, K, 2), delta (B,) and value (B,).

    Args:
        hidden: width H of every layer.
        d_min_over_l: D_min / L of the training scenarios (the separation feature's unit).
        residual: the outputs are residuals over a prior's actions: both heads start at zero.
    """

    def __init__(self, hidden: int = HIDDEN, d_min_over_l: float = 20.0 / 975.0, residual: bool = False) -> None:
        super().__init__()
        self.d_unit = float(d_min_over_l)
        self.enc_self = _mlp(len(UAV_FEATURES), hidden, hidden)
        self.enc_bs = _mlp(3, hidden, hidden)
        self.enc_uav = _mlp(3, hidden, hidden)
        self.body = _mlp(hidden + 4 * hidden + len(GLOBAL_FEATURES), hidden, hidden)
        self.head_v = nn.Linear(hidden, 2)
        self.head_d = nn.Linear(hidden, 1)
        self.value = nn.Sequential(nn.Linear(2 * hidden + len(GLOBAL_FEATURES), hidden), nn.Tanh(),
                                   nn.Linear(hidden, 1))  # fmt: skip
        nn.init.normal_(self.head_v.weight, std=0.0 if residual else 0.01)
        nn.init.zeros_(self.head_v.bias)
        nn.init.normal_(self.head_d.weight, std=0.0 if residual else 0.01)
        # delta actions start at -1 (delta 0, the shield decides); a residual over a prior starts
        # at exactly 0 (the prior's actions), its heads still get gradients through their weights
        nn.init.constant_(self.head_d.bias, 0.0 if residual else -1.0)

    def latents(self, uav, bs, glob, mask_u, mask_b) -> torch.Tensor:
        """z (B, K, H) from uav (B, K, 6), bs (B, M, 2), glob (B, 4), masks (B, K), (B, M)."""
        pos, end = uav[..., 0:2], uav[..., 2:4]
        own = torch.cat([end - pos, uav[..., 4:6]], -1)
        rel_b = bs.unsqueeze(-3) - pos.unsqueeze(-2)  # (B, K, M, 2)
        rel_b = torch.cat([rel_b, rel_b.norm(dim=-1, keepdim=True)], -1)
        rel_u = pos.unsqueeze(-3) - pos.unsqueeze(-2)  # (B, K, K, 2): [i, j] = q_j - q_i
        sep = (rel_u.norm(dim=-1, keepdim=True) / self.d_unit - 1.0).clamp(-1.0, 4.0)
        rel_u = torch.cat([rel_u, sep], -1)
        k = uav.shape[-2]
        others = mask_u.unsqueeze(-2) * (1.0 - torch.eye(k, dtype=uav.dtype, device=uav.device))  # (B, K, K)
        h_b = _pool(self.enc_bs(rel_b), mask_b.unsqueeze(-2).expand(*rel_b.shape[:-1]))
        h_u = _pool(self.enc_uav(rel_u), others)
        g = glob.unsqueeze(-2).expand(*uav.shape[:-1], glob.shape[-1])
        return self.body(torch.cat([self.enc_self(own), h_b, h_u, g], -1))

    def forward(self, uav, bs, glob, mask_u, mask_b):
        """(velocity means (B, K, 2), delta action (B,) in [-1, 1] units before clipping, value (B,))."""
        z = self.latents(uav, bs, glob, mask_u, mask_b)
        vel = self.head_v(z)
        votes = self.head_d(z).squeeze(-1)
        delta = (votes * mask_u).sum(-1) / mask_u.sum(-1).clamp(min=1.0)
        pooled = _pool(z, mask_u)
        value = self.value(torch.cat([pooled, glob], -1)).squeeze(-1)
        return vel, delta, value


@dataclass(frozen=True)
class SetLayout:
    """The padded flat observation (for SB3) of at most ``k_max`` UAVs and ``m_max`` BSs.

    Layout: globals (4) | UAV rows k_max x (valid, 6 raw) | BS rows m_max x (valid, 2).
    The action is (2 k_max + 1,): UAV k's velocity in units of V_max at 2k, 2k+1 (padding
    UAVs' entries ignored), delta's action (a + 1) / 2 last, as in CoISAC-v0.
    """

    k_max: int = 4
    m_max: int = 4

    @property
    def size(self) -> int:
        return len(GLOBAL_FEATURES) + self.k_max * (1 + _UAV_RAW) + self.m_max * 3

    def pack(self, uav: np.ndarray, bs: np.ndarray, glob: np.ndarray) -> np.ndarray:
        """(E, size) float32 from :func:`set_features`' arrays."""
        e, k, m = uav.shape[0], uav.shape[1], bs.shape[1]
        if k > self.k_max or m > self.m_max:
            raise InputError(f"set layout: K={k}, M={m} exceed k_max={self.k_max}, m_max={self.m_max}")
        g = len(GLOBAL_FEATURES)
        out = np.zeros((e, self.size), dtype=np.float32)
        out[:, :g] = glob
        u = out[:, g : g + self.k_max * (1 + _UAV_RAW)].reshape(e, self.k_max, 1 + _UAV_RAW)
        u[:, :k, 0] = 1.0
        u[:, :k, 1:] = uav
        b = out[:, g + self.k_max * (1 + _UAV_RAW) :].reshape(e, self.m_max, 3)
        b[:, :m, 0] = 1.0
        b[:, :m, 1:] = bs
        return out

    def unpack(self, obs: torch.Tensor):
        """(uav, bs, glob, mask_u, mask_b) tensors from packed observations (B, size)."""
        g = len(GLOBAL_FEATURES)
        glob = obs[:, :g]
        u = obs[:, g : g + self.k_max * (1 + _UAV_RAW)].reshape(-1, self.k_max, 1 + _UAV_RAW)
        b = obs[:, g + self.k_max * (1 + _UAV_RAW) :].reshape(-1, self.m_max, 3)
        return u[..., 1:], b[..., 1:], glob, u[..., 0], b[..., 0]

    def observation_space(self) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, shape=(self.size,), dtype=np.float32)

    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, shape=(2 * self.k_max + 1,), dtype=np.float32)


class _Extractor(nn.Module):
    """SB3's mlp_extractor: latent_pi = packed (velocity means, delta, mask) and latent_vf = value input."""

    def __init__(self, layout: SetLayout, net: SetNet) -> None:
        super().__init__()
        self.layout, self.net = layout, net
        self.latent_dim_pi = 2 * layout.k_max + 1
        self.latent_dim_vf = 1

    def forward(self, obs):
        return self.forward_actor(obs), self.forward_critic(obs)

    def forward_actor(self, obs):
        vel, delta, _ = self.net(*self.layout.unpack(obs))
        return torch.cat([vel.flatten(1), delta.unsqueeze(-1)], -1)

    def forward_critic(self, obs):
        return self.net(*self.layout.unpack(obs))[2].unsqueeze(-1)


class SetActorCriticPolicy(ActorCriticPolicy):
    """SB3 ``ActorCriticPolicy`` over :class:`SetNet` (PPO's ``policy=``; ``policy_kwargs``:
    ``k_max``, ``m_max``, ``hidden``, ``d_min_over_l``, ``residual``, ``log_std_init``).

    The actor's means come straight from the set network (the action net and the value net
    are identities); the Gaussian's log-std is one learned scalar per action index, so the
    stochastic part of the padded policy is not permutation-equivariant, the deterministic
    actions (evaluation) are.
    """

    def __init__(self, observation_space, action_space, lr_schedule, k_max: int = 4, m_max: int = 4,
                 hidden: int = HIDDEN, d_min_over_l: float = 20.0 / 975.0, residual: bool = False,
                 **kwargs: Any) -> None:  # fmt: skip
        self.set_layout = SetLayout(k_max, m_max)
        self.set_hidden, self.d_min_over_l, self.residual = hidden, d_min_over_l, residual
        kwargs.pop("net_arch", None)
        kwargs.setdefault("ortho_init", False)
        super().__init__(observation_space, action_space, lr_schedule, net_arch=[], **kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = _Extractor(self.set_layout, SetNet(self.set_hidden, self.d_min_over_l, self.residual))

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        self.action_net = nn.Identity()
        self.value_net = nn.Identity()
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)


# --- scenarios and the training VecEnv ---------------------------------------------------------


def _spread(rng: np.random.Generator, count: int, lo: float, hi: float, gap: float) -> np.ndarray:
    """``count`` sorted values in [lo, hi] at least ``gap`` apart (rejection, then an even spread)."""
    for _ in range(200):
        v = np.sort(rng.uniform(lo, hi, size=count))
        if count < 2 or np.min(np.diff(v)) >= gap:
            return v
    return np.linspace(lo, hi, count)


@dataclass(frozen=True)
class ScenarioSampler:
    """Random missions around a base scenario: K UAVs, M BSs, BS layout, start/end points, budget.

    Starts lie on the line x = 0 and ends on x = ``length_m`` (y spread over ``y_range_m``, at
    least ``gap_m`` apart, ends in their own random order, so routes may cross); BSs uniform in
    the box between; the budget R^MI_min uniform in ``mi_range`` bits. Every draw is a valid
    :class:`Scenario` (checked by its validation); the base gives N, T, V_max, the arrays etc.
    """

    base: Scenario
    k: tuple[int, ...] = (2, 3, 4)
    m: tuple[int, ...] = (2, 3, 4)
    mi_range: tuple[float, float] = (40.0, 120.0)
    length_m: float = 500.0
    y_range_m: tuple[float, float] = (-200.0, 250.0)
    gap_m: float = 60.0
    bs_box_m: tuple[float, float, float, float] = (100.0, 400.0, -150.0, 250.0)
    crossing: bool = False
    altitudes: tuple[float, ...] = field(default=())

    def draw_seeded(self, seed: int) -> Scenario:
        """The scenario of integer ``seed``: :meth:`draw` with ``numpy.random.default_rng(seed)``
        (training draws seeds below :data:`HELDOUT_SEED0`, held-out scenarios at or above it)."""
        return self.draw(np.random.default_rng(int(seed)))

    def draw(self, rng: np.random.Generator) -> Scenario:
        k = int(rng.choice(self.k))
        m = int(rng.choice(self.m))
        y0 = _spread(rng, k, *self.y_range_m, self.gap_m)
        y1 = _spread(rng, k, *self.y_range_m, self.gap_m)
        if self.crossing:
            y1 = rng.permutation(y1)
        x0, x1, ylo, yhi = self.bs_box_m
        bs = np.stack([rng.uniform(x0, x1, size=m), rng.uniform(ylo, yhi, size=m)], -1)
        alt = [float(self.base.altitudes[0])] * k
        return self.base.with_overrides(
            start_m=[[0.0, float(y)] for y in y0],
            end_m=[[self.length_m, float(y)] for y in y1],
            bs_positions_m=bs.tolist(),
            altitude_m=alt,
            mi_min_bits=float(rng.uniform(*self.mi_range)),
        )


def check_set_env_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """``--env-opt`` of ``--arch set``: ``randomize`` is False or an object with ``k`` and ``m``
    (lists of sizes), optional ``mi`` ([low, high] bits) and ``crossing`` (bool); ``prior``
    (:data:`PRIORS`, default ``"none"``); with ``prior="ascent"``, ``prior_rule`` (an object of
    :class:`~coisac_env.ascent.AscentRule` fields, :func:`check_prior_rule`; returned in full,
    default :data:`PRIOR_RULE`), ``prior_portfolio`` (:func:`check_prior_portfolio`, returned as
    the list of variants) and ``prior_fallback`` (:func:`check_prior_fallback`, returned as a bool;
    the episodes of a loaded model use both, training flies the rule alone under the residual);
    ``mi_shield`` (as the envs take it), ``power``. Returns the normalized options.

    Raises:
        InputError: naming the option and the value.
    """
    from coisac_env.gym_env import check_env_options

    opts = dict(options)
    rnd = opts.pop("randomize", False)
    prior = check_prior(opts.pop("prior", "none"))
    rule = opts.pop("prior_rule", None)
    portfolio = opts.pop("prior_portfolio", None)
    fallback = check_prior_fallback(opts.pop("prior_fallback", None))
    for key, value in (("prior_rule", rule), ("prior_portfolio", portfolio), ("prior_fallback", fallback or None)):
        if prior == "none" and value is not None and not (key == "prior_portfolio" and _portfolio_off(value)):
            raise InputError(f"{key}: only with prior=ascent, got {value!r} with prior=none")
    check_env_options({k: v for k, v in opts.items()})
    opts["prior"] = prior
    if prior == "ascent":  # recorded in full, so that a saved model keeps the rule it was trained under
        rule = check_prior_rule(rule)
        opts["prior_rule"] = rule_options(rule)
        opts["prior_portfolio"] = check_prior_portfolio(portfolio, rule)
        opts["prior_fallback"] = fallback
    if rnd is False or rnd is None:
        return {**opts, "randomize": False}
    if rnd is True:
        rnd = {}
    if not isinstance(rnd, Mapping):
        raise InputError(f"randomize: expected false or an object {{k, m, mi, crossing}}, got {rnd!r}")
    for key in rnd:
        if key not in ("k", "m", "mi", "crossing"):
            raise InputError(f"randomize.{key}: unknown (known: k, m, mi, crossing)")
    out: dict[str, Any] = {}
    for key, hi in (("k", 8), ("m", 8)):
        v = rnd.get(key, [2, 3, 4])
        ints = isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool) for x in v)
        ok = ints and bool(v) and all(1 <= x <= hi for x in v)
        if not ok:
            raise InputError(f"randomize.{key}: expected a list of integers in [1, {hi}], got {v!r}")
        out[key] = v
    mi = rnd.get("mi", [40.0, 120.0])
    ok = isinstance(mi, list) and len(mi) == 2
    ok = ok and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in mi)
    if not ok or not (0 <= mi[0] <= mi[1] and math.isfinite(mi[1])):
        raise InputError(f"randomize.mi: expected [low, high] bits with 0 <= low <= high, got {mi!r}")
    out["mi"] = [float(mi[0]), float(mi[1])]
    cross = rnd.get("crossing", False)
    if not isinstance(cross, bool):
        raise InputError(f"randomize.crossing: expected true or false, got {cross!r}")
    out["crossing"] = cross
    return {**opts, "randomize": out}


class SetVecEnv(VecEnv):
    """SB3 VecEnv of ``n_envs`` missions with padded set observations (:class:`SetLayout`).

    Each env has its own :class:`~coisac_env.sim.Simulator` (one mission each, since K and M
    differ); with a sampler, every reset draws a new scenario. Rewards are CoISAC-v0's
    (:func:`coisac_env.gym_env.step_rewards`, rate_scale 1 / (10 K)); infos carry
    ``mi_slot_bits``, ``mi_bits``, ``sum_rate``, ``separation_m``, ``mi_shortfall_bits``.

    Args:
        n_envs: number of missions.
        scenario: the scenario when ``sampler`` is None.
        sampler: a :class:`ScenarioSampler` or None.
        layout: the padding (K and M of every scenario must fit).
        mi_shield, power: as for the envs; separation_penalty, mi_penalty: reward weights.
        prior: the prior the actions (velocities and delta) are added to (:data:`PRIORS`).
        prior_rule: the ascent prior's rule (:func:`check_prior_rule`; None: :data:`PRIOR_RULE`).
    """

    def __init__(self, n_envs: int, scenario: Scenario, sampler: ScenarioSampler | None = None,
                 layout: SetLayout | None = None, mi_shield: bool | str = True, power: str = "optimized",
                 separation_penalty: float = 1.0, mi_penalty: float = 50.0, prior: str = "none",
                 prior_rule: Mapping[str, Any] | AscentRule | None = None) -> None:  # fmt: skip
        self.prior = check_prior(prior)
        self.rule = check_prior_rule(prior_rule)
        self.layout = layout or SetLayout()
        self.render_mode = None
        super().__init__(n_envs, self.layout.observation_space(), self.layout.action_space())
        self.base, self.sampler = scenario, sampler
        self.mi_shield, self.power = mi_shield, power
        self.separation_penalty, self.mi_penalty = float(separation_penalty), float(mi_penalty)
        self._rng = np.random.default_rng(0)
        self.sims: list[Simulator] = [self._new_sim() for _ in range(n_envs)]
        self._actions: np.ndarray | None = None

    def _new_sim(self) -> Simulator:
        # a scenario seed below HELDOUT_SEED0: training never draws a held-out scenario
        sc = self.sampler.draw_seeded(int(self._rng.integers(HELDOUT_SEED0))) if self.sampler is not None else self.base
        return Simulator(sc, power=self.power, mi_shield=self.mi_shield)

    def _obs(self, i: int) -> np.ndarray:
        return self.layout.pack(*set_features(self.sims[i]))[0]

    def reset(self) -> np.ndarray:
        self.sims = [self._new_sim() for _ in range(self.num_envs)]
        return np.stack([self._obs(i) for i in range(self.num_envs)])

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=float)

    def step_wait(self):
        from coisac_env.gym_env import step_rewards

        obs, rewards, dones, infos = [], np.zeros(self.num_envs, dtype=np.float32), np.zeros(self.num_envs, bool), []
        for i, sim in enumerate(self.sims):
            base = prior_actions(sim, self.prior, self.layout.k_max, self.rule)
            vel, delta = _controls(self._actions[i] if base is None else self._actions[i] + base[0], sim.scenario)
            res = sim.step(vel[None], np.array([delta]))
            k = sim.scenario.num_uavs
            rewards[i] = step_rewards(res, sim, 1.0 / (10.0 * k), self.separation_penalty, self.mi_penalty)[0]
            info = {"sum_rate": float(res.sum_rate[0]), "mi_slot_bits": float(res.mi_bits[0]),
                    "mi_bits": float(sim.mi_bits[0]), "separation_m": float(res.separation_m[0]),
                    "mi_shortfall_bits": float(res.mi_shortfall_bits[0])}  # fmt: skip
            if res.done[0]:
                dones[i] = True
                info["terminal_observation"] = self._obs(i)
                info["TimeLimit.truncated"] = False
                self.sims[i] = self._new_sim()
            obs.append(self._obs(i))
            infos.append(info)
        return np.stack(obs), rewards, dones, infos

    def seed(self, seed: int | None = None):
        self._rng = np.random.default_rng(seed)
        return [seed] * self.num_envs

    def close(self) -> None:
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise AttributeError(f"SetVecEnv has no per-env method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._indices(indices)]

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices


def _controls(action: np.ndarray, scenario: Scenario) -> tuple[np.ndarray, float]:
    """UAV velocities (K, 2) m/s and delta from one padded action (2 k_max + 1,), as CoISAC-v0 maps them."""
    k = scenario.num_uavs
    a = np.clip(np.nan_to_num(np.asarray(action, dtype=float)), -1.0, 1.0)
    v = a[: 2 * k].reshape(k, 2)
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1.0) * scenario.v_max_mps
    return v, 0.5 * (a[-1] + 1.0)


# --- the trained policy on any scenario --------------------------------------------------------


class SetPolicy:
    """A :class:`SetNet` acting on any scenario (any K, M, N): ``run_episode`` and ``actions``.

    Args:
        net: the network (e.g. ``model.policy.mlp_extractor.net`` of a trained PPO).
        name: label in tables and plan files.
        env_kwargs: simulator options for its episodes (``mi_shield``, ``power``) and the
            run's ``prior`` (:data:`PRIORS`), ``prior_rule``, ``prior_portfolio`` and
            ``prior_fallback`` (:func:`check_set_env_options`).
    """

    def __init__(self, net: SetNet, name: str = "set", env_kwargs: Mapping[str, Any] | None = None) -> None:
        self.net = net.eval()
        self.forward = CompiledSetNet(self.net)
        self.name = name
        self.env_kwargs = dict(env_kwargs or {"mi_shield": True})
        # a run's recorded rule; runs saved before it was recorded fly PRIOR_RULE
        self.rule = check_prior_rule(self.env_kwargs.get("prior_rule"))
        # checked now, not at the first episode
        portfolio_rules(self.rule, self.env_kwargs.get("prior_portfolio"))
        _fallback_on(self.env_kwargs)

    def actions(
        self, sim: Simulator, rule: AscentRule | None = None, residual: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """Deterministic velocities (E, K, 2) m/s and delta (E,) for every environment of ``sim``
        (the compiled forward pass :class:`CompiledSetNet` of the weights given at construction;
        the prior flies ``rule``, default the run's; ``residual=False``: the prior alone, the
        network not asked)."""
        k = sim.scenario.num_uavs
        base = prior_actions(sim, self.env_kwargs.get("prior", "none"), k, self.rule if rule is None else rule)
        if residual or base is None:
            vel, delta = self.forward(*set_features(sim))
        else:
            vel, delta = np.zeros((sim.n_envs, k, 2)), np.zeros(sim.n_envs)
        if base is not None:
            vel = vel + base[:, : 2 * k].reshape(vel.shape)
            delta = delta + base[:, -1]
        v = np.clip(vel, -1.0, 1.0)
        v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1.0) * sim.scenario.v_max_mps
        return v, 0.5 * (np.clip(delta, -1.0, 1.0) + 1.0)

    def run_episode(self, scenario: Scenario, episode: int = 0, env_kwargs: Mapping[str, Any] | None = None):
        """One episode on ``scenario``; returns (plan, decision wall time in seconds).

        ``last_cpu_s`` is the same decisions' CPU time of this thread (what a loaded machine's
        scheduling does not inflate). With the option ``prior_portfolio`` (prior ``ascent``) the
        policy plays the mission under the run's rule and under each variant
        (:func:`portfolio_rules`) and returns the best episode: budget met first, then the
        highest sum rate, the earlier rule on ties, and no violation of the physics' evaluate
        (the episodes are deterministic: the simulator's nominal model is the mission's). The decision time and
        ``last_cpu_s`` then count every episode played and its scoring; ``last_flown_cpu_s`` is
        the returned episode's decisions alone (what each slot costs once the rule is chosen),
        and the plan's ``extra["portfolio"]`` records the rules' outcomes, the one flown and
        whether it is ``clean`` (false: every episode had a violation, the best-ranked is flown).

        With the option ``prior_fallback`` each rule is also played with the prior alone (the
        residual off), after all the residual's episodes (so a tie goes to the residual): the
        policy never returns an episode that ranks below its prior's on its own simulator. A
        network whose outputs are all zero (an untrained residual) plays nothing twice. Each
        outcome records its ``rule_index`` (into the run's rule and its variants) and ``residual``.

        ``env_kwargs`` may set ``prior_rule``, ``prior_portfolio`` and ``prior_fallback`` for this
        episode, not ``prior``: the network is a residual over the prior it was trained with.
        """
        call = dict(env_kwargs or {})
        kw = {**self.env_kwargs, **call}
        if kw.get("prior", "none") != self.env_kwargs.get("prior", "none"):
            raise InputError(f"prior: the policy's is {self.env_kwargs.get('prior', 'none')!r} (its network is a "
                             f"residual over it), got {kw.get('prior')!r}")  # fmt: skip
        rule = check_prior_rule(call["prior_rule"]) if call.get("prior_rule") is not None else self.rule
        rules = (rule,)
        if kw.get("prior", "none") == "ascent":
            rules = portfolio_rules(rule, kw.get("prior_portfolio"))
        elif not _portfolio_off(kw.get("prior_portfolio")):
            raise InputError(f"prior_portfolio: only with prior=ascent, got {kw['prior_portfolio']!r} with "
                             f"prior={kw.get('prior', 'none')}")  # fmt: skip
        arms = [(r, True) for r in rules]
        if _fallback_on(kw) and not self.forward.silent:  # silent: the residual's episodes are the prior's
            arms += [(r, False) for r in rules]
        if len(arms) == 1:
            plan, spent, cpu = self._play(scenario, kw, rules[0])
            self.last_cpu_s = self.last_flown_cpu_s = cpu
            return plan, spent
        from coisac_env.physics.constraints import budget_met

        t, c = time.perf_counter(), time.thread_time()
        mi_min = scenario.mi_min_bits if kw.get("mi_min_bits") is None else float(kw["mi_min_bits"])
        played = []
        for i, (rule, residual) in enumerate(arms):
            plan, _, cpu = self._play(scenario, kw, rule, residual)
            done = plan.extra["episode"]  # the simulator's totals: the physics' numbers, slot by slot
            rate, mi = float(done["sum_rate"]), float(done["radar_mi"])
            met = budget_met(mi, mi_min) and math.isfinite(rate)
            outcome = {"rule": rule_options(rule), "rule_index": i % len(rules), "residual": residual,
                       "sum_rate": rate, "budget_met": bool(met)}  # fmt: skip
            played.append([plan, cpu, outcome])

        # budget met first, then the highest rate (the earlier rule on ties); the first without a
        # violation of the physics' evaluate (the shields leave none: one evaluate, as a rule)
        def rank(i: int) -> tuple:  # a NaN rate ranks last (it also fails the budget test)
            rate = played[i][2]["sum_rate"]
            return (not played[i][2]["budget_met"], -rate if math.isfinite(rate) else math.inf, i)

        order = sorted(range(len(played)), key=rank)
        flown, clean = order[0], False
        for i in order:
            played[i][2]["violations"] = len(played[i][0].evaluate().violations)
            if played[i][2]["violations"] == 0:
                flown, clean = i, True
                break
        plan, self.last_flown_cpu_s, _ = played[flown]
        self.last_cpu_s = time.thread_time() - c
        plan.extra["portfolio"] = {"flown": flown, "clean": clean, "rules": [p[2] for p in played]}
        return plan, time.perf_counter() - t

    def _play(self, scenario: Scenario, kw: Mapping[str, Any], rule: AscentRule, residual: bool = True):
        """One episode with the prior flying ``rule`` (``residual=False``: the prior alone):
        (plan, decision wall time s, decision CPU s)."""
        sim = Simulator(scenario, power=kw.get("power", "optimized"), mi_shield=kw.get("mi_shield", True),
                        mi_min_bits=kw.get("mi_min_bits"))  # fmt: skip
        spent = cpu = 0.0
        for _ in range(scenario.num_slots):
            t, c = time.perf_counter(), time.thread_time()
            vel, delta = self.actions(sim, rule, residual)
            spent += time.perf_counter() - t
            cpu += time.thread_time() - c
            sim.step(vel, delta)
        return sim.episode_plan(0, scheme=self.name), spent, cpu


def make_set_ppo(env: VecEnv, seed: int | None = None, k_max: int = 4, m_max: int = 4,
                 hp: Mapping[str, Any] | None = None, d_min_over_l: float = 20.0 / 975.0,
                 prior: str = "none"):  # fmt: skip
    """A PPO with :class:`SetActorCriticPolicy` on ``env`` (hyperparameters of :mod:`agents.ppo`
    except ``policy_kwargs``, which are the set policy's; with a ``prior`` the network is a
    residual that starts at zero: the policy starts as the prior)."""
    from stable_baselines3 import PPO

    from agents.ppo import hyperparameters

    kw = hyperparameters(**dict(hp or {}))
    log_std = kw.pop("policy_kwargs").get("log_std_init", -0.5)
    return PPO(SetActorCriticPolicy, env, seed=seed, device="cpu", verbose=0,
               policy_kwargs={"k_max": k_max, "m_max": m_max, "log_std_init": log_std,
                              "d_min_over_l": d_min_over_l, "residual": prior != "none"},
               **kw)  # fmt: skip


def set_unit(scenario: Scenario) -> float:
    """D_min / L of ``scenario`` (L = V_max tau (N - 1)): the separation feature's unit of a run."""
    return scenario.d_min_m / (scenario.max_step_m * (scenario.num_slots - 1))


def build_set_policy(scenario: Scenario, env_kwargs: Mapping[str, Any], hp: Mapping[str, Any] | None = None):
    """A fresh :class:`SetActorCriticPolicy` of a run (base ``scenario``, its checked ``env_kwargs``
    and hyperparameters ``hp``): the network :func:`make_set_ppo` builds in ``coisac train``,
    to load saved weights into (:mod:`agents.model_file`)."""
    from agents.ppo import hyperparameters

    layout = SetLayout(*set_sizes(scenario, env_kwargs))
    log_std = hyperparameters(**dict(hp or {}))["policy_kwargs"].get("log_std_init", -0.5)
    return SetActorCriticPolicy(layout.observation_space(), layout.action_space(), lambda _: 0.0,
                                k_max=layout.k_max, m_max=layout.m_max, d_min_over_l=set_unit(scenario),
                                log_std_init=log_std)  # fmt: skip


def set_sizes(scenario: Scenario, env_kwargs: Mapping[str, Any]) -> tuple[int, int]:
    """(k_max, m_max) of the padding: the largest K and M the training draws (or the scenario's)."""
    rnd = env_kwargs.get("randomize") or {}
    if rnd:
        return max(rnd["k"]), max(rnd["m"])
    return scenario.num_uavs, scenario.num_bs


def randomize_sampler(scenario: Scenario, randomize: Any) -> ScenarioSampler | None:
    """The :class:`ScenarioSampler` of a run's ``randomize`` object (K, M, budget ranges and
    crossing, as :func:`check_set_env_options` returns them) around ``scenario``; None when the
    run does not randomize."""
    if not randomize:
        return None
    crossing = bool(randomize.get("crossing", False))
    return ScenarioSampler(scenario, k=tuple(randomize["k"]), m=tuple(randomize["m"]),
                           mi_range=tuple(randomize["mi"]), crossing=crossing)  # fmt: skip


def set_training_env(n_envs: int, scenario: Scenario, env_kwargs: Mapping[str, Any], seed: int):
    """The VecEnv of ``coisac train --arch set``: a :class:`SetVecEnv` (with a
    :class:`ScenarioSampler` when ``randomize`` is an object, see :func:`check_set_env_options`)
    in SB3's ``VecMonitor``; ``env_kwargs`` as that function returns them."""
    from stable_baselines3.common.vec_env import VecMonitor

    kw = dict(env_kwargs)
    sampler = randomize_sampler(scenario, kw.pop("randomize", False))
    for key in ("prior_portfolio", "prior_fallback"):  # the trained policy's episodes use them; training
        kw.pop(key, None)  # flies the run's rule under the residual
    unknown = set(kw) - {"mi_shield", "power", "separation_penalty", "mi_penalty", "prior", "prior_rule"}
    if unknown:
        raise InputError(f"--env-opt: {', '.join(sorted(unknown))}: not options of --arch set")
    env = SetVecEnv(n_envs, scenario, sampler, SetLayout(*set_sizes(scenario, env_kwargs)), **kw)
    env.seed(seed)
    return VecMonitor(env)


# --- a compiled forward pass (decisions without torch's per-call overhead) ----------------------


class CompiledSetNet:
    """The actor of a :class:`SetNet` without torch (float64, one compiled call per decision:
    :func:`agents._set_kernels.set_actor`): the same velocities and delta for sets without padding
    (tested equal to the torch network to 1e-6).

    Args:
        net: the trained network (its weights are copied).
    """

    def __init__(self, net: SetNet) -> None:
        def layers(seq: nn.Sequential) -> tuple[torch.Tensor, ...]:
            return (seq[0].weight, seq[0].bias, seq[2].weight, seq[2].bias)

        with torch.no_grad():
            mlps = [[p.detach().cpu().double().numpy() for p in layers(seq)]
                    for seq in (net.enc_self, net.enc_bs, net.enc_uav, net.body)]  # fmt: skip
            heads = [p.detach().cpu().double().numpy() for p in (net.head_v.weight, net.head_v.bias,
                                                                 net.head_d.weight, net.head_d.bias)]  # fmt: skip
        self.d_unit = float(net.d_unit)
        self.hidden = h = int(net.head_v.weight.shape[1])
        self.params = flat_weights(mlps, heads)
        #: every output is exactly zero (an untrained residual: both heads start at zero)
        self.silent = not any(np.any(a) for a in heads)
        want = actor_weight_count(h, len(UAV_FEATURES), len(GLOBAL_FEATURES))
        if self.params.size != want:  # set_actor reads exactly these, in this order
            raise ValueError(f"CompiledSetNet: {self.params.size} weights, expected {want} for H = {h}")

    def __call__(self, uav: np.ndarray, bs: np.ndarray, glob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(velocity means (E, K, 2), delta action (E,)) from :func:`set_features`' arrays
        uav (E, K, 6), bs (E, M, 2), glob (E, 4) (every UAV and BS valid)."""
        uav, bs, glob = (np.ascontiguousarray(a, dtype=np.float64) for a in (uav, bs, glob))
        widths = (uav.shape[-1], bs.shape[-1], glob.shape[-1])
        if widths != (_UAV_RAW, 2, len(GLOBAL_FEATURES)):  # _UAV_RAW: UAV_FEATURES and the absolute position
            raise ValueError(f"CompiledSetNet: feature widths {widths}, expected "
                             f"{(_UAV_RAW, 2, len(GLOBAL_FEATURES))} (set_features)")  # fmt: skip
        vel, delta = np.empty((*uav.shape[:2], 2)), np.empty(uav.shape[0])
        set_actor(uav, bs, glob, self.d_unit, self.params, self.hidden, vel, delta)
        return vel, delta


# --- behaviour cloning from oracle plans of many scenarios --------------------------------------


@dataclass
class SetDemonstrations:
    """Padded (observation, action) pairs of plan replays for the set policy.

    Attributes:
        obs: (P, layout.size) float32 packed observations (:class:`SetLayout`).
        actions: (P, 2 k_max + 1) float32 targets: UAV k's velocity / (V_max) at 2k, 2k+1
            (0 for padding), 2 delta - 1 last.
        returns: (P,) discounted returns from each pair's step (reward units of :class:`SetVecEnv`).
        plan_sum_rate, replayed_sum_rate: per plan, its own and its clean replay's sum rate.
    """

    obs: np.ndarray
    actions: np.ndarray
    returns: np.ndarray
    plan_sum_rate: list[float] = field(default_factory=list)
    replayed_sum_rate: list[float] = field(default_factory=list)


def read_set_plans(paths, layout: SetLayout) -> list:
    """Plan files for set-policy cloning: any scenario whose K and M fit ``layout``.

    Raises:
        InputError: no file, a file :func:`coisac_env.plan.read_plan` refuses, or a plan with
            more UAVs or BSs than the padding.
    """
    from coisac_env.plan import read_plan

    if not paths:
        raise InputError("--pretrain: expected at least one PLAN.json")
    plans = []
    for path in paths:
        plan = read_plan(path)
        k, m = plan.scenario.num_uavs, plan.scenario.num_bs
        if k > layout.k_max or m > layout.m_max:
            raise InputError(f"--pretrain: {str(path)!r} is a plan for K={k}, M={m}; the set policy is padded to "
                             f"K <= {layout.k_max}, M <= {layout.m_max} (the randomize option's largest)")  # fmt: skip
        plans.append(plan)
    return plans


def _replay_set(plan, layout: SetLayout, kw: Mapping[str, Any], gamma: float, noise: float, rng):
    from agents.bc import _discounted, tracking_action
    from coisac_env.gym_env import step_rewards

    sc = plan.scenario
    k = sc.num_uavs
    sim = Simulator(sc, power=kw.get("power", "optimized"), mi_shield=kw.get("mi_shield", True))
    rule = check_prior_rule(kw.get("prior_rule"))
    xs, acts, rewards = [], [], []
    for n in range(sc.num_slots):
        xs.append(layout.pack(*set_features(sim))[0])
        flat = tracking_action(plan, n, sim.pos[0])  # (2K + 1,)
        padded = np.zeros(2 * layout.k_max + 1, dtype=np.float32)
        padded[: 2 * k], padded[-1] = flat[:-1], flat[-1]
        executed = padded.copy()
        if noise > 0:
            executed[: 2 * k] = np.clip(executed[: 2 * k] + rng.normal(0.0, noise, 2 * k), -1.0, 1.0)
        base = prior_actions(sim, kw.get("prior", "none"), layout.k_max, rule)
        if base is not None:  # the network's target is the residual over the prior
            padded[: 2 * k] -= base[0, : 2 * k]
            padded[-1] -= base[0, -1]
        acts.append(padded)
        vel, delta = _controls(executed, sc)
        res = sim.step(vel[None], np.array([delta]))
        rewards.append(float(step_rewards(res, sim, 1.0 / (10.0 * k), float(kw.get("separation_penalty", 1.0)),
                                          float(kw.get("mi_penalty", 50.0)))[0]))  # fmt: skip
    return np.stack(xs), np.stack(acts), _discounted(rewards, gamma), float(sim.total_rate[0])


def set_demonstrations(plans, layout: SetLayout, env_kwargs: Mapping[str, Any] | None = None, gamma: float = 0.995,
                       noisy_replays: int = 0, noise: float | None = None,
                       seed: int = 0) -> SetDemonstrations:  # fmt: skip
    """Replays of ``plans`` (each on its own scenario) through the set policy's simulator.

    As :func:`agents.bc.demonstrations` for CoISAC-v0: at slot n the target is the velocity
    toward the plan's q[n+1] (:func:`agents.bc.tracking_action`) and the plan's delta; with
    ``noisy_replays`` further replays per plan whose executed velocities get N(0, ``noise``)
    per entry (DART; ``noise`` None: :data:`agents.bc.NOISE`), every visited state labelled with
    the tracking action. ``env_kwargs``:
    ``mi_shield``, ``power``, ``separation_penalty``, ``mi_penalty``, ``prior`` and ``prior_rule``
    (the targets are then the tracking velocities minus the prior's; others are ignored).
    """
    from agents.bc import NOISE, check_replay_args

    noise = NOISE if noise is None else noise
    check_replay_args(noisy_replays, noise, seed)
    kw = dict(env_kwargs or {})
    rng = np.random.default_rng(seed)
    demo = SetDemonstrations(np.empty(0), np.empty(0), np.empty(0))
    parts = []
    for plan in plans:
        x, a, r, rate = _replay_set(plan, layout, kw, gamma, 0.0, rng)
        parts.append((x, a, r))
        demo.plan_sum_rate.append(float(plan.evaluate().sum_rate))
        demo.replayed_sum_rate.append(rate)
        parts += [_replay_set(plan, layout, kw, gamma, float(noise), rng)[:3] for _ in range(noisy_replays)]
    demo.obs = np.concatenate([p[0] for p in parts]).astype(np.float32)
    demo.actions = np.concatenate([p[1] for p in parts]).astype(np.float32)
    demo.returns = np.concatenate([p[2] for p in parts]).astype(np.float64)
    return demo


def _set_losses(net: SetNet, layout: SetLayout, obs, actions, returns):
    uav, bs, glob, mask_u, mask_b = layout.unpack(obs)
    vel, delta, value = net(uav, bs, glob, mask_u, mask_b)
    target_v = actions[:, :-1].reshape(-1, layout.k_max, 2)
    err_v = (((vel - target_v) ** 2).sum(-1) * mask_u).sum() / (2.0 * mask_u.sum().clamp(min=1.0))
    err_d = torch.mean((delta - actions[:, -1]) ** 2)
    return err_v + err_d, torch.mean((value - returns) ** 2)


def pretrain_set(policy: SetActorCriticPolicy, demo: SetDemonstrations, epochs: int = 200,
                 learning_rate: float = 3e-3, batch_size: int = 128, vf_coef: float = 0.01,
                 seed: int = 0) -> dict[str, float]:  # fmt: skip
    """Fit the set network of ``policy`` to ``demo``: per mini-batch the mean squared error of the
    velocity means over valid UAVs plus that of the delta action, plus ``vf_coef`` times the
    value's mean squared error to the returns (Adam, shuffles seeded by ``seed``; the log-std is
    left alone).

    The defaults were picked on 3 oracle plans (720 pairs, 200 epochs): Adam at 1e-3 with
    batches of 256 left the action error at 0.30, at 3e-3 with batches of 128 at 0.05. The
    value shares the UAV encoders and its errors are in return units (hundreds at the start),
    so ``vf_coef`` is small: at 0.5 the value's gradient swamped the actions'.

    Returns:
        ``pairs``, ``epochs``, ``action_mse_before`` / ``_after``, ``value_mse_before`` / ``_after``.
    """
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise InputError(f"--pretrain-epochs: expected an integer >= 1, got {epochs!r}")
    net, layout = policy.mlp_extractor.net, policy.set_layout
    obs = torch.as_tensor(demo.obs, dtype=torch.float32)
    actions = torch.as_tensor(demo.actions, dtype=torch.float32)
    returns = torch.as_tensor(demo.returns, dtype=torch.float32)
    with torch.no_grad():
        a0, v0 = _set_losses(net, layout, obs, actions, returns)
    optim = torch.optim.Adam(net.parameters(), lr=learning_rate)
    gen = torch.Generator().manual_seed(int(seed))
    n = len(obs)
    net.train()
    for _ in range(epochs):
        order = torch.randperm(n, generator=gen)
        for start in range(0, n, batch_size):
            idx = order[start : start + batch_size]
            a_loss, v_loss = _set_losses(net, layout, obs[idx], actions[idx], returns[idx])
            optim.zero_grad()
            (a_loss + vf_coef * v_loss).backward()
            optim.step()
    net.eval()
    with torch.no_grad():
        a1, v1 = _set_losses(net, layout, obs, actions, returns)
    return {"pairs": n, "epochs": epochs, "action_mse_before": float(a0), "action_mse_after": float(a1),
            "value_mse_before": float(v0), "value_mse_after": float(v1)}  # fmt: skip
