"""``coisac sweep`` and ``coisac paper-figures`` (registered by coisac_env.cli's EXTENSIONS).

::

    coisac sweep SPEC.json --out DIR
    coisac sweep --scenario paper-1 --set mi_min_bits=60 --grid p_max_w=2,10,18 --scheme proposed,static \\
        --search none --max-iter 3 --seeds 0 --out DIR [--backend local|ray] [--address ADDR] [--workers N]
    coisac paper-figures --out DIR [--quick] [--backend local|ray] [--address ADDR] [--workers N]

Bad input (a bad spec, grid, option or folder) prints one line on stderr and exits 2.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

__all__ = ["register", "parse_grid", "load_spec"]


def _value(raw: str) -> Any:
    from coisac_env.validate import loads

    try:
        return loads("--grid", raw)
    except json.JSONDecodeError:
        return raw


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``--grid key=v1,v2,...`` options as {key: [values]}.

    Each value is JSON when it parses (``4`` is a number, ``true`` a boolean), else a string.
    ``key=[...]`` (a JSON list) gives the values directly, for values that hold commas
    (``--grid 'start_m=[[[0,0],[0,150],[0,-150]],[[0,10],[0,150],[0,-150]]]'``).
    """
    from coisac_env.errors import InputError

    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key or not raw.strip():
            raise InputError(f"--grid: expected key=v1,v2,..., got {item!r}")
        if key in grid:
            raise InputError(f"--grid: key {key!r} given twice")
        whole = _value(raw) if raw.lstrip().startswith("[") else None
        if isinstance(whole, list):
            values = whole
        else:
            values = [_value(v.strip()) for v in raw.split(",")]
        if not values or any(v == "" for v in values):
            raise InputError(f"--grid {key}: empty value in {raw!r}")
        grid[key] = values
    return grid


def load_spec(path: str) -> dict[str, Any]:
    """A sweep spec file: ``{"base": {point}, "grid": {key: [values]}, "points": [{point}, ...]}``
    (``base`` and ``grid`` expand to a product; ``points`` are explicit; either or both)."""
    from coisac_env.errors import InputError
    from coisac_env.validate import loads, read_text
    from coisac_env.validate import path as _path

    file = _path("SPEC", path)
    try:
        data = loads("SPEC", read_text("SPEC", file))
    except FileNotFoundError:
        raise InputError(f"SPEC: {path!r}: no such file") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"SPEC: {path!r} is not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"SPEC: expected an object with base/grid/points, got {type(data).__name__}")
    extra = set(data) - {"base", "grid", "points"}
    if extra:
        raise InputError(f"SPEC: unknown key(s) {', '.join(sorted(extra))} (known: base, grid, points)")
    if "grid" not in data and "points" not in data:
        raise InputError("SPEC: needs a grid or a list of points")
    return data


