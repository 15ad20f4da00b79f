"""A precompute described by a run file (TOML) and command-line flags; flags win.

A run file (every key optional)::

    name = "toy2d-demo"
    db = "lib.sqlite"
    grid = "tensor:11"
    workers = 2
    backend = "local"          # or "dask" (+ scheduler = "tcp://host:8786")
    # low = [-1.5, -1.5]       # domain override
    # high = [1.5, 1.5]
    # point_cpu_budget_s = 300 # CPU seconds per point; an unsolved point is then stored failed

    [problem]                  # system + variant + any ProblemSpec field override
    system = "toy2d"
    variant = "single"
    nodes = 20

    [solver]                   # name + any option of that solver
    name = "exchange"
    max_iter = 200

With neither a system nor a solver given, an existing library is continued with its
stored config and domain.
"""

from __future__ import annotations

from pathlib import Path

RUN_KEYS = frozenset({
    "name", "db", "grid", "low", "high", "seed", "workers", "backend", "scheduler", "warm_start", "sensitivity",
    "retry_failed", "batch_size", "commit_interval_s", "in_flight_per_worker", "limit", "point_cpu_budget_s",
    "state_scale",
})


def load_run_file(path: Path) -> dict:
    """Read a run TOML; unknown top-level keys are refused by name."""
    import tomllib

    from offline.problem import SpecError

    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SpecError(f"config: file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"config: {path}: {exc}") from None
    unknown = set(data) - RUN_KEYS - {"problem", "solver"}
    if unknown:
        raise SpecError(f"config: unknown key {sorted(unknown)[0]!r} in {path}; allowed: problem, solver, {', '.join(sorted(RUN_KEYS))}")
    return data


def resolve(run: dict, flags: dict, problem_flags: dict, solver_flag: str | None, resume: bool):
    """Merge file and flags into ``(ProblemSpec, solver spec, PrecomputeSettings)``.

    ``flags`` and ``problem_flags`` hold ``None`` for flags not given; a solver named by
    flag drops the file's options of another solver.
    """
    from library_db import NotFound, init_db, load_library, make_engine
    from offline.precompute.settings import PrecomputeSettings
    from offline.problem import ProblemSpec, SpecError
    from offline.solvers import make_solver, solver_from_dict
    from offline.systems import get_system

    settings = {k: v for k, v in run.items() if k in RUN_KEYS}
    settings.update({k: v for k, v in flags.items() if v is not None})
    problem = dict(run.get("problem", {}))
    problem.update({k: v for k, v in problem_flags.items() if v is not None})
    solver = dict(run.get("solver", {}))
    if solver_flag:
        if solver.get("name", solver_flag) != solver_flag:
            solver = {}  # options of another solver do not carry over
        solver["name"] = solver_flag
    for need in ("name", "db"):
        if not settings.get(need):
            raise SpecError(f"{need}: missing; give --{need} or put {need} = … in the run file")

    stored = None
    if resume or "system" not in problem or "name" not in solver:
        engine = init_db(make_engine(settings["db"]))
        try:
            stored = load_library(engine, settings["name"])
        except NotFound:
            if resume:
                raise SpecError(f"name: --resume given but library {settings['name']!r} is not in {settings['db']}") from None
        finally:
            engine.dispose()
    if stored is not None and "system" not in problem and "name" not in solver:
        spec = ProblemSpec.model_validate(stored.config["problem"])
        solver_spec = solver_from_dict(stored.config["solver"])
        settings.setdefault("low", stored.domain_low.tolist())
        settings.setdefault("high", stored.domain_high.tolist())
    else:
        if "system" not in problem:
            raise SpecError("system: missing; give --system or [problem] system = … in the run file")
        if "name" not in solver:
            raise SpecError("solver: missing; give --solver (nominal, mcp, exchange) or [solver] name = …")
        system = get_system(problem.pop("system"))
        variant = problem.pop("variant", "single")
        spec = system.spec(variant, **problem)
        solver_spec = make_solver(solver.pop("name"), **solver)
    if not settings.get("grid"):
        if stored is None:
            raise SpecError("grid: missing; give --grid (e.g. tensor:11, sobol:256, points:x0.csv)")
        settings["grid"] = None
    try:
        return spec, solver_spec, PrecomputeSettings(**settings)
    except Exception as exc:  # pydantic ValidationError → SpecError naming the field
        from pydantic import ValidationError

        if isinstance(exc, ValidationError):
            err = exc.errors()[0]
            raise SpecError(f"{'.'.join(map(str, err['loc']))}: {err['msg']}") from None
        raise


def precompute_from_options(
    config: Path | None, flags: dict, problem_flags: dict, solver_flag: str | None, *, resume: bool = False, progress: bool = True
):
    """Run the precompute a run file plus flags describe; returns its :class:`PrecomputeReport`.

    Raises :class:`offline.problem.SpecError` for bad input and
    :class:`library_db.write.ConfigMismatch` for a name taken by another config.
    """
    from offline.precompute.coordinator import run_precompute

    run = load_run_file(config) if config else {}
    spec, solver_spec, settings = resolve(run, flags, problem_flags, solver_flag, resume)
    return run_precompute(spec, solver_spec, settings, progress=progress)


__all__ = ["RUN_KEYS", "load_run_file", "resolve", "precompute_from_options"]
