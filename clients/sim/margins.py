"""Robustness margins of biped3's controllers: sweep each perturbation until every controller falls.

Each axis grows one perturbation of the thesis's Table 6.2 scenarios (§6.2) from a base
scenario of the catalog; severity grows along the listed levels:

* ``disturbance`` — amplitude A [N·m] of S2's joint disturbance A·sin(2πt + φⱼ);
* ``push`` — size |p| [N·s] of a horizontal impulse on the torso's centre of mass at a
  random time, from upright rest with nothing else acting (S2 without its disturbance);
* ``mass_amplitude`` — amplitude [kg] of S3's torso-mass variation a·sin(πt + φ);
* ``mass_rate`` — angular frequency ω [rad/s] of that variation at a fixed amplitude;
* ``cutoff`` — cutoff [Hz] of S4's 2nd-order input low-pass filter (10 Hz is S4 itself);
* ``delay`` — a pure input delay [ms] added to S3 (no filter).

Run i of a level draws its random numbers from ``(seed, i)`` only: small initial-state
offsets, the phases, the push time and direction. Every level and every controller sees
the same batch, so survival compares controllers on common random numbers.

A run *survives* when the robot does not fall: the runner's success test of the base
scenario, i.e. no state leaves the solver's bounds |q| ≤ (0.8, 1.2, 1.0) rad,
|q̇| ≤ 10 rad/s during the 3 s run (the S2–S4 scenarios do not judge the end state). A
run stopped by the wall-clock budget is *unfinished* and left out of the fractions.

Results are JSON lines, one per run, keyed by axis, level, controller, seed and run; a
sweep skips the runs its file already holds.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from clients.sim.scenario import ActuatorSpec, PushSpec, Scenario
from clients.sim.signals import Signal, SinusoidSignal


@dataclass(frozen=True)
class Axis:
    """One perturbation axis: its base scenario, unit and default levels (mildest first)."""

    name: str
    base: str
    label: str
    levels: tuple[float, ...]
    thesis: str  # the Table 6.2 scenario this axis grows


AXES: dict[str, Axis] = {a.name: a for a in (
    Axis("disturbance", "biped3-s2", "joint disturbance amplitude A [N·m]",
         (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0), "S2"),
    Axis("push", "biped3-s2", "torso push |p| [N·s]", (40.0, 80.0, 100.0, 120.0, 140.0, 160.0, 200.0), "S1"),
    Axis("mass_amplitude", "biped3-s3", "torso-mass variation amplitude [kg]", (20.0, 40.0, 60.0), "S3"),
    Axis("mass_rate", "biped3-s3", "torso-mass variation rate ω [rad/s]", (3.14, 12.6, 50.3), "S3"),
    Axis("cutoff", "biped3-s4", "input-filter cutoff [Hz]", (10.0, 8.0, 6.0, 5.0, 4.0, 3.0, 2.0), "S4"),
    Axis("delay", "biped3-s3", "input delay [ms]", (0.0, 10.0, 20.0, 30.0, 40.0, 60.0, 80.0), "S4"),
)}

#: Table 6.2's outcome per controller and scenario (thesis §6.2): True = stabilised.
THESIS_TABLE_6_2: dict[str, dict[str, bool]] = {
    "lqr": {"S1": False, "S2": False, "S3": False, "S4": False},
    "nominal-rhc": {"S1": True, "S2": True, "S3": False, "S4": False},
    "robust-rhc": {"S1": True, "S2": True, "S3": True, "S4": False},
    "mm-filter-rhc": {"S1": True, "S2": True, "S3": True, "S4": True},
}
#: the axis shown for each Table 6.2 column (S1 = a start outside LQR's region: here a push)
TABLE_AXES = {"S1": "push", "S2": "disturbance", "S3": "mass_amplitude", "S4": "cutoff"}


@dataclass(frozen=True)
class MarginSettings:
    """How the runs of a sweep are drawn.

    Attributes
    ----------
    runs:
        Randomised runs per level and controller.
    seed:
        Seed of every run's draws (run i uses ``(seed, i)``).
    q_offset, dq_offset:
        Half-widths of the uniform initial offsets of the joint angles [rad] and velocities [rad/s].
    push_window:
        The push time is uniform in this interval [s]; its direction is ±x at random.
    rate_amplitude:
        Amplitude [kg] of the torso-mass variation on the ``mass_rate`` axis.
    wall_budget_s:
        Wall-clock cap of one run (slow online solvers); None = no cap.
    survive_fraction:
        A level is within a controller's margin when at least this fraction of its finished runs survive.
    duration:
        Simulated seconds per run; None = the base scenario's (3 s).
    """

    runs: int = 20
    seed: int = 0
    q_offset: float = 0.01
    dq_offset: float = 0.05
    push_window: tuple[float, float] = (0.2, 2.0)
    rate_amplitude: float = 30.0
    wall_budget_s: float | None = None
    survive_fraction: float = 0.9
    duration: float | None = None

    def __post_init__(self):
        if self.runs < 1:
            raise ValueError(f"runs: must be >= 1, got {self.runs}")
        if not 0 <= self.push_window[0] < self.push_window[1]:
            raise ValueError(f"push_window: need 0 <= start < end, got {self.push_window}")
        if not 0 < self.rate_amplitude < 65.0:
            raise ValueError(f"rate_amplitude: must be in (0, 65) kg (the torso's mass), got {self.rate_amplitude}")
        if not 0 < self.survive_fraction <= 1:
            raise ValueError(f"survive_fraction: must be in (0, 1], got {self.survive_fraction}")
        if self.duration is not None and not self.duration > 0:
            raise ValueError(f"duration: must be > 0 s or None, got {self.duration}")


def check_axis(axis: str) -> Axis:
    if axis not in AXES:
        raise ValueError(f"axis: unknown axis {axis!r}; known: {', '.join(AXES)}")
    return AXES[axis]


def _check_level(axis: str, level: float) -> None:
    if axis == "mass_amplitude" and not 0 <= level < 65.0:
        raise ValueError(f"levels: a torso-mass amplitude must be in [0, 65) kg, got {level}")
    if axis == "cutoff" and not level > 0:
        raise ValueError(f"levels: a filter cutoff must be > 0 Hz, got {level}")
    if axis in ("disturbance", "push", "delay", "mass_rate") and level < 0:
        raise ValueError(f"levels: a {axis} level must be >= 0, got {level}")


def run_scenario(axis: str, level: float, run: int, settings: MarginSettings) -> Scenario:
    """The scenario of run ``run`` at one level of one axis."""
    from clients.sim.catalog import get_scenario

    ax = check_axis(axis)
    _check_level(axis, level)
    base = get_scenario(ax.base)
    rng = np.random.default_rng([settings.seed, run])
    dx = np.concatenate([rng.uniform(-settings.q_offset, settings.q_offset, 3),
                         rng.uniform(-settings.dq_offset, settings.dq_offset, 3)])
    phases = rng.uniform(0, 2 * np.pi, 3)
    t_push = float(rng.uniform(*settings.push_window))
    sign = float(rng.choice([-1.0, 1.0]))
    changes: dict = {"name": f"biped3-margin-{axis}", "x0": (np.asarray(base.x0) + dx).tolist(),
                     "description": f"{ax.base} with {axis} = {level:g}, run {run} (seed {settings.seed})"}
    if settings.duration is not None:
        changes["duration"] = settings.duration
    if axis == "disturbance":
        changes["disturbance"] = SinusoidSignal(amplitude=[level], omega=[2 * np.pi], phase=phases.tolist()).model_dump()
    elif axis == "push":
        changes["disturbance"] = {"kind": "none"}
        changes["pushes"] = [PushSpec(t=t_push, impulse=[sign * level, 0.0, 0.0]).model_dump()]
    else:
        amp, om = base.theta.amplitude[0], base.theta.omega[0]
        if axis == "mass_amplitude":
            amp = level
        elif axis == "mass_rate":
            amp, om = settings.rate_amplitude, level
        changes["theta"] = SinusoidSignal(amplitude=[amp], omega=[om], phase=[float(phases[0])]).model_dump()
        if axis == "cutoff":
            changes["actuator"] = ActuatorSpec(lowpass_hz=level).model_dump()
        elif axis == "delay":
            changes["actuator"] = ActuatorSpec(delay_s=level * 1e-3).model_dump()
    return base.with_(**changes)


def run_key(axis: str, level: float, controller: str, seed: int, run: int) -> str:
    return f"{axis}|{level:g}|{controller}|{seed}|{run}"


# -- one run (in a worker process) -------------------------------------------------------
_WORKER: dict = {}


def _init_worker(server: str | None, library: str | None, worst_case_dir: str | None) -> None:
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    _WORKER.clear()
    _WORKER.update(server=server, library=library, worst_case_dir=worst_case_dir)


def _context():
    from clients.sim.context import Context

    if "ctx" not in _WORKER:
        client = None
        if _WORKER.get("server"):
            from clients.client import LibraryClient

            client = LibraryClient(_WORKER["server"])
        wc = _WORKER.get("worst_case_dir")
        _WORKER["ctx"] = Context(client=client, library=_WORKER.get("library"),
                                 worst_case_dir=None if wc is None else Path(wc))
        _WORKER["controllers"] = {}
    return _WORKER["ctx"]


class _TimeMemo(Signal):
    """A signal of t alone (the open-loop worst case), its values kept by the exact time:
    runs share the integrator's time grid, so later runs read what the first computed."""

    def __init__(self, signal: Signal, memo: dict):
        self.signal, self.memo, self.dim = signal, memo, signal.dim

    def value(self, t, x):
        v = self.memo.get(t)
        if v is None:
            v = self.memo[t] = np.array(self.signal.value(t, x), float)
        return v

    def breakpoints(self, t0, t1):
        return self.signal.breakpoints(t0, t1)

    def reset(self):
        self.signal.reset()


