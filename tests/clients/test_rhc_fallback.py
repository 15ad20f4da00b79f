"""OnlineRHC's fallback: with ``fallback="nominal"`` an uncertified robust replan is not
played; the nominal plan from the same state is."""

import numpy as np
import pytest

from clients.sim.controllers import OnlineRHC
from offline.solution import Solution
from offline.systems import get_system


class _FakeSpec:
    """A solver spec whose built solver returns a fixed plan with a given status."""

    def __init__(self, status: str, level: float):
        self.status, self.level = status, level

    def build(self, problem):
        spec = self

        class Built:
            def solve(self, x0, warm_start=None):
                n = 5
                t = np.linspace(0.0, problem.horizon, n)
                return Solution(solver="fake", x0=np.asarray(x0, float), t=t, x=[np.zeros((n, problem.nominal.nx))],
                                u=np.full((n, problem.nu), spec.level), w=np.zeros((n, problem.nw)),
                                theta=np.zeros((n, problem.ntheta)), cost=1.0, status=spec.status)

        return Built()


@pytest.fixture(scope="module")
def problem():
    return get_system("toy2d").problem(nodes=8)


def _first_u(problem, status, fallback):
    ctrl = OnlineRHC("r", problem, _FakeSpec(status, 0.4), fallback=fallback)
    ctrl.reset(0.0, np.array([1.0, 1.0]))
    return ctrl, ctrl.control(0.0, np.array([1.0, 1.0]))


def test_uncertified_plan_is_replaced_by_the_nominal_one(problem):
    nominal = _nominal_u0(problem)
    ctrl, u = _first_u(problem, "not_certified", "nominal")
    assert u == pytest.approx(nominal) and not u == pytest.approx([0.4])
    assert ctrl.stats.statuses == {"not_certified": 1, "fallback_nominal": 1}
    _, u_hold = _first_u(problem, "not_certified", "hold")  # today's behaviour: played on
    assert u_hold == pytest.approx([0.4])
    _, u_cert = _first_u(problem, "certified", "nominal")  # certified plans are played
    assert u_cert == pytest.approx([0.4])


def test_fallback_is_checked(problem):
    with pytest.raises(ValueError, match="fallback: must be one of hold, nominal"):
        OnlineRHC("r", problem, _FakeSpec("certified", 0.0), fallback="lqr")


def _nominal_u0(problem):
    from offline.solvers import make_solver

    sol = make_solver("nominal", certify=False).build(problem).solve([1.0, 1.0])
    return sol.u[0]
