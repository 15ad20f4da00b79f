"""Grow a library where the closed loop goes (thesis §6.5, adaptive instead of a grid).

Round 0 runs closed-loop rollouts of a scenario family with a cheap controller (LQR or
nominal RHC) and solves the states they visit. Every later round runs the same family
with the library's own RHC in the loop (an in-process index, the server's arithmetic)
and adds the states whose query was out of domain, plus those whose served plan was
poor: its certified worst case above ``quality_ratio`` times a fresh certified solve's,
checked on a sample of the round's queries. Growth stops when a round adds nothing, or
raises the in-domain fraction by less than ``min_gain`` and finds no poor plan, or when
the round budget is used up.

A feedback min–max library (``feedback`` in the problem overrides) has its points,
domain and distance scale in the plant state x; its rounds play it with
:class:`~clients.sim.controllers.FeedbackLibraryRHC`, and the quality check certifies a
served plan from (x, x̄₀), x̄₀ its own nominal start, against a fresh solve from (x, x).

The solving goes through :mod:`offline.precompute.grow` (the precompute coordinator);
this module owns only the rollouts, which need :mod:`clients.sim`.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from clients.sim.signals import Signal


class FamilySettings(BaseModel):
    """The scenario family the rollouts draw from (one base scenario, randomised)."""

    model_config = ConfigDict(extra="forbid")

    scenario: str = Field(description="Base scenario(s) from the catalog, comma separated (plant, timing, "
                          "controllers' problem); rollout i runs the (i mod n)-th. Their library problems must agree.")
    rollouts: int = Field(8, ge=1, le=10000, description="Rollouts per round.")
    duration: float | None = Field(None, gt=0, description="Seconds per rollout (default: the scenario's).")
    x0_spread: float = Field(1.0, ge=0, description="Initial states uniform in centre ± spread·half-width of the "
                             "library domain (0: the scenario's x0).")
    push: float = Field(0.0, ge=0, description="Push size of round 1: a pulse on one disturbance channel at a "
                        "random time, amplitude uniform in [push/2, push]; 0: no pushes.")
    push_growth: float = Field(1.5, ge=1, description="Push size factor per round (pushes of growing size).")
    push_duration: float = Field(0.1, gt=0, description="Pulse length in seconds.")
    sine_amplitude: float = Field(0.0, ge=0, description="Largest amplitude of a sinusoidal disturbance per "
                                  "channel (uniform in [0, it], random phase); 0: none.")
    sine_omega: float = Field(6.283185307179586, gt=0, description="Its angular frequency in rad/s.")
    mass_offset: float = Field(0.0, ge=0, description="True θ constant, uniform in ±this (θ's nominal value "
                               "plus the offset); 0: nominal.")
    seed_controller: Literal["lqr", "nominal-rhc"] = Field("lqr", description="Controller of round 0.")
    method: Literal["nearest", "idw", "tangent"] | None = Field(None, description="Blend of the library RHC "
                                                                 "(index default if None).")
    robust: bool = Field(False, description="The library's problem is the scenarios' online robust RHC problem "
                         "(controllers.robust_problem on top of their problem) instead of their controllers' one.")
    around_scenario: bool = Field(False, description="Perturb each scenario instead of replacing it: its own "
                                  "w(t) and θ(t) act, the sine and push add to w and the mass offset to θ, the "
                                  "initial state is its x0 ± spread·half-width, and the first rollout of each "
                                  "scenario is the scenario itself.")

    def scenario_names(self) -> list[str]:
        names = [n.strip() for n in self.scenario.split(",") if n.strip()]
        if not names:
            raise ValueError(f"scenario: expected one or more scenario names, got {self.scenario!r}")
        return names


class PushSine(Signal):
    """offset + a·sin(ω t + φ) per channel plus a rectangular pulse on one channel."""

    def __init__(self, amp, omega, phase, channel: int, push: float, t0: float, length: float):
        self.a, self.om, self.ph = np.asarray(amp, float), float(omega), np.asarray(phase, float)
        self.dim = self.a.size
        self.channel, self.push, self.t0, self.t1 = int(channel), float(push), float(t0), float(t0 + length)

    def value(self, t, x):
        v = self.a * np.sin(self.om * t + self.ph)
        if self.push and self.t0 <= t < self.t1:
            v = v.copy()
            v[self.channel] += self.push
        return v

    def breakpoints(self, t0, t1):
        return [b for b in (self.t0, self.t1) if self.push and t0 < b < t1]


class SumSignal(Signal):
    """The sum of two signals of the same dimension (a scenario's own w(t) plus a family's push)."""

    def __init__(self, a: Signal, b: Signal):
        if a.dim != b.dim:
            raise ValueError(f"signals: dimensions differ ({a.dim} and {b.dim})")
        self.a, self.b, self.dim = a, b, a.dim

    def value(self, t, x):
        return np.asarray(self.a.value(t, x), float) + np.asarray(self.b.value(t, x), float)

    def breakpoints(self, t0, t1):
        return sorted(set(self.a.breakpoints(t0, t1)) | set(self.b.breakpoints(t0, t1)))

    def reset(self):
        self.a.reset()
        self.b.reset()


@dataclass
class Draw:
    """One member of the family: its initial state, disturbance and true θ."""

    x0: np.ndarray
    w: PushSine
    theta: np.ndarray


def draw(family: FamilySettings, problem, low, high, base_x0, duration: float, round_no: int, i: int,
         seed: int) -> Draw:
    """Rollout ``i`` of round ``round_no``: the same draw in every round (so that rounds
    compare) except for the push, whose size grows by ``push_growth`` per round. The
    initial state is centred on the domain's centre, or on ``base_x0`` with ``around_scenario``."""
    rng = np.random.default_rng([seed, i])
    mid, half = (low + high) / 2, (high - low) / 2
    centre = np.asarray(base_x0, float) if family.around_scenario else mid
    x0 = np.asarray(base_x0, float) if family.x0_spread == 0 else centre + half * family.x0_spread * rng.uniform(-1, 1, mid.size)
    nw = problem.nw
    amp = rng.uniform(0, family.sine_amplitude, nw) if family.sine_amplitude else np.zeros(nw)
    phase = rng.uniform(0, 2 * np.pi, nw)
    size = family.push * family.push_growth ** max(round_no - 1, 0)
    push = size * rng.uniform(0.5, 1.0) * rng.choice([-1.0, 1.0]) if family.push else 0.0
    w = PushSine(amp, family.sine_omega, phase, int(rng.integers(nw)), push, rng.uniform(0, duration / 2), family.push_duration)
    th = problem.theta_nominal + (rng.uniform(-family.mass_offset, family.mass_offset, problem.ntheta)
                                  if family.mass_offset else 0.0)
    return Draw(x0=x0, w=w, theta=np.atleast_1d(np.asarray(th, float)))