def run_one(axis: str, level: float, controller: str, run: int, settings: MarginSettings) -> dict:
    """Simulate one run; the JSON line of the results file.

    The open-loop worst-case w of S3/S4 is the base scenario's (solved from its nominal x0,
    or read from ``worst_case_dir``), played from the run's offset start.
    """
    import time

    from clients.sim.catalog import get_scenario
    from clients.sim.runner import build_controller, build_true_system, simulate

    ctx = _context()
    sc = run_scenario(axis, level, run, settings)
    key = (controller, json.dumps(sc.problem, sort_keys=True), sc.controllers.model_dump_json())
    cache = _WORKER["controllers"]
    if key not in cache:
        cache[key] = build_controller(controller, sc, ctx)
    # the worst case is keyed on x0, so solve it (once) from the base scenario's start
    system = build_true_system(sc.with_(x0=get_scenario(AXES[axis].base).x0), ctx)
    if sc.disturbance.kind == "worst_case":
        memo = _WORKER.setdefault("w_memo", {}).setdefault(AXES[axis].base, {})
        system.disturbance = _TimeMemo(system.disturbance, memo)
    t0 = time.perf_counter()
    rec = simulate(sc, cache[key], ctx, system=system, wall_budget_s=settings.wall_budget_s)
    m = rec.metrics
    return {"key": run_key(axis, level, controller, settings.seed, run), "axis": axis, "level": level,
            "controller": controller, "seed": settings.seed, "run": run,
            "survived": None if m["aborted"] else bool(m["success"]), "reason": m["reason"],
            "t_end": m["t_end"], "max_deviation": m["max_deviation"], "cost": m["cost"],
            "max_abs_u": float(np.max(np.abs(rec.u))) if rec.u.size else 0.0,
            "replans": rec.controller_stats.get("replans", 0), "solve_failures": rec.controller_stats.get("failures", 0),
            "out_of_domain": rec.controller_stats.get("out_of_domain", 0),
            "wall_s": time.perf_counter() - t0}


