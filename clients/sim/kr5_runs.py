"""kr5 closed-loop runs: the true arm with a chosen gravity, controllers with a chosen model,
and one run with the tracking metrics (used by the sweeps and the S1–S3 table)."""

from __future__ import annotations

from clients.sim.context import Context
from clients.sim.kr5_tracking import Kr5TruePlant, osc_controller, tracking_metrics
from clients.sim.plants import TrueSystem
from clients.sim.runner import build_controller, build_true_system, simulate
from clients.sim.scenario import Scenario


def build_kr5_system(scenario: Scenario, ctx: Context | None = None, gravity_scale: float = 1.0) -> TrueSystem:
    """The scenario's true system (actuator, signals, weights as the shared runner builds
    them) around :class:`~clients.sim.kr5_tracking.Kr5TruePlant` with the given true gravity."""
    ctx = ctx or Context()
    base = build_true_system(scenario, ctx)
    plant = Kr5TruePlant(gravity_scale, scenario.problem.get("options"))
    return TrueSystem(plant, base.actuator, base.disturbance, base.theta, base.Q, base.R, max_step=base.max_step)


def build_kr5_controller(name: str, scenario: Scenario, ctx: Context | None = None, gravity_scale: float = 1.0,
                         mass_scale: float = 1.0, osc_gains=None):
    """``osc`` with the given model gravity and mass scale; every other name through the registry."""
    if name == "osc":
        return osc_controller(scenario, ctx, gravity_scale=gravity_scale, mass_scale=mass_scale, gains=osc_gains)
    return build_controller(name, scenario, ctx)


def run_kr5(scenario: Scenario, controller, ctx: Context | None = None, system: TrueSystem | None = None):
    """One closed-loop kr5 run: the shared runner on :func:`build_kr5_system` (unless
    ``system`` is given) with the tracking metrics.

    ``controller`` is a name or a built :class:`~clients.sim.controllers.Controller`.
    """
    if scenario.system != "kr5":
        raise ValueError(f"scenario: {scenario.key} is a {scenario.system} scenario, not kr5")
    ctx = ctx or Context()
    ctrl = build_kr5_controller(controller, scenario, ctx) if isinstance(controller, str) else controller
    rec = simulate(scenario, ctrl, ctx, system=system or build_kr5_system(scenario, ctx))
    if "sse" not in rec.metrics:  # a registry without kr5's metrics
        rec.metrics.update(tracking_metrics(scenario, rec.t, rec.x, rec.u, rec.metrics))
    return rec