class RecordingIndexClient:
    """The library client's ``query`` answered by an in-process :class:`server.index.LibraryIndex`;
    every query's state, in-domain flag and plan (times, controls, states) are kept."""

    def __init__(self, index) -> None:
        self.index = index
        self.queries: list[tuple[np.ndarray, bool, np.ndarray, np.ndarray, np.ndarray]] = []

    def query(self, library, state, k=None, method=None):
        from clients.client import QueryResult

        r = self.index.query(np.asarray(state, float), k=k, method=method)
        self.queries.append((np.array(state, float), bool(r.in_domain), np.array(r.plan_t), np.array(r.plan_u),
                             np.array(r.plan_x)))
        return QueryResult.model_validate(r.to_dict())

    def close(self) -> None:
        pass


@dataclass
class RoundResult:
    """What a round saw: visited states, rollouts that failed their success test, queries (library rounds)."""

    visited: list = field(default_factory=list)
    unsuccessful: int = 0  # rollouts that failed the scenario's success test
    queries: list = field(default_factory=list)


def run_rollouts(family: FamilySettings, scenario, ctx, problem, low, high, round_no: int, seed: int,
                 index=None, progress: bool = True) -> RoundResult:
    """The round's rollouts: the seed controller (``index`` None) or the library RHC.
    ``scenario`` is one scenario or a list; rollout i runs the (i mod n)-th."""
    from tqdm import tqdm

    from clients.sim.controllers import library_controller
    from clients.sim.runner import build_controller, build_true_system, simulate
    from clients.sim.signals import ConstantSignal

    scenarios = list(scenario) if isinstance(scenario, (list, tuple)) else [scenario]
    out = RoundResult()
    for i in tqdm(range(family.rollouts), desc=f"round {round_no} rollouts", unit="run", disable=not progress,
                  file=sys.stderr, dynamic_ncols=True):
        base = scenarios[i % len(scenarios)]
        duration = family.duration or base.duration
        every = max(1, int(round(base.replan_period / base.control_period)))
        d = draw(family, problem, low, high, base.x0, duration, round_no, i, seed)
        if family.around_scenario:
            exact = i < len(scenarios)  # the scenario itself, unperturbed
            # the scenario's own signals, an open-loop worst case included, are those from its own x0
            system = build_true_system(base.with_(duration=duration), ctx)
            sc = base.with_(duration=duration) if exact else base.with_(x0=d.x0.tolist(), duration=duration)
            if not exact:
                system.disturbance = SumSignal(system.disturbance, d.w)
                offset = d.theta - np.atleast_1d(np.asarray(problem.theta_nominal, float))
                if np.any(offset):
                    system.theta = SumSignal(system.theta, ConstantSignal(value=offset.tolist()).build(offset.size))
        else:
            sc = base.with_(x0=d.x0.tolist(), duration=duration, theta=ConstantSignal(value=d.theta.tolist()).model_dump())
            system = build_true_system(sc, ctx)
            system.disturbance = d.w
        if index is None:
            ctrl = build_controller(family.seed_controller, sc, ctx)
        else:
            client = RecordingIndexClient(index)
            ctrl = library_controller(client, "grow", index.info.config, problem.nu, sc.replan_period,
                                      method=family.method, control_period=sc.control_period)
        rec = simulate(sc, ctrl, ctx, system=system)
        out.unsuccessful += not rec.metrics["success"]
        out.visited.extend(rec.x[::every])
        if index is not None:
            out.queries.extend(client.queries)
    return out