def _run_task(args) -> dict:
    axis, level, controller, run, settings = args
    try:
        return run_one(axis, level, controller, run, settings)
    except Exception as exc:  # noqa: BLE001 - a crashed run is recorded with its message, not dropped
        return {"key": run_key(axis, level, controller, settings.seed, run), "axis": axis, "level": level,
                "controller": controller, "seed": settings.seed, "run": run, "survived": None,
                "reason": f"error: {type(exc).__name__}: {exc}", "error": True}


# -- the sweep ---------------------------------------------------------------------------
def load_results(path: Path) -> list[dict]:
    """Rows of a results file (a torn last line from an interrupted write is skipped)."""
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


@dataclass
class SweepPlan:
    """What a sweep runs: axes, their levels, controllers and settings."""

    axes: list[str]
    controllers: list[str]
    settings: MarginSettings = field(default_factory=MarginSettings)
    levels: dict[str, list[float]] = field(default_factory=dict)
    stop_when_fallen: bool = True

    def __post_init__(self):
        for a in self.axes:
            check_axis(a)
            for v in self.levels_of(a):
                _check_level(a, v)
        if not self.controllers:
            raise ValueError("controllers: give at least one controller")

    def levels_of(self, axis: str) -> list[float]:
        return list(self.levels.get(axis, AXES[axis].levels))


