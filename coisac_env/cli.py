"""The ``coisac`` command line: thin, it parses, calls the library, prints.

Bad input (an unknown scenario, a malformed plan, a bad ``--set``, a bad option, an ``--out``
that is not a regular file) prints one line on stderr, ``coisac: error: ...``, and exits with
status 2, never a traceback (``docs/inputs.md``). Other packages add their subcommands
through a ``register(subparsers)`` function (see :data:`EXTENSIONS`), imported only when
present; their parsers are :class:`Parser` too, so their usage errors are one line as well.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Callable, Sequence
from typing import Any

from coisac_env.errors import InputError
from coisac_env.validate import safe_text

__all__ = ["main", "build_parser", "scenario_from_args", "add_scenario_args", "add_out_args", "fail", "Parser"]

#: Entry-point group of the ``coisac`` commands: each entry is ``command = "module:register"``,
#: where ``register(subparsers)`` adds that command (and possibly siblings). Other packages add
#: commands by declaring entries in this group (``[project.entry-points."coisac.commands"]``).
ENTRY_POINT_GROUP = "coisac.commands"

#: The commands of this module: they load no extension (``coisac scenario list`` starts in
#: well under a second, without cvxpy, torch or numba).
CORE_COMMANDS = ("evaluate", "scenario", "plan")
#: The toolkit's own commands and the module that adds each, in help order, so that a command
#: loads only its own module (``coisac train`` does not import the optimizer's cvxpy).
#: ``pyproject.toml`` declares the same entry points (tests/unit/test_packaging.py checks); they
#: are listed here too so that a source checkout whose installed metadata is missing or older
#: still has every command. Tests check that every entry names the module that registers it.
COMMAND_MODULES = {
    "optimize": "optimizer.cli", "schemes": "optimizer.cli", "bound": "optimizer.bound_cli",
    "train": "train.cli", "plot": "eval.cli", "compare": "eval.cli", "demo": "eval.cli",
    "sweep": "eval.sweep_cli", "paper-figures": "eval.sweep_cli", "benchmark": "eval.benchmark_cli",
}  # fmt: skip
#: The toolkit's command modules, in help order.
EXTENSIONS = tuple(dict.fromkeys(COMMAND_MODULES.values()))

EXIT_BAD_INPUT = 2


def fail(message: str, status: int = EXIT_BAD_INPUT) -> int:
    """Print ``coisac: error: message`` on stderr, as one line, and return ``status``."""
    line = " ".join(str(message).split())  # one line, whatever the message held
    print(f"coisac: error: {safe_text(line)}", file=sys.stderr)
    return status


class HelpFormatter(argparse.HelpFormatter):
    """Help texts that show each option's default, unless it is None/False/empty or already said."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            action.option_strings
            and default not in (None, False, argparse.SUPPRESS)
            and default != []
            and "default" not in text.lower()
        ):
            text += " (default: %(default)s)"
        return text


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line (``coisac: error: ...``), exit 2,
    and whose help shows the defaults (:class:`HelpFormatter`); subcommand parsers are
    ``Parser`` too."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"coisac: error: {safe_text(' '.join(message.split()))} (see {self.prog} --help)\n")


def add_out_args(parser: argparse.ArgumentParser, help: str, required: bool = False, metavar: str = "FILE") -> None:
    """``--out FILE`` (written atomically, regular files only) and ``--force`` (write through a symlink)."""
    parser.add_argument("--out", metavar=metavar, required=required, help=help)
    parser.add_argument(
        "--force", action="store_true", help="allow --out to be a symbolic link (its target is replaced)"
    )


def add_scenario_args(parser: argparse.ArgumentParser, default: str | None = "paper-1") -> None:
    """``--scenario NAME|FILE``, ``--set key=value`` (repeatable) and ``--mi-min BITS``."""
    parser.add_argument("--scenario", default=default, help="preset name (paper-1, paper-2) or scenario JSON file")
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="override a scenario field (JSON value; nested as array.nx=4); repeatable",
    )  # fmt: skip
    parser.add_argument("--mi-min", type=float, default=None, metavar="BITS", help="radar-MI budget R^MI_min")


def scenario_from_args(args: argparse.Namespace, name: str | None = None):
    """The scenario named by ``--scenario`` (or ``name``) with ``--set`` and ``--mi-min`` applied."""
    from coisac_env.scenario import load_scenario, parse_pairs

    sc = load_scenario(name if name is not None else args.scenario)
    overrides = parse_pairs(getattr(args, "set", None), "--set")
    if getattr(args, "mi_min", None) is not None:
        overrides["mi_min_bits"] = args.mi_min
    return sc.with_overrides(**overrides) if overrides else sc


