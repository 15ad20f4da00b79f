"""``rtlib demo``: the whole pipeline on toy2d in one command.

1. build (or reuse) a small toy2d library in ``<out>/library.db`` with the real
   precompute (process pool);
2. start the real server on a free loopback port and wait for ``/health``;
3. run the toy2d scenarios (thesis Fig. 4.2: optimal and sinusoidal disturbance)
   with LQR, online robust RHC and library RHC over HTTP;
4. print one table, write JSON records and PNG plots into ``<out>/``, stop the server.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from clients.client import LibraryClient
from clients.sim.experiment import Row, format_table, match_library, run_controllers, save_summary
from clients.sim.library import build_library
from clients.sim.catalog import get_scenario
from clients.sim.context import Context
from clients.sim.serverproc import ServerProcess


@dataclass(frozen=True)
class DemoConfig:
    """Numbers of one demo run (``full`` and ``smoke`` presets below)."""

    library: str
    grid: str
    solver: str
    solver_options: dict
    problem: dict
    workers: int
    duration: float
    scenarios: tuple[str, ...] = ("toy2d-optimal-w", "toy2d-sine-w")
    controllers: tuple[str, ...] = ("lqr", "robust-rhc", "library-rhc")
    low: list[float] | None = None  # library domain (None: the system's)
    high: list[float] | None = None
    x0: list[float] | None = None  # scenario initial state override (None: the scenario's)
    sensitivity: bool = False  # store ∂u/∂x₀ (enables the server's tangent blend)


# Exchange settings for both the library and the online baseline: a 1 % certified gap,
# at most 3 rounds and one RK4 step per fine-grid piece keep an online toy2d solve short
# enough for closed loop. Exchange always ends with its full multi-start best response, so
# every stored trajectory still carries its certificate (or says not_certified).
_EXCHANGE = {"max_rounds": 3, "substeps": 1, "gap_tol": 1e-2}

FULL = DemoConfig(
    library="toy2d-demo", grid="tensor:11", solver="exchange", solver_options=_EXCHANGE, problem={"nodes": 12},
    workers=2, duration=10.0,
)
SMOKE = DemoConfig(
    library="toy2d-demo-smoke", grid="tensor:3", solver="exchange", solver_options=_EXCHANGE,
    problem={"nodes": 6}, workers=2, duration=0.3, low=[-0.5, -0.5], high=[0.5, 0.5], x0=[0.3, 0.3],
)


def run_demo(out: Path = Path("demo"), smoke: bool = False, duration: float | None = None,
             controllers: list[str] | None = None, workers: int | None = None, echo=print) -> list[Row]:
    cfg = SMOKE if smoke else FULL
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    db = out / "library.db"
    t0 = time.perf_counter()
    echo(f"[1/4] library {cfg.library!r} in {db} (grid {cfg.grid}, solver {cfg.solver}, {workers or cfg.workers} workers)")
    report = build_library(db, cfg.library, solver=cfg.solver, solver_options=cfg.solver_options,
                           problem=cfg.problem, grid=cfg.grid, workers=workers or cfg.workers, low=cfg.low,
                           high=cfg.high, sensitivity=cfg.sensitivity, progress=not smoke)
    echo("      " + report.summary())
    echo("[2/4] starting the server on 127.0.0.1 …")
    rows: list[Row] = []
    with ServerProcess(db, log=out / "server.log", settings={"reload_interval_s": 0}) as srv:
        echo(f"      {srv.url} healthy")
        with LibraryClient(srv.url) as client:
            info = client.library(cfg.library)
            ctx = Context(client=client, library=cfg.library)
            echo(f"[3/4] closed-loop runs ({info.n_trajectories} trajectories, horizon {info.horizon} s)")
            for name in cfg.scenarios:
                sc = match_library(get_scenario(name), info).with_(duration=duration or cfg.duration)
                if cfg.x0 is not None:
                    sc = sc.with_(x0=cfg.x0)
                recs = run_controllers(sc, list(controllers or cfg.controllers), ctx, out_dir=out, echo=echo)
                rows.extend(Row.of(r) for r in recs)
    echo("[4/4] results (cost J = ½∫(‖h(x)‖²_Q + ‖u‖²_R)dt + ½x(T)ᵀPx(T); times are per control step)")
    echo(format_table(rows))
    save_summary(rows, out / "summary.json")
    echo(f"plots and records in {out}/ ; total {time.perf_counter() - t0:.1f} s")
    return rows