def library_problem(family: FamilySettings, scenarios, ctx, overrides: dict | None):
    """The library's problem: the scenarios' controllers' (or, ``robust``, online robust RHC's)
    problem with ``overrides`` on top; :class:`SpecError` naming the fields where the
    scenarios' problems differ."""
    from clients.sim.library import problem_differences
    from offline.problem import SpecError
    from offline.systems import get_system

    def of(sc):
        if not overrides:
            return ctx.problem(sc, robust=family.robust)
        rob = sc.controllers.robust_problem if family.robust else {}
        return get_system(sc.system).problem("single", **{**sc.problem, **rob, **overrides})

    problems = [of(sc) for sc in scenarios]
    first = problems[0]
    for sc, pr in zip(scenarios[1:], problems[1:]):
        diff = problem_differences({"problem": json.loads(first.spec.canonical_json())}, pr.spec)
        if diff:
            raise SpecError(f"scenario: {sc.name}'s library problem differs from {scenarios[0].name}'s; differing "
                            "fields (library = the first):\n  " + "\n  ".join(diff))
    return first


def _quality(check, result: RoundResult, sample: int, rng, nearest) -> list[dict]:
    """Quality checks of ``sample`` in-domain queries, each served plan certified as it was
    played (a feedback plan around its own nominal path, :meth:`QualityCheck.served_state`)."""
    inside = [q for q in result.queries if q[1]]
    if not inside or not sample:
        return []
    pick = rng.choice(len(inside), size=min(sample, len(inside)), replace=False)
    out = []
    for j in pick:
        x, _, t, u, plan_x = inside[j]
        out.append(check.ratio(x, t, u, plan_x, warm=nearest(x)))
    return out


