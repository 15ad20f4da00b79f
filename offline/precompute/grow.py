"""The offline half of growing a library where the closed loop goes (thesis §6.5).

A grow round hands this module candidate states (visited by closed-loop rollouts, which
live in ``clients``); it keeps the ones that are new, queues them as explicit points of
the library and solves them through :func:`~offline.precompute.coordinator.run_precompute`,
so storage, resume, retries and failures behave as in ``rtlib precompute``. It also
measures a served plan's quality: its certified worst case against a fresh certified
solve's from the same state.

Every round's points are written to the grow directory before they are solved
(``round-K.npy``) and its summary after (``round-K.json``): a killed run resumes the
round it was in with the same points, and finished rounds are not run again.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import numpy as np

from pydantic import BaseModel, ConfigDict, Field

from library_db.models import SERVED_STATUSES
from library_db.scale import state_scale

from offline.precompute.coordinator import run_precompute
from offline.precompute.settings import PrecomputeReport, PrecomputeSettings
from offline.problem import ProblemSpec, SpecError


class GrowSettings(BaseModel):
    """How a library grows: rounds, how close a new point may be to a stored one, quality checks."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, description="Library name (created on the first round, extended after).")
    db: str = Field(min_length=1, description="SQLAlchemy URL or SQLite file path.")
    directory: str | None = Field(None, description="Where the rounds' points and summaries are kept; "
                                  "default: '<db file>.grow/<name>' next to a SQLite file (required for other URLs).")
    rounds: int = Field(4, ge=1, le=100, description="Round budget (round 0 seeds with the cheap controller).")
    low: list[float] | None = Field(None, description="Library domain lower corner (default: the system's); "
                                    "visited states outside it are counted, not solved.")
    high: list[float] | None = Field(None, description="Library domain upper corner (default: the system's).")
    state_scale: list[float] | None = Field(
        None, description="Per-state distance scale of the library (an angle and a rate in comparable units); "
        "recorded in the library and used by the server's index. Default: the domain's half-widths.")
    min_distance: float = Field(0.25, gt=0, description="A candidate closer than this (scaled units) to a stored "
                                "or already chosen point is not added.")
    max_points: int = Field(64, ge=1, description="At most this many new points per round.")
    pick: Literal["first", "farthest"] = Field("first", description="Which candidates a round keeps under "
                                               "max_points: the first visited, or farthest-point sampling.")
    quality_sample: int = Field(4, ge=0, description="Served plans checked per round against a fresh solve.")
    quality_ratio: float = Field(1.05, gt=1, description="A served plan is poor when its certified worst case "
                                 "exceeds this times a fresh solve's.")
    min_gain: float = Field(0.01, ge=0, description="Stop when a round raises the in-domain fraction by less than "
                            "this and finds no poor plan.")
    workers: int = Field(1, ge=1, le=1024, description="Precompute worker processes.")
    seed: int = Field(0, description="Seed of the rollouts' random scenario family.")
    sensitivity: bool = Field(True, description="Store each point's KKT sensitivity d u*/d x0 (what 'tangent' "
                              "serves with); without it the library serves idw and nearest.")

    def grow_dir(self) -> Path:
        if self.directory:
            return Path(self.directory)
        db = self.db.removeprefix("sqlite:///")
        if "://" in db:
            raise SpecError(f"directory: needed for a non-SQLite db ({self.db!r}); give --directory")
        return Path(f"{db}.grow") / self.name