def cmd_sweep(args: argparse.Namespace) -> int:
    from coisac_env.errors import InputError
    from coisac_env.scenario import parse_pairs
    from coisac_env.validate import safe_text
    from eval import sweep

    base: dict[str, Any] = {"scenario": args.scenario, "set": parse_pairs(args.set, "--set"), "options": {}}
    if args.mi_min is not None:
        base["set"]["mi_min_bits"] = args.mi_min
    if args.search is not None:
        base["options"]["search"] = args.search
    if args.max_iter is not None:
        base["options"]["max_iter"] = args.max_iter
    grid = parse_grid(args.grid)
    for flag, key in (("scheme", "scheme"), ("seeds", "seed")):
        raw = getattr(args, flag)
        if raw is not None:
            if key in grid:
                raise InputError(f"--{flag}: {key} is also in --grid")
            grid[key] = [_value(v.strip()) for v in raw.split(",")]
    points: list[sweep.Point] = []
    if args.spec is not None:
        spec = load_spec(args.spec)
        sbase = spec.get("base", {})
        if not isinstance(sbase, dict):
            raise InputError("SPEC base: expected an object")
        merged = {**base, **sbase, "set": {**base["set"], **sbase.get("set", {})},
                  "options": {**base["options"], **sbase.get("options", {})}}  # fmt: skip
        sgrid = spec.get("grid", {})
        if not isinstance(sgrid, dict):
            raise InputError("SPEC grid: expected an object of key -> list of values")
        if "grid" in spec or grid:
            points += sweep.expand_grid({**sgrid, **grid}, base=merged)
        raw_points = spec.get("points", [])
        if not isinstance(raw_points, list):
            raise InputError("SPEC points: expected a list of point objects")
        for i, p in enumerate(raw_points):
            try:
                points.append(sweep.Point.from_dict({**merged, **p} if isinstance(p, dict) else p))
            except InputError as exc:
                raise InputError(f"SPEC points[{i}]: {exc}") from None
        grid = {**sgrid, **grid}
    else:
        if not grid:
            raise InputError("sweep: give a SPEC file or at least one --grid / --scheme / --seeds")
        points = sweep.expand_grid(grid, base=base)
    res = sweep.run_sweep(points, args.out, backend=args.backend, workers=args.workers, address=args.address,
                          progress=not args.no_progress, retry_errors=args.retry_errors)  # fmt: skip
    cols, rows = sweep.table_rows(points, res.records, grid_keys=list(grid))
    csv_path, json_path = sweep.write_tables(args.out, cols, rows)
    feasible = sum(bool(r["feasible"]) for r in res.records)
    errors = sum(str(r["status"]).startswith("error") for r in res.records)
    wrote = f"{safe_text(str(csv_path))} and {safe_text(str(json_path))}"
    print(f"{len(points)} points ({res.solved} solved, {res.cached} from the cache) in {res.seconds:.1f} s: "
          f"{feasible} feasible, {errors} failed; wrote {wrote}")  # fmt: skip
    return 0


def cmd_paper_figures(args: argparse.Namespace) -> int:
    from eval.paper_figures import main

    return main(args)


def _add_backend_args(p: argparse.ArgumentParser) -> None:
    from eval.sweep import BACKENDS

    p.add_argument("--out", required=True, metavar="DIR", help="output folder (its points/ is the cache)")
    p.add_argument("--backend", choices=BACKENDS, default="local", help="local process pool (default) or ray")
    p.add_argument("--address", default=None, metavar="ADDR", help="Ray cluster address (--backend ray)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes (local) or CPUs of a local Ray instance; default: usable cores")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--retry-errors", action="store_true", help="solve again points whose cached run failed")


def register(subparsers) -> None:
    p = subparsers.add_parser("sweep", help="optimizer runs over a grid (cached, resumable, local or Ray)",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("spec", nargs="?", default=None, metavar="SPEC", help="sweep spec JSON (base, grid, points)")
    p.add_argument("--scenario", default="paper-1", help="preset name or scenario JSON file (the base point)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override (base)")
    p.add_argument("--mi-min", type=float, default=None, metavar="BITS", help="R^MI_min of the base point")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2",
                   help="a grid axis: a scenario field (p_max_w sets both budgets), an optimizer option or "
                        "scenario/scheme/seed; repeatable")  # fmt: skip
    p.add_argument("--scheme", default=None, metavar="A,B", help="schemes (a grid axis)")
    p.add_argument("--seeds", default=None, metavar="S1,S2", help="seeds (a grid axis)")
    p.add_argument("--search", default=None, help="optimizer search level of the base point (none|fast|full)")
    p.add_argument("--max-iter", type=int, default=None, metavar="N", help="AO iterations per start")
    _add_backend_args(p)
    p.set_defaults(func=cmd_sweep)

    q = subparsers.add_parser("paper-figures", help="every figure of the paper's Section IV, points.csv, fidelity.md",
                              description="Regenerate Section IV: sweeps, figures, fidelity report.")  # fmt: skip
    q.add_argument("--quick", action="store_true", help="a reduced grid and search level (<= 15 min on 2 cores)")
    q.add_argument("--fidelity", default=None, metavar="FILE",
                   help="also write the fidelity report here (docs/fidelity.md); always DIR/fidelity.md")  # fmt: skip
    _add_backend_args(q)
    q.set_defaults(func=cmd_paper_figures)
