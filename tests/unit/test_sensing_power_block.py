"""The rescaled sensing-power block against a plain cvxpy formulation of the same SCA step.

The reference is written from the physics' coefficients with a loop per beam, in the block's
natural units (x = eta / P^s, logs of 1 + SINR terms, constraints delta sum_b x <= Q L): the
formulation the block used before it was rescaled. One SCA step of the block (``max_sca=1``)
must reach the same optimum: the same surrogate value and the same powers.
"""

import math

import cvxpy as cp
import numpy as np
import pytest

from coisac_env.physics import sensing_coefficients
from coisac_env.physics.sensing import sensing_sinr, slot_mi
from coisac_env.plan import straight_line_trajectory
from coisac_env.scenario import get_scenario
from coisac_env.trajectories import greedy_trajectory
from optimizer._solve import solve_problem
from optimizer.blocks.sensing_power import mi_surrogate, solve_sensing_power


def _small(kind: str):
    sc = get_scenario("paper-1", num_slots=3, codebook={"q": 3, "l": 4}, mi_min_bits=5.0)
    traj = straight_line_trajectory(sc) if kind == "straight" else greedy_trajectory(sc)
    return sc, traj


def _reference(sc, traj, delta, x0, objective, target_bits):
    """One SCA step from x0 (N, M, B) as a plain cvxpy problem; returns x* (N, M, B) and F(x*) in bits."""
    coef = sensing_coefficients(traj, sc)
    p, noise = sc.p_sense_max_w, coef.noise_w
    n_slots, m_bs, n_beams = coef.signal.shape
    x = cp.Variable((n_slots * m_bs * n_beams,), nonneg=True)

    def at(n, m, b):
        return (n * m_bs + m) * n_beams + b

    terms, cons = [], []
    for n in range(n_slots):
        for m in range(m_bs):
            cons.append(delta[n] * cp.sum(x[at(n, m, 0) : at(n, m, 0) + n_beams]) <= n_beams)
            for b in range(n_beams):
                others = [j for j in range(m_bs) if j != m]
                c = [coef.cross[n, m, j, b] * p / noise for j in others]
                interf = sum(cj * x[at(n, j, b)] for cj, j in zip(c, others, strict=True))
                i0 = sum(cj * x0[n, j, b] for cj, j in zip(c, others, strict=True))
                a = coef.signal[n, m, b] * p / noise
                tangent = math.log1p(i0) + (interf - i0) / (1.0 + i0)
                terms.append(delta[n] / n_beams * (cp.log(1.0 + a * x[at(n, m, b)] + interf) - tangent))
    surrogate = cp.sum(cp.hstack(terms))
    if objective == "max_mi":
        prob = cp.Problem(cp.Maximize(surrogate), cons)
    else:
        prob = cp.Problem(cp.Minimize(cp.sum(x)), [*cons, surrogate >= math.log(2.0) * target_bits])
    prob.solve(solver="CLARABEL")
    assert prob.status == "optimal"
    return x.value.reshape(n_slots, m_bs, n_beams), float(surrogate.value) / math.log(2.0)


@pytest.mark.parametrize("kind", ["straight", "greedy"])
@pytest.mark.parametrize("objective", ["max_mi", "min_power"])
def test_one_rescaled_step_reaches_the_plain_formulations_optimum(kind, objective):
    sc, traj = _small(kind)
    coef = sensing_coefficients(traj, sc)
    # the surrogate drops the j = m cross term: the physics has none either
    assert np.all(coef.cross[:, np.arange(sc.num_bs), np.arange(sc.num_bs)] == 0.0)
    delta = np.array([0.3, 0.6, 0.45])
    eta0 = np.full((sc.num_slots, sc.num_bs, sc.num_beams), sc.p_sense_max_w)
    mi0 = float(slot_mi(sensing_sinr(coef, eta0), delta).sum())
    target = 0.8 * mi0
    x_ref, f_ref = _reference(sc, traj, delta, eta0 / sc.p_sense_max_w, objective, target)
    eta, res = solve_sensing_power(
        sc, traj, delta, eta0, target, objective=objective, max_sca=1, prune_tol=0.0, max_beams=None
    )
    assert res.ok and res.solves and res.solves[0]["solver"] == "CLARABEL"
    assert res.solves[0]["status"] == "optimal" and res.solves[0]["iterations"] <= 40
    x = eta / sc.p_sense_max_w
    cap = sc.num_beams / delta[:, None, None]
    # the surrogate at the block's point, by the numpy formula of the module
    f_block = mi_surrogate(coef, eta, eta0, delta, sc.p_sense_max_w)
    if objective == "max_mi":
        assert f_block == pytest.approx(f_ref, rel=1e-6)
        assert res.value == pytest.approx(f_ref, rel=1e-6)
    else:
        assert x.sum() == pytest.approx(x_ref.sum(), rel=1e-5)
        assert f_block >= target * (1 - 1e-6)
    np.testing.assert_allclose(x / cap, x_ref / cap, atol=2e-3)
    # the true MI is at least the surrogate (a global lower bound), so the step is a real MI point
    assert float(slot_mi(sensing_sinr(coef, eta), delta).sum()) >= f_block * (1 - 1e-9)


