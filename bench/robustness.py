"""A plan under every random channel model: the robustness gap of planning on the paper's model.

/work/main/.venv/bin/python bench/robustness.py PLAN.json [PLAN.json ...] [--draws 500] [--seed 0] [--own]

For each plan (e.g. the oracle's, ``coisac optimize ... --out``, and a learned policy's episode
plan) one markdown row per channel setting: the nominal (paper) sum rate and MI, the mean and
95 % interval under the draws, the relative change, and the probability that the MI budget is
still met. The plan (trajectory, delta, powers) is held fixed: it is what was decided on the
nominal model, or on the average model / with an MI margin (``coisac optimize --plan-model
average``, ``--mi-margin``; the ``planned`` column says which, from the plan's
``optimizer.planning`` record) (:func:`coisac_env.physics.stochastic.evaluate_draws`).

``--own``: one row per plan, under the channel its own scenario names (the model a plan made
with ``--set channel.swerling=1 --plan-model average`` was made for), instead of every setting.
"""

from __future__ import annotations

import argparse
import time

from coisac_env.physics.stochastic import evaluate_draws
from coisac_env.plan import read_plan
from coisac_env.scenario import ChannelConfig

SETTINGS = (
    ("paper", {}),
    ("rician K=10 dB", {"model": "rician", "k_factor_db": 10.0}),
    ("rician K=0..15 dB (elevation)", {"model": "rician", "k_factor_db": 0.0, "k_factor_90_db": 15.0}),
    ("3gpp-uma-av", {"model": "3gpp-uma-av"}),
    ("CSI error 2 m", {"csi_error_m": 2.0}),
    ("CSI error 5 m", {"csi_error_m": 5.0}),
    ("Swerling I", {"swerling": 1}),
    ("Swerling II", {"swerling": 2}),
)


def own_label(channel) -> str:
    """The settings of a plan's own channel that differ from the paper's, as ``k=v`` (``paper`` if none)."""
    from dataclasses import asdict

    default = asdict(ChannelConfig())
    diff = {k: v for k, v in asdict(channel).items() if v != default[k]}
    if channel.model == "rician":
        diff.setdefault("k_factor_db", channel.k_factor_db)
    return ", ".join(f"{k}={v}" for k, v in diff.items()) or "paper"


def planned_label(plan) -> str:
    """How the plan was made: ``nominal`` or ``average (its channel)``, ``+ m %`` for an MI margin,
    ``P >= p`` for a chance target."""
    rec = plan.extra.get("optimizer", {}).get("planning") if isinstance(plan.extra.get("optimizer"), dict) else None
    if not isinstance(rec, dict):
        return "nominal"
    label = str(rec.get("plan_model", "nominal"))
    if label == "average":
        label += f" ({own_label(plan.scenario.channel)})"
    margin = float(rec.get("budget_margin", 0.0))
    if margin:
        label += f" + {100 * margin:g} %"
    if rec.get("mi_confidence") is not None:
        label += f", P >= {rec['mi_confidence']:g}"
    return label


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("plans", nargs="+", metavar="PLAN.json")
    ap.add_argument("--draws", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--own", action="store_true", help="only the channel each plan's scenario names")
    args = ap.parse_args(argv)
    print("| plan | planned | channel | sum rate (nominal) | sum rate under draws | change | MI (nominal) "
          "| MI under draws | P(MI >= budget) | s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for path in args.plans:
        plan = read_plan(path)
        ev = plan.evaluate()
        settings = [(own_label(plan.scenario.channel), None)] if args.own else SETTINGS
        for label, channel in settings:
            # each setting alone (not merged into the plan's own channel); --own: the plan's channel
            sc = plan.scenario if channel is None else plan.scenario.with_overrides(channel=ChannelConfig(**channel))
            t0 = time.perf_counter()
            r = evaluate_draws(sc, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power, args.draws,
                               args.seed).to_dict()  # fmt: skip
            dt = time.perf_counter() - t0
            change = 100 * (r["sum_rate_mean"] / ev.sum_rate - 1)
            rate = f"{r['sum_rate_mean']:.2f} +- {r['sum_rate_ci95']:.2f}"
            mi = f"{r['radar_mi_mean']:.2f} +- {r['radar_mi_ci95']:.2f}"
            cells = [plan.scheme, planned_label(plan), label, f"{ev.sum_rate:.2f}", rate, f"{change:+.2f} %",
                     f"{ev.radar_mi:.2f}", mi, f"{r['budget_met_probability']:.3f}", f"{dt:.1f}"]  # fmt: skip
            print("| " + " | ".join(cells) + " |")
    print(f"\n{args.draws} draws, seed {args.seed}; +- : 95 % confidence interval of the mean")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
