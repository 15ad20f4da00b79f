"""Synthetic libraries and a real server process for the server tests (unique module
name: test dirs have no __init__).

The plans are a *linear* family, u(t; x₀) = K(t) x₀ + c(t), x(t; x₀) = Φ(t) x₀, with the
exact sensitivity ∂u/∂x₀ = K(t): tangent interpolation must then be exact, and IDW
must equal its hand-computed weighted mean.
"""

import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from library_db.trajectory import mesh_times
from server.index import IndexOptions, LibraryIndex, LibraryInfo

HORIZON = 3.0


def linear_family(d: int, m: int, N: int = 7, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = mesh_times(N, 1, HORIZON)
    K = rng.standard_normal((N, m, d))
    c = rng.standard_normal((N, m))
    Phi = rng.standard_normal((N, d, d))
    Phi[0] = np.eye(d)  # x(0) = x0

    def plan(x0):
        x0 = np.asarray(x0, dtype=float)
        return K @ x0 + c, Phi @ x0

    return t, K, plan


def tensor_grid(d: int, per_axis: int, low=-1.5, high=1.5) -> np.ndarray:
    axes = [np.linspace(low, high, per_axis)] * d
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)


def synthetic_index(x0, *, m: int = 1, N: int = 7, seed: int = 0, sensitivity: bool = True, low=-1.5, high=1.5, u_bounds=None, **options):
    x0 = np.asarray(x0, dtype=float)
    n, d = x0.shape
    t, K, plan = linear_family(d, m, N, seed)
    us, xs = zip(*(plan(p) for p in x0))
    info = LibraryInfo(
        name="syn",
        system="synthetic",
        solver="none",
        state_names=tuple(f"x{i + 1}" for i in range(d)),
        control_names=tuple(f"u{i + 1}" for i in range(m)),
        horizon=HORIZON,
        domain_low=(low,) * d,
        domain_high=(high,) * d,
    )
    index = LibraryIndex.build(
        info=info,
        ids=np.arange(100, 100 + n),
        x0=x0,
        t=t,
        u=np.stack(us),
        x=np.stack(xs),
        sensitivity=np.broadcast_to(K, (n, *K.shape)).copy() if sensitivity else None,
        u_bounds=u_bounds,
        options=IndexOptions(**options),
    )
    return index, plan, t


def write_library(engine, name: str, x0, *, N: int = 7, seed: int = 0, failed=(), sensitivity: bool = True):
    """Store a linear-family library in a real database through library_db's write API."""
    from library_db.engine import writer_session
    from library_db.write import ensure_library

    x0 = np.asarray(x0, dtype=float)
    d = x0.shape[1]
    t, K, plan = linear_family(d, 1, N, seed)
    config = {"problem": {"system": "synthetic", "horizon": HORIZON, "nodes": N, "intervals": 1, "u_lb": [-100.0], "u_ub": [100.0]}, "solver": {"name": "none"}}
    with writer_session(engine) as s, s.begin():
        ensure_library(
            s,
            name,
            system="synthetic",
            solver="none",
            config=config,
            horizon=HORIZON,
            state_names=[f"x{i + 1}" for i in range(d)],
            control_names=["u"],
            disturbance_names=["w"],
            theta_names=["theta"],
            domain_low=[-1.5] * d,
            domain_high=[1.5] * d,
        )
    return add_rows(engine, name, x0, t, K, plan, start=0, failed=failed, sensitivity=sensitivity), plan, t


def add_rows(engine, name, x0, t, K, plan, *, start: int, failed=(), sensitivity: bool = True):
    from library_db.write import add_trajectories

    rows = []
    for i, p in enumerate(np.asarray(x0, dtype=float)):
        u, x = plan(p)
        if i in failed:
            rows.append(dict(grid_index=start + i, x0=p, status="failed", message="synthetic failure"))
            continue
        rows.append(
            dict(
                grid_index=start + i,
                x0=p,
                status="certified",
                t=t,
                x=[x],
                u=u,
                w=np.zeros((len(t), 1)),
                theta=np.zeros((len(t), 1)),
                sensitivity=K if sensitivity else None,
                cost=1.0 + i,
                worst_case_cost=float("nan") if i == 0 else 1.0 + i,
                gap=0.0,
                defect=1e-9,
                solve_time_s=0.1,
                iterations=3,
                message="ok",
            )
        )
    return add_trajectories(engine, name, rows)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nobody listens on right now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def serving(db, *, args=(), env=None, out=None, timeout_s: float = 90.0):
    """Run ``rtlib serve --db DB`` in a real uvicorn process on a free loopback port and
    yield its base URL once ``/health`` answers; the process is stopped on exit.

    ``out``: a file for the server's output (default: a pipe, shown if it fails to start).
    """
    import httpx

    root = Path(__file__).resolve().parents[2]
    port = free_port()
    cmd = [sys.executable, "-c", "import typer; from clients.cli.serve import serve; typer.run(serve)",
           "--db", str(db), "--port", str(port), *args]
    env = {**os.environ, "PYTHONPATH": str(root), **(env or {})}
    proc = subprocess.Popen(cmd, cwd=root, env=env, stdout=out or subprocess.PIPE, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if httpx.get(base + "/health", timeout=0.5).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                shown = proc.stdout.read().decode() if proc.stdout else Path(out.name).read_text()
                raise RuntimeError("server did not start:\n" + shown)
            time.sleep(0.1)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
