"""The exchange solver's control-bound rows (Bernstein coefficients), its per-piece exact
Hessian, and the canonical settings of the options that came later."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from library_db import config_hash
from offline.collocation import LGL
from offline.solvers import make_solver
from offline.solvers.exchange import bernstein_matrix
from offline.systems import toy2d

from test_exchange_contact import box_problem


@pytest.mark.parametrize("nodes,intervals", [(4, 2), (5, 1), (3, 3)])
def test_bernstein_coefficients_bound_the_polynomial_between_the_nodes(nodes, intervals):
    lgl, T = LGL(nodes, intervals), 0.05
    B = bernstein_matrix(lgl, T)
    assert B.shape == (intervals * (nodes - 2), lgl.n_points)
    tt = np.linspace(0.0, T, 4001)
    L = lgl.interpolation(T, tt)
    rng = np.random.default_rng(3)
    overshoots = 0
    for _ in range(300):
        p = rng.uniform(-1.0, 1.0, lgl.n_points)
        v, c = L @ p, B @ p
        hi, lo = max(p.max(), c.max()), min(p.min(), c.min())
        assert v.max() <= hi + 1e-12 and v.min() >= lo - 1e-12  # the convex-hull property
        overshoots += v.max() > p.max() + 1e-6  # the node values alone would not bound it
    assert overshoots > 0
    # a constant and a linear function: coefficients equal the constant / lie on the line
    t = lgl.times(T)
    assert np.allclose(B @ np.full(lgl.n_points, 0.7), 0.7)
    d = nodes - 1
    h = T / intervals
    line = B @ t
    expect = np.concatenate([i * h + h * np.arange(1, d) / d for i in range(intervals)])
    assert np.allclose(line, expect)


def test_bernstein_rows_replace_the_stage_time_rows():
    pr = toy2d.SYSTEM.problem("single")
    kw = dict(scenario_intervals=10, certify_starts=0)
    stages = make_solver("exchange", **kw).build(pr)
    bern = make_solver("exchange", control_bounds="bernstein", **kw).build(pr)
    for b in (stages, bern):
        b._timing = {"build_s": 0.0}
    n_s = stages._outer_nlp(1)["lbg"].size
    n_b = bern._outer_nlp(1)["lbg"].size
    n_fine = stages.L_fine.shape[0] * pr.nu
    lgl = pr.transcription
    assert n_s - n_b == n_fine - lgl.intervals * (lgl.nodes - 2) * pr.nu


def test_bernstein_bounds_keep_the_solved_control_within_its_bounds_between_the_nodes():
    """From a large initial state the control bound is active; with the Bernstein rows the
    solved polynomial (not only its saturated samples) stays within it everywhere, and as
    those rows are a subset of the stage-time ones' feasible set, the epigraph's cost is
    not below the stage-time solve's."""
    from library_db.trajectory import interpolate

    pr = toy2d.SYSTEM.problem(nodes=15)
    x0 = [1.5, 1.5]
    stages = make_solver("exchange").build(pr).solve(x0)
    bern = make_solver("exchange", control_bounds="bernstein").build(pr).solve(x0)
    assert stages.status == bern.status == "certified", (stages.message, bern.message)
    assert np.isclose(np.max(np.abs(bern.u)), 0.5, atol=1e-6)  # active at some node
    tt = np.linspace(0.0, pr.horizon, 6001)
    raw = interpolate(bern.t, bern.u, tt)
    assert np.max(np.abs(raw)) <= 0.5 + 1e-7
    assert bern.cost >= stages.cost - 1e-7 * abs(stages.cost)
    assert bern.gap <= 1e-3


def _lagrangian_hessian(built: dict) -> ca.Function:
    nlp = built["nlp"]
    x, p = nlp["x"], nlp["p"]
    lg = type(x).sym("lam_g", nlp["g"].numel())
    lf = type(x).sym("lam_f")
    H = ca.triu(ca.hessian(lf * nlp["f"] + ca.dot(lg, nlp["g"]), x)[0])
    return ca.Function("h", [x, p, lf, lg], [H])


@pytest.mark.parametrize("case", ["contact", "toy2d-mx", "toy2d-sx"])
def test_piece_hessian_equals_the_exact_hessian(case):
    if case == "contact":
        pr, kw = box_problem(), {}
    else:
        pr, kw = toy2d.SYSTEM.problem("single"), {"graph": case[-2:]}
    b = make_solver("exchange", hessian="pieces", scenario_intervals=10, certify_starts=0, **kw).build(pr)
    b._timing = {"build_s": 0.0}
    built = b._outer_nlp(2)  # two scenarios: two copies of every model
    ref, mine = _lagrangian_hessian(built), built["hess"]
    rng = np.random.default_rng(5)
    nx, npar, ng = (int(built["nlp"][k].numel()) for k in ("x", "p", "g"))
    for _ in range(3):
        args = (rng.normal(size=nx) * 0.1, rng.normal(size=npar) * 0.1, 1.0, rng.normal(size=ng))
        A, B = ref(*args).full(), mine(*args).full()
        assert np.abs(A).max() > 1e-3
        assert np.allclose(A, B, rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_pieces_hessian_solves_the_contact_problem_like_the_exact_one():
    pr = box_problem()
    kw = dict(max_rounds=4, gap_tol=1e-2, scenario_intervals=10, certify_starts=0,
              certify_cold_starts="nominal,theta_ub", certify_extra_starts=0)
    exact = make_solver("exchange", **kw).build(pr).solve(np.zeros(6))
    pieces = make_solver("exchange", hessian="pieces", **kw).build(pr).solve(np.zeros(6))
    assert pieces.status == exact.status == "not_certified", pieces.message
    assert pieces.cost == pytest.approx(exact.cost, rel=1e-6)
    assert abs(pieces.iterations - exact.iterations) <= 2


def test_later_options_keep_the_canonical_settings_at_their_defaults():
    spec = make_solver("exchange")
    later = {"control_bounds", "best_response", "epigraph_warm_start", "contact_gap", "cold_start"}
    assert not later & set(spec.canonical())
    assert set(spec.canonical()) == set(type(spec).model_fields) - later
    other = make_solver("exchange", control_bounds="bernstein")
    assert other.canonical()["control_bounds"] == "bernstein"
    assert config_hash(other.canonical()) != config_hash(spec.canonical())
    single = make_solver("exchange", best_response="single-shooting")
    assert single.canonical()["best_response"] == "single-shooting"
    assert config_hash(single.canonical()) != config_hash(spec.canonical())
    for name, value in (("epigraph_warm_start", True), ("contact_gap", "bound"), ("cold_start", "nominal")):
        changed = make_solver("exchange", **{name: value})
        assert changed.canonical()[name] == value
        assert config_hash(changed.canonical()) != config_hash(spec.canonical())
    # the hash of the default exchange settings before control_bounds existed
    assert config_hash(spec.canonical()) == "b9521d23ee4a48c0dd8978c46dbbba0ce392244b39639fb126e0d302908c4cfd"
