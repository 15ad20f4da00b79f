"""Fine uniform-grid integration shared by certification and the exchange solver
(thesis §4.3, eq. 4.24).

The control is the LGL interpolant of the solution's node values; disturbance w and
parameter θ are piecewise constant on ``intervals`` equal pieces of the horizon; each
piece is integrated by ``substeps`` classical RK4 steps (:func:`offline.simulate.rk4_step`)
with the running cost integrated alongside. The best response (:mod:`offline.certify`)
always runs on a fine grid (≥ 150 pieces); the exchange solver's scenarios may use the
same grid or a coarser one whose pieces are unions of fine pieces.

Piece functions are expanded to SX (one flat instruction list per piece, whose
derivatives are again SX functions) and may be compiled to C (``jit``), which pays off
for moderately sized robot pieces; for very large pieces the generated C costs more to
compile and run than the SX virtual machine does, and fewer ``substeps`` are the cheaper
lever.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import atexit
import functools
import os
import shutil
import tempfile

import casadi as ca
import numpy as np

from offline.pieces import casadi_name
from offline.problem import Model, RobustProblem
from offline.simulate import rk4_step


@dataclass(frozen=True)
class FineGrid:
    """Uniform grid of ``intervals`` pieces, ``substeps`` RK4 steps each."""

    horizon: float
    intervals: int = 150
    substeps: int = 2

    def __post_init__(self) -> None:
        if self.intervals < 1:
            raise ValueError(f"intervals: must be ≥ 1, got {self.intervals}")
        if self.substeps < 1:
            raise ValueError(f"substeps: must be ≥ 1, got {self.substeps}")

    @property
    def dt(self) -> float:
        return self.horizon / self.intervals

    @cached_property
    def starts(self) -> np.ndarray:
        """Start time of each piece."""
        return np.arange(self.intervals) * self.dt

    @cached_property
    def stage_times(self) -> np.ndarray:
        """Times at which RK4 evaluates u, shape (intervals, 2·substeps + 1)."""
        h = self.dt / self.substeps
        local = np.arange(2 * self.substeps + 1) * (h / 2.0)
        return self.starts[:, None] + local[None, :]

    @property
    def n_stage(self) -> int:
        return 2 * self.substeps + 1

    def piece_of(self, t: np.ndarray) -> np.ndarray:
        """Index of the piece containing each time (right end belongs to the last piece)."""
        return np.minimum((np.asarray(t) / self.dt).astype(int), self.intervals - 1)


@functools.cache
def _jit_dir() -> str:
    """This process's scratch directory for generated C and objects, removed at exit."""
    path = tempfile.mkdtemp(prefix="rtlib-jit-")
    atexit.register(shutil.rmtree, path, True)
    return path + os.sep


def jit_options() -> dict:
    """Compiler settings for ``jit`` piece functions: gcc -O0 through CasADi's shell
    importer. Its sources, objects and libraries go to :func:`_jit_dir`, not to the
    working directory, where CasADi puts them by default; that directory is removed at
    exit, so CasADi's own clean-up (which would run after it and warn) is off."""
    return {"jit": True, "jit_cleanup": False, "compiler": "shell",
            "jit_options": {"flags": ["-O0"], "verbose": False, "directory": _jit_dir(), "cleanup": False}}


def jit_available() -> bool:
    """Whether a C compiler for CasADi's shell importer is on the PATH."""
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


