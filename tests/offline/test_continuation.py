"""Continuation in the initial state (offline.solvers.continuation) on a solver whose
warm start works only from close by: the walk must take the steps it needs, no more."""

import numpy as np
import pytest

from offline.solution import Solution
from offline.solvers.continuation import solve_by_continuation


def _sol(x0, ok=True):
    t = np.linspace(0, 1, 3)
    return Solution(solver="reach", x0=np.asarray(x0, float), t=t, x=[np.zeros((3, 2))], u=np.zeros((3, 1)),
                    w=np.zeros((3, 1)), theta=np.zeros((3, 1)), cost=1.0, status="optimal" if ok else "failed",
                    iterations=1)


class Reach:
    """Converges when the warm start's x0 is within ``reach`` of the target; cold never."""

    def __init__(self, reach):
        self.reach, self.calls = reach, []

    def solve(self, x0, warm_start=None, sensitivity=False):
        self.calls.append(np.array(x0))
        ok = warm_start is not None and np.linalg.norm(np.asarray(x0) - warm_start.x0) <= self.reach + 1e-12
        return _sol(x0, ok)


def test_direct_warm_start_when_close():
    s = Reach(1.0)
    sol = solve_by_continuation(s, [0.5, 0.0], _sol([0.0, 0.0]))
    assert sol.success and sol.extras["continuation"]["steps"] == 1 and len(s.calls) == 1


def test_walks_in_two_then_four_steps():
    s = Reach(0.6)  # 1.0 away: 2 steps of 0.5 reach it
    sol = solve_by_continuation(s, [1.0, 0.0], _sol([0.0, 0.0]))
    assert sol.success and sol.extras["continuation"]["steps"] == 2
    np.testing.assert_allclose(s.calls[1], [0.5, 0.0])
    s = Reach(0.3)  # 2 steps fail at the first, 4 steps of 0.25 reach it
    sol = solve_by_continuation(s, [1.0, 0.0], _sol([0.0, 0.0]))
    assert sol.success and sol.extras["continuation"]["steps"] == 4
    assert [t["steps"] for t in sol.extras["continuation"]["tries"]] == [1, 2, 4]


def test_reports_failure_with_the_tries():
    s = Reach(0.1)
    sol = solve_by_continuation(s, [1.0, 0.0], _sol([0.0, 0.0]))
    assert not sol.success and "continuation from" in sol.message
    assert [t["steps"] for t in sol.extras["continuation"]["tries"]] == [1, 2, 4]
    cold = solve_by_continuation(Reach(1.0), [1.0, 0.0], None)  # no neighbour: the solver's own cold start only
    assert not cold.success and cold.extras["continuation"]["tries"] == [{"steps": 1, "status": "failed"}]


def test_mcp_relaxed_solve_restores_its_bounds_and_starts_the_strict_one():
    from offline.solvers import make_solver
    from offline.systems import get_system

    pr = get_system("toy2d").problem("single", nodes=8, w_lb=[-0.2], w_ub=[0.2])  # bounded w: complementarity rows
    s = make_solver("mcp", certify=False, gain_check=False).build(pr)
    strict = s.ubg.copy()
    x0 = [0.5, -0.5]
    rel = s.solve_relaxed(x0, 1e-2)
    np.testing.assert_array_equal(s.ubg, strict)
    assert rel.success and np.any(strict == s.spec.eps)
    cold, warm = s.solve(x0), s.solve(x0, warm_start=rel)
    assert cold.success and warm.success
    assert warm.cost == pytest.approx(cold.cost, rel=1e-4)