def sweep(plan: SweepPlan, out: Path, workers: int = 2, server: str | None = None, library: str | None = None,
          worst_case_dir: Path | None = None, progress: bool = True, echo: Callable[[str], None] = print) -> list[dict]:
    """Run every (axis, level, controller, run) of ``plan`` not yet in ``out``; all rows of ``out``.

    Levels run mildest first; with ``stop_when_fallen`` a controller that survived no run
    of a level is not run at the axis's more severe levels (it has fallen).
    """
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp

    from clients.sim.systems import default_registry

    known = default_registry().controllers
    for c in plan.controllers:
        if c not in known:
            raise ValueError(f"controller: unknown controller {c!r}; known: {', '.join(known)}")
        if (c.startswith("library-") or c == "warm-rhc") and (server is None or library is None):
            raise ValueError(f"controller: {c!r} needs a library server (--server URL --library NAME)")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = load_results(out)
    done = {r["key"] for r in rows if not r.get("error")}
    s = plan.settings
    total = sum(len(plan.levels_of(a)) for a in plan.axes) * len(plan.controllers) * s.runs
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="margins", unit="run")
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    wc = None if worst_case_dir is None else str(worst_case_dir)
    if workers > 1:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                   initializer=_init_worker, initargs=(server, library, wc))
        mapper = lambda tasks: pool.map(_run_task, tasks)  # noqa: E731
    else:
        _init_worker(server, library, wc)
        pool = None
        mapper = lambda tasks: map(_run_task, tasks)  # noqa: E731
    try:
        with out.open("a") as fh:
            for axis in plan.axes:
                fallen: set[str] = set()
                for level in plan.levels_of(axis):
                    alive = [c for c in plan.controllers if c not in fallen]
                    tasks = [(axis, level, c, i, s) for c in alive for i in range(s.runs)
                             if run_key(axis, level, c, s.seed, i) not in done]
                    if bar is not None:
                        bar.update(len(plan.controllers) * s.runs - len(tasks))
                        bar.set_postfix_str(f"{axis} {level:g}")
                    for row in mapper(tasks):
                        fh.write(json.dumps(row) + "\n")
                        fh.flush()
                        rows.append(row)
                        if bar is not None:
                            bar.update(1)
                        if row.get("error"):
                            echo(f"run {row['key']} crashed: {row['reason']}")
                    if plan.stop_when_fallen:
                        for c in alive:
                            mine = [r for r in rows if r["axis"] == axis and r["level"] == level and r["controller"] == c
                                    and r["seed"] == s.seed and r["run"] < s.runs]
                            if mine and all(r["survived"] is False for r in mine):
                                fallen.add(c)
    finally:
        if pool is not None:
            pool.shutdown()
        if bar is not None:
            bar.close()
    return rows


def settings_dict(settings: MarginSettings) -> dict:
    return asdict(settings)