# --- evaluate ---------------------------------------------------------------------------
def _format_table(plan, ev) -> str:
    sc = plan.scenario
    lines = [
        f"plan: scheme={plan.scheme}  K={sc.num_uavs}  M={sc.num_bs}  N={sc.num_slots}  beams={sc.num_beams}",
        f"sum rate    {ev.sum_rate:12.4f}  bits/s/Hz (summed over slots)",
        f"radar MI    {ev.radar_mi:12.4f}  bits (budget {sc.mi_min_bits:g})",
        f"feasible    {'yes' if ev.feasible else 'NO'}  ({len(ev.violations)} violations)",
        "",
        "per-UAV sum rate: " + "  ".join(f"uav{k}={r:.4f}" for k, r in enumerate(ev.rate_per_uav.sum(axis=0))),
        "",
        " slot   delta      R[n]  " + "".join(f"  uav{k:<5d}" for k in range(sc.num_uavs)) + "    MI[n]",
    ]
    for n in range(sc.num_slots):
        rates = "".join(f"  {r:8.4f}" for r in ev.rate_per_uav[n])
        lines.append(f" {n:4d}  {plan.delta[n]:6.4f}  {ev.rate_per_slot[n]:8.4f}{rates}  {ev.mi_per_slot[n]:7.4f}")
    if ev.violations:
        lines += ["", "violations:"]
        for v in ev.violations[:50]:
            where = ", ".join(f"{k}={getattr(v, k)}" for k in ("slot", "uav", "bs") if getattr(v, k) is not None)
            lines.append(f"  {v.constraint:15s} {where:28s} amount={v.amount:.6g}")
        if len(ev.violations) > 50:
            lines.append(f"  ... and {len(ev.violations) - 50} more (use --json for all)")
    return "\n".join(lines)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from coisac_env.plan import read_plan

    plan = read_plan(args.plan)
    ev = plan.evaluate()
    random = None
    if args.draws is not None or args.channel or plan.scenario.channel.random:
        random = _evaluate_random(plan, args)
    if args.json:
        extra = {} if random is None else {"stochastic": random.to_dict()}
        print(json.dumps({"scheme": plan.scheme, **ev.to_dict(), **extra}, allow_nan=False))
    else:
        print(_format_table(plan, ev))
        if random is not None:
            print(_format_random(random))
    return 0


def _evaluate_random(plan, args: argparse.Namespace):
    """The plan under ``--draws`` realizations of its scenario's channel with ``--channel`` applied
    (also without those flags when the plan's scenario names a random channel)."""
    from coisac_env.physics.stochastic import evaluate_draws
    from coisac_env.scenario import parse_pairs

    draws = 200 if args.draws is None else args.draws
    if isinstance(draws, bool) or not 1 <= draws <= 100_000:
        raise InputError(f"--draws: expected an integer in [1, 100000], got {draws!r}")
    if args.seed < 0:
        raise InputError(f"--seed: expected an integer >= 0, got {args.seed!r}")
    overrides = {f"channel.{k}": v for k, v in parse_pairs(args.channel, "--channel").items()}
    sc = plan.scenario.with_overrides(**overrides) if overrides else plan.scenario
    return evaluate_draws(sc, plan.trajectory, plan.delta, plan.comm_power, plan.sensing_power, draws, args.seed)


def _format_random(random) -> str:
    d = random.to_dict()
    ch = ", ".join(f"{k}={v}" for k, v in d["channel"].items())
    return "\n".join([
        "",
        f"under the random channel ({ch}), {d['draws']} draws, seed {d['seed']}:",
        f"sum rate    {d['sum_rate_mean']:12.4f}  +- {d['sum_rate_ci95']:.4f} (95 % CI of the mean; std "
        f"{d['sum_rate_std']:.4f})",
        f"radar MI    {d['radar_mi_mean']:12.4f}  +- {d['radar_mi_ci95']:.4f} (std {d['radar_mi_std']:.4f})",
        f"P(MI >= {d['mi_min_bits']:g})  {d['budget_met_probability']:.4f}",
    ])  # fmt: skip


# --- scenario ---------------------------------------------------------------------------
def cmd_scenario_show(args: argparse.Namespace) -> int:
    print(scenario_from_args(args, name=args.name).to_json())
    return 0


def cmd_scenario_list(args: argparse.Namespace) -> int:
    from coisac_env.scenario import PRESETS

    for name, sc in PRESETS.items():
        print(
            f"{name:10s} K={sc.num_uavs} M={sc.num_bs} N={sc.num_slots} start={list(sc.start_m)} end={list(sc.end_m)}"
        )
    return 0


# --- plan -------------------------------------------------------------------------------
def cmd_plan_straight(args: argparse.Namespace) -> int:
    from coisac_env.plan import check_output_path, straight_plan, write_plan

    sc = scenario_from_args(args)
    if args.out:
        check_output_path(args.out, force=args.force)
    plan = straight_plan(sc).with_metrics()
    if args.out:
        write_plan(args.out, plan, with_metrics=False, force=args.force)
        ev = plan.metrics
        print(f"wrote {safe_text(args.out)}: sum rate {_num(ev['sum_rate'])}, radar MI {_num(ev['radar_mi'])}, "
              f"delta {plan.delta[0]:.4f}, feasible {ev['feasible']}")  # fmt: skip
    else:
        print(json.dumps(plan.to_dict(), allow_nan=False))
    return 0


def _num(value: float | None) -> str:
    """A metric for a one-line summary (``None`` is a non-finite value, reported as a violation)."""
    return "non-finite" if value is None else f"{value:.4f}"


