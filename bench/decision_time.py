# ruff: noqa: E402  (the import-path fix below must run before the imports)
"""Decision time per slot of the transferable set policy and of the ascent rule under it, by K.

    python bench/decision_time.py [--model runs/set/model.zip] [--scenarios 4] [--json]

For K = 2, 3, 4 it draws ``--scenarios`` missions (:class:`agents.set_policy.ScenarioSampler`
around paper-1, seeds 100, 101, ..., M in {2, 3, 4}) and prints, as CPU milliseconds of this
thread per slot (mean and max over the scenarios):

* ``rule``: :func:`coisac_env.ascent.ascent_trajectory` of the prior's rule
  (:data:`agents.set_policy.PRIOR_RULE`), one decision per slot;
* ``set+prior``: one episode of the set policy with ``prior=ascent`` (latest-safe MI shield),
  the network's forward pass, the prior and the action assembly (``SetPolicy.last_cpu_s``);
* ``portfolio``: the same policy with ``prior_portfolio=true``, every rule's episode and its
  scoring, per slot of the mission (what it spends at the mission's start; a tree without the
  option reports none);
  ``--model``: a trained model (read by the safe loader), else an untrained residual network
  (the same arithmetic per decision).

One untimed episode first loads the compiled kernels and warms torch up. ``cartpole`` is the
CPU time of one ``CartPole-v1`` step (gymnasium, fixed actions; measured before and after):
this machine's speed moves by up to 1.6x between runs, and the ratio to it moves less. Run it
beside a second tree (``PYTHONPATH=../old python bench/decision_time.py``), alternating, to compare two
commits on this noisy machine; the figures move by tens of percent between runs of the same
code, so quote ratios measured in one session.
"""

from __future__ import annotations

import sys
from pathlib import Path

# this folder has files named like the packages (bench/optimizer.py): keep it off the import path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import json
import time
import warnings


def cartpole_step_ms(steps: int = 4000) -> float:
    """CPU ms of one CartPole-v1 step (a fixed peer workload: the machine's speed right now)."""
    import gymnasium as gym

    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    t = time.thread_time()
    for i in range(steps):
        if env.step(i % 2)[2]:
            env.reset()
    return 1e3 * (time.thread_time() - t) / steps


def measure(model: str | None, count: int) -> dict[int, dict[str, list[float]]]:
    """CPU ms per slot of each scenario, by K and by part (see the module docstring)."""
    import torch

    import agents.set_policy
    from agents.ascent import AscentRule, ascent_trajectory  # (re-exported: also an older tree's)
    from agents.set_policy import ScenarioSampler, SetNet, SetPolicy
    from coisac_env.scenario import get_scenario

    rule = getattr(agents.set_policy, "PRIOR_RULE", AscentRule())  # (an older tree: the default)
    portfolio = hasattr(agents.set_policy, "PORTFOLIO")  # (an older tree: none)
    fallback = hasattr(agents.set_policy, "check_prior_fallback")  # (off: a run may have recorded it)

    torch.set_num_threads(1)
    if model is None:
        policy = SetPolicy(SetNet(residual=True).eval(), env_kwargs={"mi_shield": True, "prior": "ascent"})
    else:
        from agents.registry import load_learned

        policy = load_learned("set", model)
    base = get_scenario("paper-1")
    out: dict[int, dict[str, list[float]]] = {}
    for k in (2, 3, 4):
        sampler = ScenarioSampler(base, k=(k,), m=(2, 3, 4))
        scenarios = [sampler.draw_seeded(100 + s) for s in range(count)]
        if not out:
            policy.run_episode(scenarios[0])  # untimed: kernels loaded, torch warmed up
        rows = out.setdefault(k, {"rule": [], "set+prior": [], "portfolio": []})
        for sc in scenarios:
            t = time.thread_time()
            ascent_trajectory(sc, rule)
            rows["rule"].append(1e3 * (time.thread_time() - t) / (sc.num_slots - 1))
            off = {"prior_fallback": False} if fallback else {}
            policy.run_episode(sc, 0, {"prior_portfolio": False, **off} if portfolio else None)  # its rule alone
            rows["set+prior"].append(1e3 * policy.last_cpu_s / sc.num_slots)
            if portfolio and policy.env_kwargs.get("prior") == "ascent":
                policy.run_episode(sc, 0, {"prior_portfolio": True, **off})
                rows["portfolio"].append(1e3 * policy.last_cpu_s / sc.num_slots)
        if not rows["portfolio"]:
            del rows["portfolio"]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=None, metavar="MODEL.zip")
    p.add_argument("--scenarios", type=int, default=4)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)
    if args.scenarios < 1:
        print(f"error: --scenarios: expected at least 1, got {args.scenarios}", file=sys.stderr)
        return 2
    warnings.simplefilter("ignore")
    from coisac_env.errors import InputError

    try:
        before = cartpole_step_ms()
        got = measure(args.model, args.scenarios)
        cartpole = [before, cartpole_step_ms()]
    except InputError as exc:  # an unreadable model: say so, no traceback
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"cartpole_step_ms": cartpole, **got}))
        return 0
    unit = sum(cartpole) / 2
    print(f"cartpole: {cartpole[0] * 1e3:.1f} / {cartpole[1] * 1e3:.1f} us CPU per step (before / after)")
    for k, parts in got.items():
        cells = [f"{name} {sum(v) / len(v):.3f} (max {max(v):.3f}; {sum(v) / len(v) / unit:.0f} cartpole steps)"
                 for name, v in parts.items()]  # fmt: skip
        print(f"K={k}: " + " | ".join(cells) + " ms CPU per slot")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
