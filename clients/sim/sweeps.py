"""The kr5 robustness sweeps of thesis Fig. 6.11, and the S1–S3 comparison table.

Each sweep varies one kind of structural uncertainty and records the sum of squared
end-effector tracking errors (SSE, :func:`clients.sim.kr5_tracking.tracking_metrics`)
averaged over a batch of runs per point (thesis: 20):

* ``delay`` — input delay in seconds (Fig. 6.11a: 0–20 ms), otherwise S1;
* ``mass`` — amplitude a of the true mass-matrix variation M(q)(1 + a sin(πt + φ))
  (Fig. 6.11b);
* ``assumed_gravity`` — the controllers' gravity in g, the plant's 1 g (Fig. 6.11c);
* ``true_gravity`` — the plant's gravity in g, the controllers' 1 g (Fig. 6.11d).

The thesis does not say what differs between the 20 runs of a batch. Here run i of a
point starts off the circle by a random joint offset (±0.005 rad, ±0.05 rad/s, uniform) and,
in the mass sweep, has a random phase φ of the variation; the draws depend only on the
seed and i, so every controller and every point of a sweep sees the same batch.

Controllers: ``osc`` (:mod:`clients.sim.osc`), ``nominal-rhc`` (online nominal RHC on the
single model; in the gravity sweeps its model has the assumed gravity) and
``mm-filter-nominal-rhc`` (the two-model design of §6.3 — nominal + 10 Hz input
low-pass on every joint — solved by the nominal solver, i.e. without the w/θ adversary,
because a robust exchange solve of kr5 takes minutes; not run in the gravity sweeps, the
mm_filter variant's θ is the mass scale). ``robust-rhc`` is the scenario's online robust RHC
(its ``controllers.robust_problem`` and robust solver, as in the S1–S3 table).
``library-rhc`` plays a library served over HTTP (the registry's library RHC, its queries'
clock wrapped to one period), ``library-rhc-track`` its plans with a fixed gain around the
plans' states; their server and library are those of the run context, which the caller puts
in ``cache["_ctx"]`` (:func:`run_point`). In the assumed-gravity sweep each point needs a
library solved for its gravity: the caller lists the candidates in ``cache["_libraries"]`` and
:func:`library_at_gravity` picks the one whose ``problem.options.gravity_scale`` is the point's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from clients.sim.catalog import get_scenario
from clients.sim.context import Context
from clients.sim.kr5_runs import build_kr5_controller, build_kr5_system, run_kr5
from clients.sim.scenario import ActuatorSpec, Scenario
from clients.sim.signals import ConstantSignal, SinusoidSignal

SweepKind = Literal["delay", "mass", "assumed_gravity", "true_gravity"]
SWEEP_KINDS: tuple[str, ...] = SweepKind.__args__  # type: ignore[attr-defined]
#: Default points of each sweep (delay in s, mass amplitude, gravity in g).
DEFAULT_VALUES: dict[str, list[float]] = {
    "delay": [0.0, 0.005, 0.01, 0.015, 0.02],
    "mass": [0.0, 0.1, 0.2, 0.3, 0.4],
    "assumed_gravity": [1.0, 1.5, 2.0, 2.5, 3.0],
    "true_gravity": [1.0, 1.5, 2.0, 2.5, 3.0],
}
SWEEP_CONTROLLERS = ("osc", "nominal-rhc", "mm-filter-nominal-rhc", "robust-rhc", "library-rhc", "library-rhc-track")
AXIS_LABEL = {"delay": "input delay [ms]", "mass": "mass-matrix variation amplitude",
              "assumed_gravity": "assumed gravity [g] (true 1 g)", "true_gravity": "true gravity [g] (assumed 1 g)"}


@dataclass(frozen=True)
class SweepSettings:
    """How each run of a sweep is set up.

    Attributes
    ----------
    runs:
        Runs per point (thesis: 20).
    duration:
        Simulated seconds per run (default one revolution of the circle, 2π s).
    control_period, max_step:
        Zero-order-hold period of the commands and the plant's largest RK4 step.
    seed:
        Seed of the per-run initial offsets and phases.
    q_offset, dq_offset:
        Half-widths of the uniform initial joint offsets [rad, rad/s].
    mass_omega:
        Angular frequency of the mass-matrix variation [rad/s].
    problem:
        ProblemSpec overrides of the RHC controllers; default: the latest kr5-s1's (v2: 8 nodes,
        0.5 s, wrist torques weighted 10⁻² in R).
    track_r_scale:
        ``controllers.library_track_r_scale`` of the runs (None: kr5-s1's).
    """

    runs: int = 20
    duration: float = 2 * np.pi
    control_period: float = 0.005
    max_step: float = 0.005
    seed: int = 0
    q_offset: float = 0.005
    dq_offset: float = 0.05
    mass_omega: float = np.pi
    problem: dict = field(default_factory=lambda: dict(get_scenario("kr5-s1").problem))
    track_r_scale: float | None = None

    def __post_init__(self):
        if self.runs < 1:
            raise ValueError(f"runs: must be >= 1, got {self.runs}")
        if not self.duration > 0:
            raise ValueError(f"duration: must be > 0, got {self.duration}")
        if self.track_r_scale is not None and not self.track_r_scale > 0:
            raise ValueError(f"track_r_scale: must be > 0, got {self.track_r_scale}")


def _check(kind: str, value: float) -> None:
    if kind not in SWEEP_KINDS:
        raise ValueError(f"kind: unknown sweep {kind!r}; known: {', '.join(SWEEP_KINDS)}")
    if kind == "delay" and value < 0:
        raise ValueError(f"value: a delay must be >= 0 s, got {value}")
    if kind == "mass" and not 0 <= value < 1:
        raise ValueError(f"value: a mass-matrix variation amplitude must be in [0, 1), got {value}")
    if kind in ("assumed_gravity", "true_gravity") and not value >= 0:
        raise ValueError(f"value: gravity must be >= 0 g, got {value}")


def point_scenario(kind: str, value: float, run: int, settings: SweepSettings) -> Scenario:
    """The scenario of run ``run`` at one sweep point (based on kr5-s1)."""
    _check(kind, value)
    rng = np.random.default_rng([settings.seed, run])
    x0 = np.asarray(get_scenario("kr5-s1").x0, float)
    dx = np.concatenate([rng.uniform(-settings.q_offset, settings.q_offset, 6),
                         rng.uniform(-settings.dq_offset, settings.dq_offset, 6), [0.0]])
    phase = float(rng.uniform(0, 2 * np.pi))
    changes: dict = {
        "name": f"kr5-sweep-{kind}", "description": f"Fig. 6.11 sweep {kind} = {value:g}, run {run}",
        "thesis_ref": "Fig. 6.11", "x0": (x0 + dx).tolist(), "duration": settings.duration,
        "control_period": settings.control_period, "max_step": settings.max_step,
        "problem": dict(settings.problem),
    }
    if settings.track_r_scale is not None:
        base = get_scenario("kr5-s1").controllers.model_dump()
        changes["controllers"] = {**base, "library_track_r_scale": settings.track_r_scale}
    if kind == "delay":
        changes["actuator"] = ActuatorSpec(delay_s=value).model_dump()
    if kind == "mass":
        changes["theta"] = SinusoidSignal(amplitude=[value], omega=[settings.mass_omega], phase=[phase]).model_dump()
    else:
        # explicit: the runner would otherwise take the (here gravity) problem's θ_nominal
        # as the plant's mass-matrix offset
        changes["theta"] = ConstantSignal(value=[0.0]).model_dump()
    if kind == "assumed_gravity":
        # the controllers' model: gravity variant, θ = g_assumed/g − 1 at its nominal value
        changes["problem"] = {**changes["problem"], "theta_lb": [0.0], "theta_ub": [2.0],
                              "theta_nominal": [value - 1.0]}
    return get_scenario("kr5-s1").with_(**changes)


def _controller(name: str, kind: str, value: float, sc: Scenario, ctx):
    from clients.sim.controllers import OnlineRHC
    from offline.solvers import make_solver

    g_assumed = value if kind == "assumed_gravity" else 1.0
    if name == "osc":
        return build_kr5_controller("osc", sc, ctx, gravity_scale=g_assumed)
    opts = {"certify": False, "max_iter": int(sc.controllers.solver_options.get("max_iter", 200))}
    variant = "gravity" if kind == "assumed_gravity" else "single"
    if name == "nominal-rhc":
        return OnlineRHC(name, ctx.problem(sc, variant), make_solver("nominal", **opts), sc.replan_period,
                         control_period=sc.control_period)
    if name == "mm-filter-nominal-rhc":
        if kind in ("assumed_gravity", "true_gravity"):
            raise ValueError(f"controller: {name} is not defined for the {kind} sweep (its θ is the mass scale)")
        from clients.sim.builders import mm_filter_nominal_rhc

        # the scenario's own two-model settings (mm_problem, mm_nominal_options), as in the S1-S3 table
        return mm_filter_nominal_rhc(sc, ctx)
    if name == "robust-rhc":
        from clients.sim.builders import _robust_solver

        # the scenario's robust problem and solver (v4: MCP on the cost with the posture term)
        return OnlineRHC(name, ctx.problem(sc, variant, robust=True), _robust_solver(sc), sc.replan_period,
                         control_period=sc.control_period)
    if name in ("library-rhc", "library-rhc-track"):
        if kind == "assumed_gravity":
            # the library's own problem: the usual θ (mass scale), every model at the assumed gravity
            prob = {k: v for k, v in sc.problem.items() if k not in ("theta_lb", "theta_ub", "theta_nominal")}
            prob["options"] = {**(prob.get("options") or {}), "gravity_scale": float(value)}
            sc = sc.with_(problem=prob)
        # the point's library (run_point): the registry's library RHC
        return build_kr5_controller(name, sc, ctx)
    raise ValueError(f"controller: unknown sweep controller {name!r}; known: {', '.join(SWEEP_CONTROLLERS)}")


def library_gravity(config: dict) -> float:
    """The gravity (in g) a kr5 library's models assume: its ``problem.options.gravity_scale``."""
    options = ((config or {}).get("problem") or {}).get("options") or {}
    return float(options.get("gravity_scale", 1.0))


def library_at_gravity(client, names, gravity: float) -> str:
    """The first of the libraries ``names`` whose models assume ``gravity`` g
    (:func:`library_gravity`); a ValueError naming what each assumes if none does."""
    have = {name: library_gravity(client.library(name).config) for name in names}
    for name, g in have.items():
        if abs(g - gravity) <= 1e-9:
            return name
    raise ValueError(f"library: none of the libraries was solved for {gravity:g} g (problem.options.gravity_scale); "
                     "they assume " + ", ".join(f"{n!r}: {g:g} g" for n, g in have.items()))


def _point_context(kind: str, value: float, cache: dict):
    """The run context of a library controller at one point: the context's client with the
    library of the point's assumed gravity (1 g unless the sweep is ``assumed_gravity``)
    among ``cache["_libraries"]`` (default: the context's own library)."""
    from dataclasses import replace

    base = cache["_ctx"]
    names = cache.get("_libraries") or [base.library]
    lib = library_at_gravity(base.client, names, value if kind == "assumed_gravity" else 1.0)
    return base if lib == base.library else cache.setdefault(("_ctx", lib), replace(base, library=lib))


def run_point(kind: str, value: float, controller: str, settings: SweepSettings | None = None,
              runs: list[int] | None = None, cache: dict | None = None) -> dict:
    """All runs of one sweep point with one controller: per-run metrics and their summary.

    ``cache`` keeps built controllers (an online RHC builds its NLP in seconds) between
    points whose controller model is the same; controllers are reset before every run.
    """
    import json

    settings = settings or SweepSettings()
    cache = {} if cache is None else cache
    ctx = cache.setdefault("_ctx", Context())
    if controller.startswith("library-rhc"):
        ctx = _point_context(kind, value, cache)
    rows = []
    t0 = time.perf_counter()
    for i in (range(settings.runs) if runs is None else runs):
        sc = point_scenario(kind, value, i, settings)
        g_true = value if kind == "true_gravity" else 1.0
        g_assumed = value if kind == "assumed_gravity" else 1.0
        key = (controller, ctx.library, kind == "assumed_gravity", g_assumed, json.dumps(sc.problem, sort_keys=True))
        if key not in cache:
            cache[key] = _controller(controller, kind, value, sc, ctx)
        ctrl = cache[key]
        rec = run_kr5(sc, ctrl, ctx, system=build_kr5_system(sc, ctx, gravity_scale=g_true))
        m = rec.metrics
        rows.append({"run": i, "success": m["success"], "reason": m["reason"], "sse": m["sse"],
                     "rms_error": m["rms_error"], "max_error": m["max_error"], "t_end": m["t_end"],
                     "replans": rec.controller_stats.get("replans", 0),
                     "solve_failures": rec.controller_stats.get("failures", 0),
                     "out_of_domain": rec.controller_stats.get("out_of_domain", 0),
                     "solve_time_mean_s": rec.controller_stats.get("solve_time_mean_s")})
    out = summarise_point(kind, value, controller, rows, settings.duration, time.perf_counter() - t0)
    if controller.startswith("library-rhc"):
        out["library"] = ctx.library
    return out


def summarise_point(kind: str, value: float, controller: str, rows: list[dict], duration: float,
                    wall_s: float) -> dict:
    """One point's summary from its per-run rows (each with ``success``, ``sse``, ``t_end``)."""
    sse = np.array([r["sse"] for r in rows], float)
    done = np.array([r["t_end"] >= duration - 1e-6 for r in rows], bool)
    return {
        "kind": kind, "value": value, "controller": controller, "runs": len(rows),
        "success_rate": float(np.mean([r["success"] for r in rows])),
        # runs stopped early (a joint left its limits) have a truncated SSE; the mean is
        # over completed runs and the count says how many there were
        "completed": int(done.sum()),
        "sse_mean": float(sse[done].mean()) if done.any() else float("nan"),
        "sse_std": float(sse[done].std()) if done.any() else float("nan"),
        "sse_median": float(np.median(sse[done])) if done.any() else float("nan"),
        "wall_s": wall_s, "per_run": rows,
    }


def merge_points(a: dict, b: dict, duration: float) -> dict:
    """Two batches of the same point as one (runs in ``a`` first; a run index in both is an error)."""
    if (a["kind"], a["value"], a["controller"]) != (b["kind"], b["value"], b["controller"]):
        raise ValueError(f"merge_points: different points {(a['kind'], a['value'], a['controller'])} and "
                         f"{(b['kind'], b['value'], b['controller'])}")
    both = {r["run"] for r in a["per_run"]} & {r["run"] for r in b["per_run"]}
    if both:
        raise ValueError(f"merge_points: runs {sorted(both)} are in both batches")
    libs = {x["library"] for x in (a, b) if x.get("library")}  # batches written before libraries were recorded have none
    if len(libs) > 1:
        raise ValueError(f"merge_points: the batches played different libraries, {a.get('library')!r} and "
                         f"{b.get('library')!r}")
    out = summarise_point(a["kind"], a["value"], a["controller"], a["per_run"] + b["per_run"], duration,
                          a["wall_s"] + b["wall_s"])
    if libs:
        out["library"] = libs.pop()
    return out


def run_sweep(kind: str, controllers: list[str], values: list[float] | None = None,
              settings: SweepSettings | None = None, runs_for: dict[str, int] | None = None, echo=print) -> list[dict]:
    """Every point of one sweep for each controller. ``runs_for`` caps the runs per point
    of named controllers (the online RHCs are expensive)."""
    settings = settings or SweepSettings()
    values = DEFAULT_VALUES[kind] if values is None else values
    out = []
    cache: dict = {}
    for c in controllers:
        n = min(settings.runs, (runs_for or {}).get(c, settings.runs))
        for v in values:
            r = run_point(kind, v, c, settings, runs=list(range(n)), cache=cache)
            echo(f"  {kind:16s} {v:7.3g} {c:22s} runs={r['runs']:2d} ok={r['success_rate']:.2f} "
                 f"SSE={r['sse_mean']:.4g}±{r['sse_std']:.2g} ({r['wall_s']:.0f} s)")
            out.append(r)
    return out


def format_sweep_table(results: list[dict]) -> str:
    head = ("sweep", "value", "controller", "runs", "completed", "success", "SSE mean", "SSE std", "wall s")
    body = [(r["kind"], f"{r['value']:g}", r["controller"], str(r["runs"]), str(r["completed"]),
             f"{r['success_rate']:.2f}", f"{r['sse_mean']:.4g}", f"{r['sse_std']:.2g}", f"{r['wall_s']:.0f}")
            for r in results]
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths))  # noqa: E731
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(b) for b in body])


