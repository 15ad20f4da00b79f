"""Run one scenario with one controller in closed loop; metrics and the JSON record.

Metrics (per run):

* ``success`` — all plant states stay within ``±state_limit`` and, when the scenario sets
  ``final_tol``, end within it of the equilibrium (the run stops early once a state
  leaves the limit);
* ``cost`` — J = ½∫(‖h(x)‖²_Q + ‖u‖²_R) dt + ½ x(T)ᵀ P x(T), the part of the thesis's
  objective a controller is responsible for (the −γ²‖w‖² term is in ``cost_game``);
* ``max_deviation`` (max ‖x‖∞), ``final_error``, ``control_effort`` (∫‖u‖² dt);
* ``step_time_p50_ms`` / ``p99_ms`` — wall time of each controller call.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clients.sim.context import Context
from clients.sim.controllers import Controller
from clients.sim.plants import Actuator, TrueSystem
from clients.sim.scenario import Scenario
from clients.threads import default_blas_threads
from offline.solution import json_safe


def build_controller(name: str, scenario: Scenario, ctx: Context | None = None) -> Controller:
    """Controller ``name`` from the context's registry (see :mod:`clients.sim.builders`)."""
    ctx = ctx or Context()
    return ctx.registry.controller(name, scenario, ctx)


def build_true_system(scenario: Scenario, ctx: Context | None = None) -> TrueSystem:
    """The scenario's true system: the registry's plant, the actuator, w(t, x) and θ(t)
    (a worst-case signal is solved first, see :func:`worst_case_solution`)."""
    ctx = ctx or Context()
    pr = ctx.problem(scenario)
    plant = ctx.registry.plant(scenario.system, scenario.problem.get("options"), **scenario.plant_options)
    lo, hi = pr.bounds("u")
    if not scenario.actuator.saturate:
        lo, hi = np.full_like(lo, -np.inf), np.full_like(hi, np.inf)
    act = Actuator(lo, hi, scenario.actuator.delay_s, scenario.actuator.lowpass_hz, scenario.actuator.lowpass_zeta)
    solution = None
    if "worst_case" in (scenario.disturbance.kind, scenario.theta.kind):
        solution = worst_case_solution(scenario, ctx)
    w = scenario.disturbance.build(plant.nw, solution=solution, field="w", bounds=pr.bounds("w"))
    if scenario.theta.kind == "none":
        from clients.sim.signals import ConstantSignal

        th = ConstantSignal(value=list(pr.theta_nominal)).build(plant.ntheta)
    else:
        th = scenario.theta.build(plant.ntheta, solution=solution, field="theta", bounds=pr.bounds("theta"))
    return TrueSystem(plant, act, w, th, pr.Q, pr.R, max_step=scenario.max_step,
                      pushes=[(p.t, p.link, np.asarray(p.impulse, float)) for p in scenario.pushes])


def worst_case_key(scenario: Scenario, ctx: Context) -> tuple[str, dict]:
    """Cache key of a scenario's worst-case solve: hash of (problem spec, solver kind and the
    options the scenario declares, x0). The solver's own defaults are not part of it, so a
    stored disturbance survives solver changes that keep the declared options' meaning."""
    import hashlib

    spec = scenario.disturbance if scenario.disturbance.kind == "worst_case" else scenario.theta
    payload = {"problem": ctx.problem(scenario).spec.canonical_json(), "solver": spec.solver,
               "options": {"certify": False, **spec.solver_options}, "x0": [float(v) for v in scenario.x0]}
    digest = hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]
    return f"{scenario.system}-{digest}", payload