def test_the_paper_instance_converges_in_few_iterations():
    """paper-1, R_min = 60, the bs-visit start at delta = 0.5 (the AO's first sensing call looks like this)."""
    sc = get_scenario("paper-1", mi_min_bits=60.0)
    traj = greedy_trajectory(sc)
    delta = np.full(sc.num_slots, 0.5)
    eta0 = np.full((sc.num_slots, sc.num_bs, sc.num_beams), sc.p_sense_max_w)
    coef = sensing_coefficients(traj, sc)
    mi0 = float(slot_mi(sensing_sinr(coef, eta0), delta).sum())
    eta, res = solve_sensing_power(sc, traj, delta, eta0, 60.12, objective="max_mi", max_sca=2)
    assert res.ok and len(res.solves) == 2
    assert all(s["solver"] == "CLARABEL" and s["status"] == "optimal" and s["iterations"] <= 40 for s in res.solves)
    assert float(slot_mi(sensing_sinr(coef, eta), delta).sum()) > mi0


class _Scripted:
    """A stand-in for a cvxpy problem whose solves end with scripted statuses per solver."""

    def __init__(self, statuses):
        self.statuses, self.calls, self.status, self.solver_stats = statuses, [], None, None

    def solve(self, solver, **_):
        self.calls.append(solver)
        self.status = self.statuses[solver]

    def variables(self):
        return []


@pytest.mark.parametrize("retry", [True, False])
def test_solve_problem_retries_scs_only_when_clarabel_really_fails(retry):
    inaccurate = _Scripted({"CLARABEL": "optimal_inaccurate", "SCS": "optimal"})
    log = []
    status, solver, _ = solve_problem(inaccurate, log=log, retry_inaccurate=retry)
    if retry:  # the default of the other blocks: an inaccurate end is retried with SCS
        assert (status, solver, inaccurate.calls) == ("optimal", "SCS", ["CLARABEL", "SCS"])
    else:  # the sensing block: the inaccurate point is the candidate (checked by the physics)
        assert (status, solver, inaccurate.calls) == ("optimal_inaccurate", "CLARABEL", ["CLARABEL"])
    assert [e["status"] for e in log] == (["optimal_inaccurate", "optimal"] if retry else ["optimal_inaccurate"])
    # a real failure (Clarabel stopped by its iteration cap: cvxpy's user_limit) is retried either way
    x = cp.Variable(3, nonneg=True)
    prob = cp.Problem(cp.Maximize(cp.sum(cp.log(1 + cp.multiply(np.array([1.0, 10.0, 100.0]), x)))), [cp.sum(x) <= 1])
    log = []
    status, solver, _ = solve_problem(prob, log=log, retry_inaccurate=retry, max_iter=2)
    assert (status, solver) == ("optimal", "SCS")
    assert log[0] == {"solver": "CLARABEL", "status": "user_limit", "iterations": 2} and log[1]["solver"] == "SCS"
    # the exact optimum (water-filling on 3 channels: x = (mu - 1/a)^+ with sum 1): all on the two best
    a = np.array([1.0, 10.0, 100.0])
    mu = (1.0 + 1 / 10 + 1 / 100) / 2
    np.testing.assert_allclose(x.value, np.maximum(mu - 1 / a, 0.0), atol=1e-3)


class _RaisingClarabel(_Scripted):
    """Clarabel raises (a failed factorization) unless run without equilibration when ``heals``."""

    def __init__(self, heals):
        super().__init__({"CLARABEL": "optimal", "SCS": "optimal_inaccurate"})
        self.heals, self.options = heals, []

    def solve(self, solver, **opts):
        self.calls.append(solver)
        self.options.append(opts)
        if solver == "CLARABEL" and not (self.heals and opts.get("equilibrate_enable") is False):
            raise cp.error.SolverError("Solver 'CLARABEL' failed.")
        self.status = self.statuses[solver]


@pytest.mark.parametrize("heals", [True, False])
def test_a_raising_clarabel_is_run_again_without_equilibration_before_scs(heals):
    from optimizer._solve import CLARABEL_OPTIONS

    prob = _RaisingClarabel(heals)
    log = []
    status, solver, _ = solve_problem(prob, log=log, retry_inaccurate=False)
    assert prob.options[0] == {"ignore_dpp": False, **CLARABEL_OPTIONS}  # the first run: our tolerances
    assert prob.options[1] == {"ignore_dpp": False, **CLARABEL_OPTIONS, "equilibrate_enable": False}
    if heals:
        assert (status, solver, prob.calls) == ("optimal", "CLARABEL", ["CLARABEL", "CLARABEL"])
        assert [e["status"] for e in log] == ["solver_error (SolverError)", "optimal"]
    else:  # both Clarabel runs raise: SCS once, its inaccurate end kept (usable)
        assert (status, solver, prob.calls) == ("optimal_inaccurate", "SCS", ["CLARABEL", "CLARABEL", "SCS"])
        assert [e["solver"] for e in log] == ["CLARABEL", "CLARABEL", "SCS"]