def _extensions_for(command: str | None) -> tuple[str, ...]:
    """The extension modules to load for ``command`` (None: all of them)."""
    if command in CORE_COMMANDS:
        return ()
    if command in COMMAND_MODULES and COMMAND_MODULES[command] in EXTENSIONS:
        return (COMMAND_MODULES[command],)
    return EXTENSIONS


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``coisac`` parser; with ``command``, only the extension module that adds it is loaded
    (see :data:`COMMAND_MODULES`), else every one."""
    parser = Parser(
        prog="coisac", description="Cooperative ISAC for low-altitude UAV networks: physics, optimizer, RL."
    )
    from coisac_env._version import __version__

    parser.add_argument("--version", action="version", version=f"coisac {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("evaluate", help="metrics and feasibility of a coisac-plan/1 file")
    p.add_argument("plan", metavar="PLAN.json")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--draws", type=int, default=None, metavar="N",
                   help="evaluate under N draws of the random channel too (200 with --channel)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the channel draws")
    p.add_argument("--channel", action="append", default=[], metavar="KEY=VALUE",
                   help="channel setting for the draws (JSON value): model=rician|3gpp-uma-av, k_factor_db=6, "
                        "csi_error_m=5, swerling=1 (docs/channels.md); repeatable")  # fmt: skip
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("scenario", help="list or show scenarios")
    ssub = p.add_subparsers(dest="scenario_command", metavar="ACTION", required=True)
    q = ssub.add_parser("show", help="print a scenario (preset or file) as JSON")
    q.add_argument("name", metavar="NAME|FILE")
    q.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a field")
    q.set_defaults(func=cmd_scenario_show)
    q = ssub.add_parser("list", help="list the presets")
    q.set_defaults(func=cmd_scenario_list)

    p = sub.add_parser("plan", help="write simple reference plans")
    psub = p.add_subparsers(dest="plan_command", metavar="KIND", required=True)
    q = psub.add_parser(
        "straight",
        help="straight lines, uniform powers, smallest uniform delta meeting the MI budget",
        description="MODEL.md's reference plan: straight lines at constant speed, uniform powers (P^c/K, "
        "P^s/delta on every beam) and the smallest common delta meeting the MI budget. The `straight` "
        "policy of `coisac compare` flies the same lines but takes the env's optimized powers per slot "
        "(agents.heuristics.StraightPolicy, power='optimized'), so it earns more (paper-1, R_min 60: 386 against 899).",
    )
    add_scenario_args(q)
    add_out_args(q, "write here (atomically, a regular file); default: print JSON", metavar="PLAN.json")
    q.set_defaults(func=cmd_plan_straight)

    for register in command_registrars(command):
        register(sub)
    return parser


def command_registrars(command: str | None = None) -> list[Callable[[Any], None]]:
    """The ``register(subparsers)`` functions to run for ``command`` (None: every command):
    the toolkit's own modules (:func:`_extensions_for`), then the entry points other packages
    declare in :data:`ENTRY_POINT_GROUP` (only the one named ``command`` when it is theirs).

    A plugin that fails to import is reported on stderr and skipped, so one broken add-on
    cannot take the whole CLI down; our own modules failing to import is a bug and raises.
    """
    from importlib.metadata import entry_points

    registrars = [importlib.import_module(name).register for name in _extensions_for(command)]
    if command in CORE_COMMANDS or command in COMMAND_MODULES:
        return registrars  # ours: no plugin needs loading
    ours = {f"{name}:register" for name in EXTENSIONS}
    plugins = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.value not in ours]
    if any(ep.name == command for ep in plugins):
        plugins = [ep for ep in plugins if ep.name == command]
    for ep in plugins:
        try:
            registrars.append(ep.load())
        except Exception as exc:  # a third-party plugin: report, do not crash every command
            print(f"coisac: warning: skipping command plugin {ep.name} ({ep.value}): {exc}", file=sys.stderr)
    return registrars


def main(argv: Sequence[str] | None = None) -> int:
    """Run one ``coisac`` command; returns the exit status (0 ok, 2 bad input, others per command).

    Usage errors (argparse) and :class:`InputError` print one line on stderr and return 2.
    A ``RecursionError``, ``OverflowError``, ``UnicodeError`` or ``MemoryError`` while the
    arguments are parsed is bad input too; raised later, inside a command, it is a bug and
    surfaces as a traceback (the library turns malformed input into ``InputError`` itself).
    """
    words = sys.argv[1:] if argv is None else list(argv)
    command = next((w for w in words if isinstance(w, str) and not w.startswith("-")), None)
    parser = build_parser(command)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, already printed on one line)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else fail(str(exc.code)))
    except (RecursionError, OverflowError, UnicodeError, MemoryError) as exc:
        return fail(f"cannot parse the arguments ({exc.__class__.__name__})")
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        return fail(str(exc))
    except FileNotFoundError as exc:
        return fail(f"{exc.filename}: no such file")
    except KeyboardInterrupt:
        return fail("interrupted", status=130)
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
