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
from typing import Callable, Iterable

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


# -- summaries ---------------------------------------------------------------------------
def survival(rows: Iterable[dict]) -> dict[tuple[str, str, float], dict]:
    """(axis, controller, level) -> survived, finished and unfinished run counts and the fraction."""
    out: dict[tuple[str, str, float], dict] = {}
    for r in rows:
        if r.get("error"):
            continue  # a crashed run is retried by the next sweep, not counted
        d = out.setdefault((r["axis"], r["controller"], float(r["level"])),
                           {"survived": 0, "finished": 0, "unfinished": 0})
        if r["survived"] is None:
            d["unfinished"] += 1
        else:
            d["finished"] += 1
            d["survived"] += int(r["survived"])
    for d in out.values():
        d["fraction"] = d["survived"] / d["finished"] if d["finished"] else float("nan")
    return out


def _ordered_levels(axis: str, levels: Iterable[float]) -> list[float]:
    """Mildest first: ascending, except the cutoff (a lower cutoff is more severe)."""
    return sorted(set(levels), reverse=axis == "cutoff")


def margins(rows: list[dict], survive_fraction: float = 0.9) -> dict[tuple[str, str], dict]:
    """(axis, controller) -> the margin: the most severe level such that it and every milder
    level run were survived in ≥ ``survive_fraction`` of their finished runs (None if the
    mildest fails), and whether the controller fell within the levels run."""
    surv = survival(rows)
    result = {}
    for axis, c in dict.fromkeys((a, c) for a, c, _ in surv):
        levels = _ordered_levels(axis, (lv for a, cc, lv in surv if a == axis and cc == c))
        margin, fell = None, False
        for lv in levels:
            d = surv[(axis, c, lv)]
            if d["finished"] and d["fraction"] >= survive_fraction:
                margin = lv
            else:
                fell = d["finished"] > 0
                break
        result[(axis, c)] = {"margin": margin, "fell": fell, "levels_run": len(levels)}
    return result


def format_survival_table(rows: list[dict]) -> str:
    """Markdown: one table per axis, survival fraction (survived/finished) per controller and level."""
    surv = survival(rows)
    lines = []
    for axis in [a for a in AXES if any(k[0] == a for k in surv)]:
        ctrls = list(dict.fromkeys(c for a, c, _ in surv if a == axis))
        levels = _ordered_levels(axis, (lv for a, _, lv in surv if a == axis))
        lines += [f"**{axis}** — {AXES[axis].label} (base {AXES[axis].base})", "",
                  "| controller | " + " | ".join(f"{lv:g}" for lv in levels) + " |",
                  "|---|" + "---|" * len(levels)]
        for c in ctrls:
            cells = []
            for lv in levels:
                d = surv.get((axis, c, lv))
                if d is None:
                    cells.append("·")
                    continue
                cell = f"{d['fraction']:.2f} ({d['survived']}/{d['finished']})" if d["finished"] else "n/a"
                cells.append(cell + (f", {d['unfinished']} unfinished" if d["unfinished"] else ""))
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def format_margins(rows: list[dict], survive_fraction: float = 0.9) -> str:
    """Markdown: each controller's margin per axis (≥ survive_fraction survival at every level up to it)."""
    mg = margins(rows, survive_fraction)
    axes = [a for a in AXES if any(k[0] == a for k in mg)]
    ctrls = list(dict.fromkeys(c for _, c in mg))
    lines = ["| controller | " + " | ".join(f"{a} [{AXES[a].label.rsplit('[', 1)[-1]}" for a in axes) + " |",
             "|---|" + "---|" * len(axes)]
    for c in ctrls:
        cells = []
        for a in axes:
            m = mg.get((a, c))
            if m is None:
                cells.append("·")
            elif m["margin"] is None:
                cells.append("< mildest")
            else:
                cells.append(f"{m['margin']:g}" + ("" if m["fell"] else " (did not fall)"))
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_level(rows: list[dict], axis: str, survive_fraction: float = 0.9) -> float | None:
    """The mildest level of ``axis`` where the controllers' verdicts (stable/fails) differ;
    else the mildest where any fails; else the most severe level run."""
    surv = survival(rows)
    levels = _ordered_levels(axis, (lv for a, _, lv in surv if a == axis))
    verdicts = {lv: [d["fraction"] >= survive_fraction for (a, _, l2), d in surv.items()
                     if a == axis and l2 == lv and d["finished"]] for lv in levels}
    for lv in levels:
        if len(set(verdicts[lv])) > 1:
            return lv
    for lv in levels:
        if verdicts[lv] and not all(verdicts[lv]):
            return lv
    return levels[-1] if levels else None


def format_table_6_2(rows: list[dict], chosen: dict[str, float] | None = None, survive_fraction: float = 0.9) -> str:
    """Markdown: Table 6.2's stable/fails per controller and scenario next to ours at one level per axis."""
    surv = survival(rows)
    chosen = dict(chosen or {})
    cols = []
    for s_name, axis in TABLE_AXES.items():
        lv = chosen.get(axis, table_level(rows, axis, survive_fraction))
        if lv is not None:
            cols.append((s_name, axis, lv))
    ctrls = list(dict.fromkeys([c for _, c, _ in surv] + [c for c in THESIS_TABLE_6_2]))
    head = "| controller | " + " | ".join(f"{s} thesis | {s} ours: {a} = {lv:g}" for s, a, lv in cols) + " |"
    lines = [head, "|---|" + "---|---|" * len(cols)]
    for c in ctrls:
        cells = []
        for s_name, axis, lv in cols:
            th = THESIS_TABLE_6_2.get(c, {}).get(s_name)
            cells.append("—" if th is None else ("stable" if th else "FAILS"))
            d = surv.get((axis, c, float(lv)))
            if d is None or not d["finished"]:
                cells.append("not run")
            else:
                ok = d["fraction"] >= survive_fraction
                cells.append(f"{'stable' if ok else 'FAILS'} ({d['survived']}/{d['finished']})")
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_survival(rows: list[dict], path: Path, survive_fraction: float = 0.9) -> Path:
    """Survival fraction against level, one panel per axis, one line per controller."""
    from clients.sim.plots import pyplot

    plt = pyplot()
    surv = survival(rows)
    axes = [a for a in AXES if any(k[0] == a for k in surv)]
    ncol = min(3, len(axes))
    nrow = int(np.ceil(len(axes) / ncol))
    fig, grid = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 2.8 * nrow), squeeze=False)
    for ax, name in zip(grid.ravel(), axes):
        for c in dict.fromkeys(cc for a, cc, _ in surv if a == name):
            pts = sorted((lv, d["fraction"]) for (a, cc, lv), d in surv.items() if a == name and cc == c and d["finished"])
            if pts:
                ax.plot(*zip(*pts), marker="o", ms=3, label=c)
        ax.axhline(survive_fraction, color="0.6", lw=0.8, ls="--")
        if name == "cutoff":
            ax.invert_xaxis()
        ax.set_xlabel(AXES[name].label, fontsize=8)
        ax.set_ylabel("survival", fontsize=8)
        ax.set_ylim(-0.05, 1.05)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if ax.get_lines()[:-1]:  # the 90 % line is not a controller
            ax.legend(fontsize=6)
    for ax in grid.ravel()[len(axes):]:
        ax.set_visible(False)
    fig.suptitle("biped3: fraction of randomised runs that did not fall", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=72)
    plt.close(fig)
    return path


def settings_dict(settings: MarginSettings) -> dict:
    return asdict(settings)
