"""Online RHC timing around failed solves, and the settings of the two-model controller."""

from __future__ import annotations

import numpy as np

from clients.sim.controllers import OnlineRHC
from clients.sim.catalog import get_scenario
from clients.sim.context import Context, controller_problem
from clients.sim.runner import build_controller
from offline.solution import Solution


class _Scripted:
    """A solver spec whose built solver succeeds or fails by a script of the solve count."""

    def __init__(self, ok: list[bool]):
        self.ok = ok
        self.calls: list[float] = []

    def build(self, problem):
        spec = self

        class Built:
            def solve(self, x0, warm_start=None):
                k = len(spec.calls)
                spec.calls.append(float(np.asarray(x0)[0]))
                good = spec.ok[k] if k < len(spec.ok) else True
                t = np.linspace(0.0, 1.0, 5)
                u = np.full((5, problem.nu), float(k + 1))  # plan k plays the constant k + 1
                return Solution(solver="scripted", x0=np.asarray(x0, float), t=t, x=[np.zeros((5, 2))], u=u,
                                w=np.zeros((5, problem.nw)), theta=np.zeros((5, problem.ntheta)), cost=0.0,
                                status="optimal" if good else "failed", iterations=1, solve_time_s=0.0)

        return Built()


def _drive(ctrl, steps: int, dt: float = 0.01) -> list[float]:
    ctrl.reset(0.0, np.zeros(2))
    return [float(ctrl.control(k * dt, np.array([k * dt, 0.0]))[0]) for k in range(steps)]


def test_a_failed_replan_waits_for_the_next_period_and_the_old_plan_plays_on():
    pr = controller_problem(get_scenario("toy2d-nodist"))
    spec = _Scripted(ok=[True, False, False, True])
    ctrl = OnlineRHC("scripted", pr, spec, replan_period=0.1, control_period=0.01)
    u = _drive(ctrl, 45)
    # solves at t = 0, 0.1 (fails), 0.2 (fails), 0.3, 0.4: one per period, not one per step
    np.testing.assert_allclose(spec.calls, [0.0, 0.1, 0.2, 0.3, 0.4], atol=1e-12)
    assert ctrl.stats.replans == 5 and ctrl.stats.failures == 2
    assert u[:30] == [1.0] * 30  # the first plan plays through both failures
    assert u[30:40] == [4.0] * 10 and u[40:] == [5.0] * 5


def test_no_plan_yet_plays_zero_until_a_replan_succeeds():
    pr = controller_problem(get_scenario("toy2d-nodist"))
    spec = _Scripted(ok=[False, True])
    ctrl = OnlineRHC("scripted", pr, spec, replan_period=0.1, control_period=0.01)
    u = _drive(ctrl, 15)
    np.testing.assert_allclose(spec.calls, [0.0, 0.1], atol=1e-12)
    assert u[:10] == [0.0] * 10 and u[10:] == [2.0] * 5


def test_mm_filter_nominal_rhc_takes_the_multi_model_settings():
    """biped3 v3: mesh and transcription of the two-model controller only; the shared
    solver options carry over, and nominal RHC and the problem cache keep their own."""
    sc = get_scenario("biped3-s2")
    assert sc.version == 4  # v4 changes only the robust controller (test below)
    ctx = Context()
    mm = build_controller("mm-filter-nominal-rhc", sc, ctx)
    assert (mm.problem.spec.nodes, mm.problem.spec.intervals) == (15, 2)
    assert (mm.built.spec.transcription, mm.built.spec.control_modes, mm.built.spec.max_iter) == ("square", 5, 300)
    assert mm.built.spec.certify is False
    nom = build_controller("nominal-rhc", sc, ctx)
    assert (nom.problem.spec.nodes, nom.problem.spec.intervals) == (15, 1)
    assert nom.built.spec.transcription == "full"
    # the same scenario without the multi-model mesh must not get the cached problem
    v2 = get_scenario("biped3-s2@v2")
    assert ctx.problem(v2, "mm_filter").spec.intervals == 1
    assert ctx.problem(sc, "mm_filter").spec.intervals == 2


def test_robust_rhc_takes_the_robust_settings():
    """biped3 v4: online robust RHC is MCP with θ(t) rounds on its own mesh; the other
    controllers keep v3's problems and uncertified solvers."""
    sc = get_scenario("biped3-s3")
    ctx = Context()
    rob = build_controller("robust-rhc", sc, ctx)
    spec = rob.problem.spec
    assert (spec.nodes, spec.intervals, spec.theta_pieces) == (7, 10, 5)
    assert (rob.built.spec.kind, rob.built.spec.theta_rounds, rob.built.spec.certify) == ("mcp", 3, True)
    assert rob.warm == "previous"  # each replan hands its θ(t) signals to the next
    nom = build_controller("nominal-rhc", sc, ctx)
    assert (nom.problem.spec.nodes, nom.problem.spec.intervals, nom.problem.spec.theta_pieces) == (15, 1, 0)
    assert nom.built.spec.certify is False
    # the stored worst-case disturbance is keyed on the controllers' (non-robust) problem
    assert ctx.problem(sc).spec.config_hash() == ctx.problem(get_scenario("biped3-s3@v3")).spec.config_hash()
