"""Learning curves of training runs: ``python bench/learning_curves.py runs/ppo runs/mappo --out docs/fig.png``.

Each run folder's ``progress.csv`` (written by ``coisac train``) gives one line per panel: sum
rate as a share of the reference (AO-SCA) when the run had one, radar MI against the budget,
and violations, over env steps. Prints the last evaluation of each run.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from coisac_env.plan import read_plan
from train.curves import plot_runs, read_progress


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", metavar="[LABEL=]RUN_DIR")
    p.add_argument("--out", default="learning_curves.png", metavar="FIG.png")
    p.add_argument("--title", default="")
    p.add_argument("--reference", default="", metavar="PLAN.json",
                   help="plan (AO-SCA) whose sum rate the curves divide by")  # fmt: skip
    args = p.parse_args(argv)
    ref = read_plan(args.reference).evaluate().sum_rate if args.reference else None
    runs = {}
    for item in args.runs:
        label, sep, path = item.partition("=")
        folder = Path(path if sep else item)
        runs[label if sep else folder.name] = folder / "progress.csv"
    for label, path in runs.items():
        if not path.is_file():
            print(f"{path}: no such file", file=sys.stderr)
            return 2
        prog = read_progress(path)
        i = len(prog["timesteps"]) - 1
        ratio = prog["sum_rate"][i] / ref if ref else prog["ratio"][i]
        share = f" = {100 * ratio:.1f}% of reference" if ratio == ratio else ""
        print(
            f"{label}: {int(prog['timesteps'][i])} steps, {prog['wall_s'][i]:.0f} s, "
            f"sum rate {prog['sum_rate'][i]:.2f}{share}, MI {prog['radar_mi'][i]:.2f}/{prog['mi_min'][i]:g}, "
            f"violations {prog['violations'][i]:g}"
        )
    print(f"wrote {plot_runs(runs, args.out, title=args.title, reference_sum_rate=ref)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
