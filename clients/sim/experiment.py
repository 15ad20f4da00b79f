"""Run several controllers on a scenario, save records and figures, format the table."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from clients.sim.context import Context
from clients.sim.registry import Registry
from clients.sim.runner import RunRecord, build_controller, simulate
from clients.sim.scenario import Scenario
from clients.sim.systems import default_registry


def match_library(scenario: Scenario, info) -> Scenario:
    """The scenario with its controllers' problem set to the library's stored problem
    and its online robust solver set to the library's solver, so that library RHC and
    online RHC solve the same problem (only the *when* differs)."""
    from clients.sim.library import problem_overrides

    cfg = info.config or {}
    # a feedback library's gain is how its plans are played; the scenario's problem stays
    # the plant's (its feedback controllers add the gain themselves)
    changes: dict = {"problem": {k: v for k, v in problem_overrides(cfg).items() if k != "feedback"}} \
        if cfg.get("problem") else {}
    solver = (cfg.get("solver") or {}).get("kind") or info.solver
    if solver in ("mcp", "exchange"):
        opts = {k: v for k, v in (cfg.get("solver") or {}).items() if k not in ("kind",)}
        opts["certify"] = False  # a controller needs u, not a certificate
        changes["controllers"] = {**scenario.controllers.model_dump(), "robust_solver": solver, "solver_options": opts}
    return scenario.with_(**changes) if changes else scenario


@dataclass
class Row:
    scenario: str
    controller: str
    success: bool
    reason: str
    cost: float
    max_deviation: float
    p50_ms: float
    p99_ms: float
    replans: int
    failures: int
    solve_mean_s: float | None
    iterations_mean: float | None
    wall_s: float
    aborted: bool = False
    final_error: float = float("nan")

    @classmethod
    def of(cls, rec: RunRecord) -> "Row":
        m, s = rec.metrics, rec.controller_stats
        return cls(
            scenario=f"{rec.scenario['name']}@v{rec.scenario['version']}", controller=rec.controller,
            success=m["success"], reason=m["reason"], cost=m["cost"], max_deviation=m["max_deviation"],
            p50_ms=m["step_time_p50_ms"], p99_ms=m["step_time_p99_ms"], replans=s.get("replans", 0),
            failures=s.get("failures", 0), solve_mean_s=s.get("solve_time_mean_s"),
            iterations_mean=s.get("iterations_mean"), wall_s=rec.wall_time_s,
            aborted=bool(m.get("aborted", False)), final_error=m.get("final_error", float("nan")),
        )


def run_controllers(scenario: Scenario, controllers: list[str], ctx: Context, out_dir: Path | None = None,
                    plots: bool = True, echo=print, wall_budget_s: float | None = None) -> list[RunRecord]:
    """Run each controller on ``scenario``; save ``<out>/<scenario>/<controller>.json`` and plots.

    ``wall_budget_s`` caps each run's wall time (see :func:`clients.sim.runner.simulate`)."""
    records = []
    for name in controllers:
        echo(f"  {scenario.key}: {name} …")
        ctrl = build_controller(name, scenario, ctx)
        rec = simulate(scenario, ctrl, ctx, wall_budget_s=wall_budget_s)
        m = rec.metrics
        echo(f"    {'ok  ' if m['success'] else 'FAIL'} cost={m['cost']:.4g} p50={m['step_time_p50_ms']:.3g} ms "
             f"p99={m['step_time_p99_ms']:.3g} ms wall={rec.wall_time_s:.1f} s ({m['reason']})")
        records.append(rec)
        if out_dir is not None:
            rec.save(Path(out_dir) / scenario.name / f"{name}.json")
    if out_dir is not None and plots and records:
        plot_scenario(records, Path(out_dir), scenario.name, registry=ctx.registry)
    return records


def plot_scenario(records, out_dir: Path, stem: str, state_names=None, registry: Registry | None = None) -> list[Path]:
    """The figures of one scenario's runs: states, inputs, controller times, and the figures
    the scenario's system registers (``<stem>_<suffix>.png``; biped3's COM phase, kr5's
    end-effector path)."""
    from clients.sim.plots import plot_inputs, plot_states, plot_step_times

    out_dir = Path(out_dir)
    paths = [
        plot_states(records, out_dir / f"{stem}_states.png", stem, state_names),
        plot_inputs(records, out_dir / f"{stem}_inputs.png", stem),
        plot_step_times(records, out_dir / f"{stem}_times.png", stem),
    ]
    system = records[0].scenario.get("system") if records else None
    for suffix, plot in (registry or default_registry()).plots.get(system, []):
        paths.append(plot(records, out_dir / f"{stem}_{suffix}.png", stem))
    return paths


def format_table(rows: list[Row]) -> str:
    head = ("scenario", "controller", "success", "cost J", "max|x|", "p50 ms", "p99 ms", "replans", "mean solve s", "wall s")
    body = [
        (r.scenario, r.controller, "yes" if r.success else "NO", f"{r.cost:.4f}", f"{r.max_deviation:.3f}",
         f"{r.p50_ms:.3f}", f"{r.p99_ms:.3f}", str(r.replans),
         "-" if r.solve_mean_s is None else f"{r.solve_mean_s:.3f}", f"{r.wall_s:.1f}")
        for r in rows
    ]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths))  # noqa: E731
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(b) for b in body])


def save_summary(rows: list[Row], path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([r.__dict__ for r in rows], indent=2))
    return path