def scale_of(settings: GrowSettings, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The library's distance scale: ``state_scale`` or the domain's half-widths."""
    try:
        return state_scale(low, high, settings.state_scale)
    except ValueError as exc:
        raise SpecError(str(exc)) from None


def novel_points(candidates, stored, scale, min_distance: float, limit: int | None = None,
                 order: str = "first") -> np.ndarray:
    """Candidates farther than ``min_distance`` in ``x / scale`` units from every stored point
    and every candidate kept before them; at most ``limit``.

    ``order="first"`` keeps them in the candidates' order; ``"farthest"`` keeps, each time,
    the candidate farthest from everything stored or kept (greedy farthest-point sampling),
    so a ``limit`` spreads the points over the candidates instead of taking the first ones.
    """
    if order not in ("first", "farthest"):
        raise SpecError(f"pick: must be one of first, farthest; got {order!r}")
    cand = np.asarray(candidates, float).reshape(-1, len(scale))
    ref = np.asarray(stored, float).reshape(-1, len(scale)) / scale
    if order == "farthest":
        z = cand / scale
        gap = np.full(len(z), np.inf)
        for r in ref:
            gap = np.minimum(gap, np.linalg.norm(z - r, axis=1))
        picked: list[int] = []
        while len(z) and (limit is None or len(picked) < limit):
            j = int(np.argmax(gap))
            if not gap[j] > min_distance:
                break
            picked.append(j)
            gap = np.minimum(gap, np.linalg.norm(z - z[j], axis=1))
        return cand[picked].reshape(-1, len(scale))
    kept: list[np.ndarray] = []
    for x in cand:
        z = x / scale
        if ref.size and np.min(np.linalg.norm(ref - z, axis=1)) <= min_distance:
            continue
        if kept and np.min(np.linalg.norm(np.asarray(kept) / scale - z, axis=1)) <= min_distance:
            continue
        kept.append(x)
        if limit is not None and len(kept) >= limit:
            break
    return np.asarray(kept).reshape(-1, len(scale))


def in_box(x, low, high) -> np.ndarray:
    """Which rows of ``x`` lie in the box [low, high]."""
    x = np.asarray(x, float)
    return np.all((x >= low) & (x <= high), axis=1)


def solve_points(problem_spec: ProblemSpec, solver_spec, settings: GrowSettings, points: np.ndarray, round_no: int,
                 *, progress: bool = True, low=None, high=None) -> PrecomputeReport:
    """Queue ``points`` (already in the grow directory as ``round-K.npy``) in the library and
    solve what is not done (the precompute coordinator; an existing point keeps its job)."""
    path = settings.grow_dir() / f"round-{round_no}.npy"
    if not path.exists():
        raise FileNotFoundError(f"round {round_no}: {path} is not written yet (write_round first)")
    pre = PrecomputeSettings(name=settings.name, db=settings.db, grid=f"points:{path}" if len(points) else None,
                             low=None if low is None else list(map(float, low)),
                             high=None if high is None else list(map(float, high)),
                             workers=settings.workers, sensitivity=settings.sensitivity, seed=settings.seed,
                             state_scale=settings.state_scale)
    return run_precompute(problem_spec, solver_spec, pre, progress=progress)


def write_round(settings: GrowSettings, round_no: int, points: np.ndarray) -> Path:
    """Fix a round's points before solving them (a resumed round reads them back)."""
    d = settings.grow_dir()
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"round-{round_no}.npy"
    np.save(path, np.asarray(points, float))
    return path


def read_round(settings: GrowSettings, round_no: int) -> tuple[np.ndarray | None, dict | None]:
    """A round's fixed points and summary (None where not written yet)."""
    d = settings.grow_dir()
    pts = np.load(d / f"round-{round_no}.npy") if (d / f"round-{round_no}.npy").exists() else None
    js = d / f"round-{round_no}.json"
    return pts, (json.loads(js.read_text()) if js.exists() else None)


def check_run(settings: GrowSettings, record: dict) -> None:
    """Pin a grow run's settings in its directory (``grow.json``); a resumed run with other
    settings raises :class:`SpecError` naming the differing fields. The round budget and
    the worker count may change between runs."""
    d = settings.grow_dir()
    d.mkdir(parents=True, exist_ok=True)
    path = d / "grow.json"
    record = json.loads(json.dumps(record, default=float))
    if not path.exists():
        path.write_text(json.dumps(record, indent=1, sort_keys=True))
        return
    stored = json.loads(path.read_text())
    diff = [f"{part}.{k}: stored {stored.get(part, {}).get(k)!r}, requested {v.get(k)!r}"
            for part, v in record.items() for k in sorted(set(v) | set(stored.get(part, {})))
            if stored.get(part, {}).get(k) != v.get(k)]
    if diff:
        raise SpecError(f"grow run {settings.name!r} in {d} was started with other settings; differing fields:\n  "
                        + "\n  ".join(diff) + "\nUse another --name or --directory, or the stored settings.")


def write_summary(settings: GrowSettings, round_no: int, summary: dict) -> None:
    (settings.grow_dir() / f"round-{round_no}.json").write_text(json.dumps(summary, indent=1, default=float))


class QualityCheck:
    """Served plan against a fresh solve, both certified with the library solver's certificate.

    ``ratio(x, t, u, plan_x)`` = worst case of the served plan ``(t, u)`` played from the
    plant state ``x`` over the worst case of a fresh certified solve from ``x`` (the fresh
    solve cold, else from ``warm``); NaN when the fresh solve fails or is not certified.

    On a feedback problem (:mod:`offline.models.feedback`) the two start from different
    augmented states: the fresh plan from (x, x), the served plan from (x, x̄₀) with x̄₀ its
    own nominal start (:meth:`served_state`), so what is certified is the policy the
    library controller plays, u = v + K(x − x̄), x̄ the served plan's nominal path.
    """

    def __init__(self, problem, solver_spec) -> None:
        from offline.certify import best_response_for

        self.problem = problem
        self.solver = solver_spec.model_copy(update={"certify": True}).build(problem)
        self.br = best_response_for(problem, **solver_spec.certificate())

    def fresh_state(self, x) -> np.ndarray:
        """The initial state a fresh solve from plant state ``x`` starts at ((x, x) on a feedback problem)."""
        lift = getattr(self.problem, "lift_state", None)
        return np.asarray(x, float) if lift is None else lift(x)

    def served_state(self, x, plan_x=None) -> np.ndarray:
        """The initial state a served plan is certified from at plant state ``x``: ``x`` on an
        open-loop problem; on a feedback problem (x, x̄₀), x̄₀ the nominal half of the
        served state plan's first row ``plan_x[0]`` (required there)."""
        played = getattr(self.problem, "played_state", None)
        if played is None:
            return np.asarray(x, float)
        if plan_x is None:
            raise ValueError("plan_x: a feedback problem's served plan is played around its own nominal path; "
                             "give the served state plan (its first row holds x̄₀)")
        return played(x, np.asarray(plan_x, float)[0])

    def served(self, x, t, u, plan_x=None):
        """The certificate's best response (:class:`offline.certify.BestResponseResult`) to the
        served plan played from plant state ``x``."""
        return self.br.solve(self.served_state(x, plan_x), np.asarray(t, float), np.asarray(u, float))

    def served_worst_case(self, x, t, u, plan_x=None) -> float:
        return float(self.served(x, t, u, plan_x).cost)

    def fresh(self, x, warm=None):
        """A fresh certified solve from plant state ``x``."""
        from offline.solvers.continuation import solve_by_continuation

        z0 = self.fresh_state(x)
        sol = self.solver.solve(z0)
        if not sol.success and warm is not None:
            sol = solve_by_continuation(self.solver, z0, warm)
        return sol

    @staticmethod
    def reference(sol) -> float:
        """The fresh solve's worst case, or NaN when it failed or is ``not_certified`` (its
        claim and its certificate disagree, so it is no reference for the served plan)."""
        return float(sol.worst_case_cost) if sol.status in SERVED_STATUSES else float("nan")

    def ratio(self, x, t, u, plan_x=None, warm=None) -> dict:
        served = self.served_worst_case(x, t, u, plan_x)
        sol = self.fresh(x, warm)
        fresh = self.reference(sol)
        return {"x0": np.asarray(x, float).tolist(), "served_worst_case": served, "fresh_worst_case": fresh,
                "fresh_status": sol.status, "ratio": served / fresh if np.isfinite(fresh) and fresh > 0 else float("nan")}


__all__ = ["GrowSettings", "scale_of", "novel_points", "in_box", "solve_points", "write_round", "read_round",
           "write_summary", "check_run", "QualityCheck"]