def interval_function(problem: RobustProblem, model: Model, grid: FineGrid, jit: bool = False) -> ca.Function:
    """Φ(x, U_stage, w, θ, t0) -> (x_end, running cost) over one piece of the grid.

    ``U_stage`` stacks the control at the 2·substeps + 1 stage times column by column
    (shape m·(2s+1) × 1). The result is an SX function; with ``jit`` it (and every
    derivative CasADi later takes of it) is compiled to C.
    """
    if jit and not jit_available():
        raise RuntimeError("jit: no C compiler (gcc/cc) on the PATH; use jit=False")
    nx, m = model.nx, problem.nu
    p, q = problem.nw, problem.ntheta
    x = ca.MX.sym("x", nx)
    us = ca.MX.sym("U", m * grid.n_stage)
    w = ca.MX.sym("w", p)
    th = ca.MX.sym("theta", q)
    t0 = ca.MX.sym("t0")
    h = grid.dt / grid.substeps

    xs = ca.SX.sym("x", nx)
    uu = ca.SX.sym("u", m)
    ws = ca.SX.sym("w", p)
    ths = ca.SX.sym("th", q)
    ts = ca.SX.sym("t")
    rhs = ca.Function(
        "rhs",
        [xs, uu, ws, ths, ts],
        [model.f(xs, uu, ws, ths, ts), problem.stage_cost(model, xs, uu, ws)],
    )

    xk, ck = x, 0
    for j in range(grid.substeps):
        def stage_rhs(xx, tt, stage, j=j):  # the stage's control: column 2j + stage of U_stage
            col = 2 * j + stage
            return tuple(rhs(xx, us[col * m : (col + 1) * m], w, th, tt))

        xk, dc = rk4_step(stage_rhs, xk, t0 + j * h, h)
        ck = ck + dc
    phi = ca.Function("phi", [x, us, w, th, t0], [xk, ck], ["x", "U", "w", "theta", "t0"], ["xf", "cost"]).expand()
    if not jit:
        return phi
    # A fresh name per compiled function: CasADi's shell importer names files by function.
    name = casadi_name(f"phi_{model.name}_{grid.intervals}x{grid.substeps}")
    return ca.Function(name, phi.sx_in(), phi.call(phi.sx_in()), phi.name_in(), phi.name_out(), jit_options())


@dataclass
class FineModel:
    """One model's piece function, mapped over all pieces of the grid."""

    model: Model
    phi: ca.Function
    mapped: ca.Function
    accum: ca.Function


def fine_models(problem: RobustProblem, grid: FineGrid, jit: bool = False) -> list[FineModel]:
    out = []
    for model in problem.models:
        phi = interval_function(problem, model, grid, jit)
        out.append(FineModel(model=model, phi=phi, mapped=phi.map(grid.intervals), accum=phi.mapaccum(grid.intervals)))
    return out


def stage_controls(node_times: np.ndarray, u_nodes: np.ndarray, grid: FineGrid, interp) -> np.ndarray:
    """Control at every stage time, arranged (m·(2s+1)) × intervals for :func:`interval_function`."""
    tt = grid.stage_times.ravel()
    uu = interp(node_times, u_nodes, tt)  # (intervals·n_stage, m)
    m = uu.shape[1]
    return uu.reshape(grid.intervals, grid.n_stage * m).T


def simulate_cost(
    problem: RobustProblem,
    fms: list[FineModel],
    grid: FineGrid,
    x0: np.ndarray,
    ustage: np.ndarray,
    w: np.ndarray,
    theta: np.ndarray,
) -> tuple[list[float], list[np.ndarray]]:
    """Forward simulation on the grid (single shooting): per-model cost and states.

    ``w`` and ``theta`` have shape (intervals, p) and (intervals, q). Returns the cost of
    each model and its states at the grid's piece boundaries, shape (intervals + 1, nx).
    """
    costs, states = [], []
    for fm in fms:
        xa0 = fm.model.lift @ x0
        xs, run = fm.accum(xa0, ustage, w.T, theta.T, grid.starts[None, :])
        xs = np.vstack([xa0[None, :], xs.full().T])
        costs.append(float(run.full().sum()) + float(problem.terminal_cost(fm.model, xs[-1])))
        states.append(xs)
    return costs, states


def auto_graph(problem: RobustProblem, grid: FineGrid) -> str:
    """'sx' when a scenario inlined on ``grid`` stays below 200k instructions, else 'mx'.

    Fully inlined SX graphs of robot scenarios grow too large to build and differentiate
    in reasonable time, while a map of one piece function builds in seconds.
    """
    per_eval = sum(int(m.f.expand().n_instructions()) for m in problem.models)
    inlined = per_eval * grid.intervals * grid.substeps * 4
    return "sx" if inlined < 200_000 else "mx"
