"""Solving one convex block: Clarabel first, SCS once on failure, failures returned as data.

Every block returns a :class:`BlockResult` (status, value, time, iterations); a solver that
raises or ends without an accurate optimum is retried once with SCS (a block may keep an
``optimal_inaccurate`` end instead: ``retry_inaccurate=False``), and when that fails too the
caller keeps its last valid iterate (the result says ``ok=False``). When Clarabel *raises*
(its factorization fails), it is first run once more without equilibration
(:data:`CLARABEL_RETRY_OPTIONS`) before SCS: on paper-1 R60 both such failures of the fast
oracle's solve ended ``optimal`` in 26-34 iterations that way, where SCS stopped
``optimal_inaccurate`` at its 500-iteration cap.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import cvxpy as cp

__all__ = ["BlockResult", "solve_problem", "usable", "SOLVERS"]

#: The solver order: the first is the main one, the others are single retries.
SOLVERS = ("CLARABEL", "SCS")

_GOOD = (cp.OPTIMAL,)

#: Clarabel's tolerances: a little looser than its defaults (1e-8), which on these problems
#: (logs of arguments up to ~1e5) often end in InsufficientProgress; every candidate is
#: checked against the true physics anyway.
CLARABEL_OPTIONS = {"tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6, "tol_feas": 1e-7}
#: SCS as the single retry: a bounded budget (it is slow on the larger exponential-cone blocks).
SCS_OPTIONS = {"max_iters": 500, "eps_abs": 1e-6, "eps_rel": 1e-6}
#: Clarabel's second attempt after it raised: the same tolerances without its Ruiz
#: equilibration, whose scaling of these badly conditioned blocks is what the failed
#: factorizations had in common (measured on paper-1 R60, module docstring).
CLARABEL_RETRY_OPTIONS = {"equilibrate_enable": False}
_USABLE = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)


@dataclass(frozen=True)
class BlockResult:
    """The outcome of one block update.

    Attributes:
        status: the last solver status (``optimal``, ``optimal_inaccurate``, ``infeasible``,
            ``solver_error``, ...), or ``closed_form`` / ``skipped``.
        value: the block's own objective value at its output (surrogate units), NaN if none.
        time_s: wall time of the block, seconds.
        iterations: SCA iterations (or solver iterations for a single solve).
        solver: the solver that produced the output ("" if none).
        ok: True when the block produced a usable candidate.
        solves: one ``{"solver", "status", "iterations"}`` dict per solver run of the block
            (interior-point iterations as the solver reports them; None when it does not),
            in order; empty for blocks that do not record them.
    """

    status: str
    value: float
    time_s: float
    iterations: int
    solver: str = ""
    ok: bool = True
    solves: tuple[dict, ...] = ()


def solve_problem(
    problem: cp.Problem,
    solvers: tuple[str, ...] = SOLVERS,
    log: list[dict] | None = None,
    retry_inaccurate: bool = True,
    ignore_dpp: bool = False,
    **kwargs,
) -> tuple[str, str, float]:
    """Solve with the first solver; on an exception or an inaccurate/failed status retry once with the next.

    ``log``: when given, one ``{"solver", "status", "iterations"}`` dict is appended per solver run.
    ``retry_inaccurate=False``: an ``optimal_inaccurate`` end of the first solver is kept
    without a retry (the caller checks every candidate with the physics); the retry then
    only follows an exception or an unusable status.
    ``ignore_dpp=True``: cvxpy skips its DPP analysis (for a problem without Parameters, built
    once and solved once: the same solver data, compiled faster; a DPP problem re-solved with
    new Parameter values must keep the default).

    Returns:
        (status, solver name, wall time in seconds). ``status`` is ``solver_error`` when every
        solver raised; a usable solution (``optimal`` or ``optimal_inaccurate``) leaves the
        variables' values set.
    """
    t0 = time.perf_counter()
    status, used = "solver_error", ""
    saved: dict | None = None  # a first, merely inaccurate solution, kept if the retry is worse
    for idx, name in enumerate(solvers[:2]):
        opts = {**CLARABEL_OPTIONS, **kwargs} if name == "CLARABEL" else dict(SCS_OPTIONS)
        attempts = [opts, {**opts, **CLARABEL_RETRY_OPTIONS}] if name == "CLARABEL" else [opts]
        for attempt in attempts:
            try:
                with warnings.catch_warnings():  # inaccuracy is recorded in the status instead
                    warnings.simplefilter("ignore", UserWarning)
                    problem.solve(solver=name, ignore_dpp=ignore_dpp, **attempt)
                status, used = str(problem.status), name
                break
            except (cp.error.SolverError, ArithmeticError, ValueError) as exc:
                status, used = f"solver_error ({type(exc).__name__})", name
                if log is not None:
                    log.append({"solver": name, "status": status, "iterations": None})
        if status.startswith("solver_error"):
            continue
        if log is not None:
            stats = problem.solver_stats
            iters = None if stats is None or stats.num_iters is None else int(stats.num_iters)
            log.append({"solver": name, "status": status, "iterations": iters})
        if status in _GOOD:
            return status, used, time.perf_counter() - t0
        if status in (cp.INFEASIBLE, cp.UNBOUNDED) and idx == 0:
            break  # a certificate, not a numerical failure: no retry
        if status in _USABLE and not retry_inaccurate:
            return status, used, time.perf_counter() - t0
        if status in _USABLE and saved is None:
            saved = {"status": status, "solver": name, "values": [v.value for v in problem.variables()]}
    if saved is not None and not usable(status):
        for var, val in zip(problem.variables(), saved["values"], strict=True):
            var.value = val
        status, used = saved["status"], saved["solver"]
    return status, used, time.perf_counter() - t0


def usable(status: str) -> bool:
    """True for statuses whose variable values may be used as a candidate."""
    return status in _USABLE