def worst_case_solution(scenario: Scenario, ctx: Context):
    """The open-loop worst-case (w, θ) of a robust solve from the scenario's x0.

    Solved once per (problem, solver, x0): kept in ``ctx.worst_cases`` and, when
    ``ctx.worst_case_dir`` is set, stored there as JSON and read back on later runs (a
    biped3 exchange solve takes minutes). A failed solve raises and is not stored.
    """
    from offline.solution import Solution
    from offline.solvers import make_solver

    key, payload = worst_case_key(scenario, ctx)
    if key in ctx.worst_cases:
        return ctx.worst_cases[key]
    path = None if ctx.worst_case_dir is None else Path(ctx.worst_case_dir) / f"{key}.json"
    if path is not None and path.exists():
        d = json.loads(path.read_text())
        num = lambda v: float("nan") if v is None else float(v)  # noqa: E731 - JSON null = NaN
        sol = Solution(solver=d["solver"], x0=np.asarray(d["x0"], float), t=np.asarray(d["t"], float),
                       x=[np.asarray(a, float) for a in d["x"]], u=np.asarray(d["u"], float),
                       w=np.asarray(d["w"], float), theta=np.asarray(d["theta"], float), cost=num(d["cost"]),
                       worst_case_cost=num(d["worst_case_cost"]), gap=num(d["gap"]), status=d["status"],
                       iterations=d["iterations"], solve_time_s=d["solve_time_s"], message=d["message"],
                       extras={"cache": str(path), "stored": True})
    else:
        spec = scenario.disturbance if scenario.disturbance.kind == "worst_case" else scenario.theta
        default_blas_threads()
        solver = make_solver(spec.solver, **{"certify": False, **spec.solver_options})
        sol = solver.build(ctx.problem(scenario)).solve(scenario.x0)
        if not sol.success:
            raise RuntimeError(f"disturbance: the robust solve for the worst-case signal failed: {sol.message}")
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            d = {**json.loads(sol.to_json(samples=None)), "key": payload}
            path.write_text(json.dumps(d, indent=1))
            sol.extras.update({"cache": str(path), "stored": False})
    ctx.worst_cases[key] = sol
    return sol


def worst_case_summary(sol) -> dict:
    """What a record says about the worst-case signal it was driven by."""
    return {"solver": sol.solver, "status": sol.status, "message": sol.message, "cost": sol.cost,
            "gap": sol.gap, "solve_time_s": sol.solve_time_s, "cache": sol.extras.get("cache")}


@dataclass
class RunRecord:
    """Everything about one closed-loop run (saved as JSON)."""

    scenario: dict
    controller: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    w: np.ndarray
    theta: np.ndarray
    step_time_s: np.ndarray
    metrics: dict
    controller_stats: dict
    wall_time_s: float

    def to_dict(self) -> dict:
        return {
            "scenario": self.scenario,
            "controller": self.controller,
            "metrics": self.metrics,
            "controller_stats": self.controller_stats,
            "wall_time_s": self.wall_time_s,
            "t": self.t.tolist(),
            "x": self.x.tolist(),
            "u": self.u.tolist(),
            "w": self.w.tolist(),
            "theta": self.theta.tolist(),
            "step_time_s": self.step_time_s.tolist(),
        }

    def save(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(json_safe(self.to_dict())))
        return path

    @classmethod
    def load(cls, path: Path) -> "RunRecord":
        d = json.loads(Path(path).read_text())
        arr = {k: np.asarray(d[k], float) for k in ("t", "x", "u", "w", "theta", "step_time_s")}
        return cls(scenario=d["scenario"], controller=d["controller"], metrics=d["metrics"],
                   controller_stats=d["controller_stats"], wall_time_s=d["wall_time_s"], **arr)