def grow(family: FamilySettings, settings, problem_spec_overrides: dict | None, solver_spec, *,
         progress: bool = True, echo=print, worst_case_dir: str | Path | None = None) -> list[dict]:
    """Run the rounds (resuming finished ones from the grow directory); returns their summaries.

    ``worst_case_dir`` holds the scenarios' stored open-loop worst-case signals
    (:func:`clients.sim.runner.worst_case_solution`); None solves them in memory.
    """
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from library_db import SERVED_STATUSES, get_trajectory, init_db, load_library, make_engine
    from offline.precompute import grow as og
    from offline.precompute.neighbours import solution_from_record
    from server.index import LibraryIndex

    scenarios = [get_scenario(n) for n in family.scenario_names()]
    ctx = Context(worst_case_dir=None if worst_case_dir is None else Path(worst_case_dir))
    problem = library_problem(family, scenarios, ctx, problem_spec_overrides)
    spec = problem.spec
    # a feedback library's points, domain and scale are of the plant state x (stored as (x, x))
    plant = getattr(problem, "plant", None) or problem
    n = plant.nominal.nx
    low = plant.domain_low if settings.low is None else np.asarray(settings.low, float)
    high = plant.domain_high if settings.high is None else np.asarray(settings.high, float)
    scale = og.scale_of(settings, low, high)
    pinned = settings.model_dump(exclude={"rounds", "workers"} | ({"sensitivity"} if settings.sensitivity else set()))
    og.check_run(settings, {"grow": pinned, "family": family.model_dump(),
                            "solver": solver_spec.canonical(), "problem": dict(problem_spec_overrides or {})})
    check = None
    summaries: list[dict] = []
    prev_in = None
    for r in range(settings.rounds):
        pts, done = og.read_round(settings, r)
        if done is not None:
            summaries.append(done)
            echo(_line(done) + "  (done before)")
            prev_in = done.get("in_domain", prev_in)
            if done.get("stop"):
                break
            continue
        t0 = time.perf_counter()
        engine = init_db(make_engine(settings.db))
        try:
            try:
                lib = load_library(engine, settings.name, statuses=SERVED_STATUSES)
            except LookupError:
                lib = None
        finally:
            engine.dispose()
        stored = lib.x0[:, :n] if lib is not None and lib.x0.size else np.zeros((0, low.size))
        index = None
        if r > 0 and lib is not None and lib.ids.size:
            index = LibraryIndex.from_library(lib)
        result = run_rollouts(family, scenarios, ctx, plant, low, high, r, settings.seed, index, progress)
        visited = np.asarray(result.visited, float).reshape(-1, low.size)
        quality: list[dict] = []
        if index is not None:
            xs = np.asarray([q[0] for q in result.queries]).reshape(-1, low.size)
            inside = np.asarray([q[1] for q in result.queries], bool)
            candidates = xs[~inside]
            if settings.quality_sample:
                if check is None:
                    check = og.QualityCheck(problem, solver_spec)
                def nearest(x):  # the nearest stored plan: where a failed fresh solve continues from
                    j = int(np.argmin(np.linalg.norm((stored - x) / scale, axis=1)))
                    eng = make_engine(settings.db)
                    try:
                        return solution_from_record(get_trajectory(eng, settings.name, int(lib.ids[j])), solver_spec.kind)
                    finally:
                        eng.dispose()
                quality = _quality(check, result, settings.quality_sample, np.random.default_rng([settings.seed, r, 99]),
                                   nearest)
            poor = np.asarray([q["x0"] for q in quality if np.isfinite(q["ratio"]) and q["ratio"] > settings.quality_ratio])
            in_frac = float(inside.mean()) if inside.size else float("nan")
        else:
            candidates, poor, in_frac = visited, np.zeros((0, low.size)), float("nan")
        boxed = og.in_box(candidates, low, high)
        if pts is None:
            new = og.novel_points(candidates[boxed], stored, scale, settings.min_distance, settings.max_points,
                                  order=settings.pick)
            if len(poor):  # a poor plan's state is added even close to a stored one
                near = og.novel_points(poor, np.vstack([stored, new]), scale, settings.min_distance / 10)
                new = np.vstack([new, near])
            pts = new
            og.write_round(settings, r, pts)
        report = og.solve_points(spec, solver_spec, settings, pts, r, progress=progress, low=low, high=high) if len(pts) else None
        ratios = [q["ratio"] for q in quality if np.isfinite(q["ratio"])]
        gain = float("nan") if prev_in is None or not np.isfinite(in_frac) else in_frac - prev_in
        stop = len(pts) == 0 or (np.isfinite(gain) and gain < settings.min_gain and len(poor) == 0)
        summary = {
            "round": r, "controller": family.seed_controller if index is None else "library-rhc",
            "library_points_before": int(stored.shape[0]), "rollouts": family.rollouts, "unsuccessful": result.unsuccessful,
            "queries": len(result.queries), "in_domain": in_frac, "outside_box": int((~boxed).sum()),
            "candidates": int(len(candidates)), "added": int(len(pts)),
            "done": 0 if report is None else report.done, "failed": 0 if report is None else report.failed,
            "quality": {"checked": len(quality), "valid": len(ratios), "poor": int(len(poor)),
                        "median_ratio": float(np.median(ratios)) if ratios else float("nan"),
                        "max_ratio": float(np.max(ratios)) if ratios else float("nan"), "checks": quality},
            "precompute": None if report is None else report.summary(), "time_s": time.perf_counter() - t0,
            "stop": bool(stop and r > 0),
        }
        og.write_summary(settings, r, summary)
        summaries.append(summary)
        echo(_line(summary))
        if np.isfinite(in_frac):
            prev_in = in_frac
        if summary["stop"]:
            echo(f"stopped after round {r}: " + ("no new points" if len(pts) == 0 else
                 f"in-domain fraction gained {gain:.3f} < min_gain {settings.min_gain:g} and no poor plan"))
            break
    return summaries


def _line(s: dict) -> str:
    q = s["quality"]
    qual = f"quality median {q['median_ratio']:.3f} max {q['max_ratio']:.3f} ({q['poor']} poor of {q['valid']})" if q["valid"] else "quality n/a"
    ind = "n/a" if not np.isfinite(s["in_domain"]) else f"{s['in_domain']:.3f}"
    return (f"round {s['round']} [{s['controller']}]: {s['added']} points added ({s['done']} done, {s['failed']} failed) "
            f"to {s['library_points_before']}; in-domain {ind} of {s['queries']} queries; {s['unsuccessful']}/{s['rollouts']} "
            f"rollouts failed the success test; {s['outside_box']} visited states outside the domain box; {qual}; {s['time_s']:.1f} s")


__all__ = ["FamilySettings", "PushSine", "SumSignal", "draw", "library_problem", "RecordingIndexClient", "run_rollouts", "grow"]