def plot_sweeps(results: list[dict], path) -> None:
    """Fig. 6.11-style panels: mean SSE (± std) against the swept value, one line per controller."""
    from clients.sim.plots import pyplot, save_figure

    plt = pyplot()
    kinds = [k for k in SWEEP_KINDS if any(r["kind"] == k for r in results)]
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.2 * len(kinds), 3.6), squeeze=False)
    # one style per controller across the panels, so lines that coincide stay apart
    styles = {c: (("-", "--", ":", "-.")[i % 4], "osv^D"[i % 5])
              for i, c in enumerate(dict.fromkeys(r["controller"] for r in results))}
    for ax, k in zip(axes[0], kinds):
        for c in dict.fromkeys(r["controller"] for r in results if r["kind"] == k):
            rs = sorted((r for r in results if r["kind"] == k and r["controller"] == c), key=lambda r: r["value"])
            x = np.array([r["value"] for r in rs]) * (1e3 if k == "delay" else 1.0)
            num = lambda v: np.nan if v is None else v  # noqa: E731 - JSON stores NaN as null
            y = np.array([num(r["sse_mean"]) for r in rs], float)
            s = np.array([num(r["sse_std"]) for r in rs], float)
            n = min(r["runs"] for r in rs)
            ls, mk = styles[c]
            line = ax.errorbar(x, y, yerr=s, marker=mk, ls=ls, ms=4, mfc="none", capsize=2, label=f"{c} ({n} runs/pt)")
            # points where no run completed (a joint left its limits) have no SSE: mark them
            failed = np.array([r["completed"] == 0 for r in rs])
            if failed.any():
                ax.plot(x[failed], np.full(failed.sum(), 1.0), "x", ms=8, color=line[0].get_color(),
                        transform=ax.get_xaxis_transform(), clip_on=False,
                        label=f"{c}: every run left the joint limits")
        ax.set_yscale("log")
        ax.set_xlabel(AXIS_LABEL[k])
        ax.set_ylabel("SSE of the end effector [m²]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle("kr5 tracking error under structural uncertainty (cf. thesis Fig. 6.11)")
    fig.tight_layout()
    save_figure(fig, path)
