"""Library RHC out of domain, both ways: the served plan (counted), or an online solve warm
started from the nearest stored trajectory (``library-rhc-solve``)."""

from types import SimpleNamespace

import numpy as np
import pytest

from clients.sim.library import library_rhc_class
from offline.solution import Solution
from offline.systems import get_system

N = 5


@pytest.fixture(scope="module")
def problem():
    return get_system("toy2d").problem(nodes=8)


class _Client:
    """Answers every query with a constant plan 0.1; in domain only for x₁ < 0.5."""

    def __init__(self, problem):
        self.problem, self.trajectories, self.queries = problem, [], 0

    def query(self, library, state, k=None, method=None):
        self.queries += 1
        t = np.linspace(0.0, self.problem.horizon, N)
        plan = SimpleNamespace(arrays=lambda: (t, np.full((N, 1), 0.1), np.zeros((N, 2))))
        return SimpleNamespace(plan=plan, in_domain=bool(state[0] < 0.5), neighbors=[SimpleNamespace(id=7)])

    def trajectory(self, library, tid):
        self.trajectories.append(tid)
        t = np.linspace(0.0, self.problem.horizon, N)
        return SimpleNamespace(t=t, u=np.full((N, 1), 0.3), x=np.ones((N, 2)), w=np.zeros((N, 1)),
                               theta=np.zeros((N, self.problem.ntheta)), cost=2.0)

    def close(self):
        pass


class _Solver:
    """Built solver returning the plan −0.4 and remembering its warm starts."""

    def __init__(self, status="optimal"):
        self.status, self.warm = status, []

    def build(self, problem):
        outer = self

        class Built:
            def solve(self, x0, warm_start=None):
                outer.warm.append(warm_start)
                t = np.linspace(0.0, problem.horizon, N)
                return Solution(solver="fake", x0=np.asarray(x0, float), t=t, x=[np.zeros((N, 2))],
                                u=np.full((N, 1), -0.4), w=np.zeros((N, 1)), theta=np.zeros((N, problem.ntheta)),
                                cost=1.0, status=outer.status, iterations=4)

        return Built()


def _first_u(problem, x, mode, status="optimal"):
    client, solver = _Client(problem), _Solver(status)
    ctrl = library_rhc_class()(client, "lib", problem, solver, out_of_domain=mode)
    ctrl.reset(0.0, np.asarray(x, float))
    return ctrl, client, solver, ctrl.control(0.0, np.asarray(x, float))


def test_in_domain_both_ways_play_the_served_plan(problem):
    for mode in ("nearest", "solve"):
        ctrl, _, solver, u = _first_u(problem, [0.1, 0.0], mode)
        assert u == pytest.approx([0.1]) and ctrl.stats.out_of_domain == 0 and not solver.warm


def test_out_of_domain_nearest_plays_the_served_plan_and_counts_it(problem):
    ctrl, client, solver, u = _first_u(problem, [0.9, 0.0], "nearest")
    assert u == pytest.approx([0.1]) and ctrl.stats.out_of_domain == 1 and not solver.warm and not client.trajectories


def test_out_of_domain_solve_warm_starts_from_the_nearest_trajectory(problem):
    ctrl, client, solver, u = _first_u(problem, [0.9, 0.0], "solve")
    assert u == pytest.approx([-0.4]) and ctrl.stats.out_of_domain == 1
    assert client.trajectories == [7]  # the nearest neighbour's stored trajectory
    (warm,) = solver.warm
    assert warm.u == pytest.approx(np.full((N, 1), 0.3)) and warm.x0 == pytest.approx([0.9, 0.0])
    assert ctrl.stats.statuses == {"online_optimal": 1} and ctrl.stats.iterations == [4]
    # the next call inside the replan period plays on without a query
    assert ctrl.control(0.05, np.array([0.9, 0.0])) == pytest.approx([-0.4]) and client.queries == 1


def test_a_failed_online_solve_plays_the_served_plan(problem):
    ctrl, _, _, u = _first_u(problem, [0.9, 0.0], "solve", status="failed")
    assert u == pytest.approx([0.1]) and ctrl.stats.failures == 1 and ctrl.stats.statuses == {"online_failed": 1}


def test_the_mode_is_checked(problem):
    with pytest.raises(ValueError, match="out_of_domain: must be one of nearest, solve; got .lqr."):
        library_rhc_class()(_Client(problem), "lib", problem, _Solver(), out_of_domain="lqr")


def test_the_controller_is_registered():
    from clients.sim.systems import default_registry

    reg = default_registry()
    assert "library-rhc-solve" in reg.controllers


def test_a_library_of_the_robust_rhc_problem_is_not_warned_about():
    import json
    import warnings

    from clients.sim.builders import _warn_if_other_problem
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context

    sc = get_scenario("biped3-s2")
    ctx = Context(library="lib")
    robust = json.loads(ctx.problem(sc, robust=True).spec.canonical_json())
    for problem, warned in ((robust, False), ({**robust, "horizon": 0.7}, True)):
        ctx.client = SimpleNamespace(library=lambda name, p=problem: SimpleNamespace(config={"problem": p}))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            _warn_if_other_problem(sc, ctx)
        assert bool(caught) == warned
        assert not warned or "horizon: library 0.7" in str(caught[0].message)
