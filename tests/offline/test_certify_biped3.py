"""The guard on biped3: the fast certificate setting (only the θ-at-upper-bound cold start,
compiled pieces) against an independent check (every cold start, three random ones,
twice the RK4 steps per piece) may not be exceeded by more than 1 %."""

import numpy as np
import pytest

from offline.certify import BestResponse
from offline.finegrid import jit_available
from offline.solvers import make_solver
from offline.systems import get_system

X0S = [np.array([0.05, -0.05, 0.05, 0.3, -0.3, 0.2]), np.array([-0.1, 0.1, 0.0, 0.5, 0.5, -0.5])]


@pytest.mark.slow
@pytest.mark.skipif(not jit_available(), reason="needs a C compiler for jit")
def test_certificate_guard_theta_ub_start_within_one_percent_of_independent_check():
    problem = get_system("biped3").problem()
    solver = make_solver("nominal", certify=False).build(problem)
    fast = BestResponse(problem, cold_starts="theta_ub", jit=True)
    check = BestResponse(problem, random_starts=3, substeps=4, jit=True, seed=3)
    for x0 in X0S:
        sol = solver.solve(x0)
        assert sol.status != "failed"
        got = fast.solve(sol.x0, sol.t, sol.u)
        ref = check.solve(sol.x0, sol.t, sol.u)
        assert got.start_kinds == ["theta_ub"]
        assert ref.start_kinds == ["nominal", "theta_ub", "theta_lb", "random", "random", "random"]
        assert ref.cost <= got.cost + 0.01 * abs(got.cost), (x0, got.cost, ref.cost, ref.per_start)