def simulate(scenario: Scenario, controller: Controller, ctx: Context | None = None,
             system: TrueSystem | None = None, wall_budget_s: float | None = None) -> RunRecord:
    """Run ``controller`` on the scenario's true system; returns the record with metrics.

    ``wall_budget_s`` stops a run whose wall time passes it (slow online solvers); the
    record then says ``aborted`` and its success is False for lack of an answer, which
    the report shows as "not finished", not as a fall.
    """
    ctx = ctx or Context()
    system = system or build_true_system(scenario, ctx)
    pr = ctx.problem(scenario)
    dt = scenario.control_period
    n_steps = int(round(scenario.duration / dt))
    limit = np.broadcast_to(np.asarray(scenario.success.state_limit, float), (system.plant.nx,))
    xfull = system.reset(scenario.x0)
    controller.reset(0.0, system.observe(xfull))
    ts, xs, us, ws, ths, times = [], [], [], [], [], []
    z_cost = u_cost = w_energy = 0.0
    reason = ""
    aborted = False
    wall0 = time.perf_counter()
    t = 0.0
    for k in range(n_steps):
        t = k * dt
        x = system.observe(xfull)
        c0 = time.perf_counter()
        u = np.asarray(controller.control(t, x), float).reshape(system.plant.nu)
        times.append(time.perf_counter() - c0)
        u = system.actuator.saturate(u)
        ts.append(t)
        xs.append(x)
        us.append(u)
        ws.append(system.disturbance.value(t, x))
        ths.append(system.theta.value(t, x))
        with np.errstate(over="ignore", invalid="ignore"):
            xfull, inc = system.step(t, xfull, u, dt)
        z_cost += inc.z_cost
        u_cost += inc.u_cost
        w_energy += inc.w_energy
        xn = system.observe(xfull)
        if not np.all(np.isfinite(xn)):
            reason = f"state became non-finite at t = {t + dt:.3f} s"
            break
        if np.any(np.abs(xn) > limit):
            i = int(np.argmax(np.abs(xn) / limit))
            reason = f"{system.plant.state_names[i]} left ±{limit[i]:g} at t = {t + dt:.3f} s"
            break
        if wall_budget_s is not None and time.perf_counter() - wall0 > wall_budget_s and k + 1 < n_steps:
            reason = f"aborted: wall-clock budget {wall_budget_s:g} s used up at t = {t + dt:.2f} s"
            aborted = True
            break
    t_end = t + dt
    x_end = system.observe(xfull)
    ts.append(t_end)
    xs.append(x_end)
    wall = time.perf_counter() - wall0
    X = np.asarray(xs)
    finite = np.all(np.isfinite(x_end))
    final_error = float(np.max(np.abs(x_end))) if finite else float("inf")
    tol = scenario.success.final_tol
    if not reason and tol is not None and final_error > tol:
        reason = f"final error {final_error:.3g} > final_tol {scenario.success.final_tol:g}"
    P = pr.spec.P_scale * pr.nominal.P
    terminal = 0.5 * float(x_end @ P @ x_end) if finite else float("inf")
    st = np.asarray(times)
    metrics = {
        "success": not reason,
        "reason": reason or "ok",
        "aborted": aborted,
        "t_end": t_end,
        "cost": z_cost + u_cost + terminal,
        "cost_game": z_cost + u_cost + terminal - 0.5 * pr.gamma**2 * w_energy,
        "max_deviation": float(np.nanmax(np.abs(X))) if X.size else float("nan"),
        "final_error": final_error,
        # commands are held for a control period, so the integral is an exact sum
        "control_effort": float(np.sum(np.asarray(us) ** 2) * dt),
        "disturbance_energy": w_energy,
        "step_time_p50_ms": float(np.percentile(st, 50) * 1e3),
        "step_time_p99_ms": float(np.percentile(st, 99) * 1e3),
        "step_time_mean_ms": float(st.mean() * 1e3),
        "step_time_max_ms": float(st.max() * 1e3),
        "steps": len(st),
    }
    system_metrics = ctx.registry.metrics.get(scenario.system)
    if system_metrics is not None:
        metrics.update(system_metrics(scenario, np.asarray(ts), X, np.asarray(us), metrics))
    if "worst_case" in (scenario.disturbance.kind, scenario.theta.kind):
        key, _ = worst_case_key(scenario, ctx)
        if key in ctx.worst_cases:
            metrics["worst_case"] = worst_case_summary(ctx.worst_cases[key])
    return RunRecord(
        scenario=scenario.model_dump(mode="json"),
        controller=controller.name,
        t=np.asarray(ts),
        x=X,
        u=np.asarray(us),
        w=np.asarray(ws),
        theta=np.asarray(ths),
        step_time_s=st,
        metrics=metrics,
        controller_stats=controller.stats.to_dict(),
        wall_time_s=wall,
    )


def run(scenario: Scenario, controller_name: str, ctx: Context | None = None) -> RunRecord:
    ctx = ctx or Context()
    ctrl = build_controller(controller_name, scenario, ctx)
    return simulate(scenario, ctrl, ctx)
