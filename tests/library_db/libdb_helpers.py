"""Helpers shared by the library_db tests (unique module name: tests dirs have no __init__)."""

import numpy as np

from library_db.engine import writer_session
from library_db.write import ensure_library

CONFIG = {"problem": {"system": "toy2d", "horizon": 3.0, "Q": [1.0], "nodes": 5}, "solver": {"name": "nominal", "tol": 1e-8}}


def make_library(engine, name="lib", config=CONFIG, n_models=1):
    with writer_session(engine) as s, s.begin():
        lib, _ = ensure_library(
            s,
            name,
            system="toy2d",
            solver="nominal",
            config=config,
            horizon=3.0,
            n_models=n_models,
            state_names=["x1", "x2"],
            control_names=["u"],
            disturbance_names=["w"],
            theta_names=["theta"],
            domain_low=[-1.5, -1.5],
            domain_high=[1.5, 1.5],
            grid_spec="tensor:3",
        )
        return lib.id


def fake_rows(n, N=5, seed=0, sensitivity=True, models=(2,)):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 3.0, N)
    rows = []
    for i in range(n):
        rows.append(
            dict(
                grid_index=i,
                x0=rng.uniform(-1.5, 1.5, 2),
                status="certified",
                t=t,
                x=[rng.standard_normal((N, k)) for k in models],
                u=rng.standard_normal((N, 1)),
                w=rng.standard_normal((N, 1)),
                theta=rng.uniform(0, 0.5, (N, 1)),
                sensitivity=rng.standard_normal((N, 1, 2)) if sensitivity else None,
                cost=float(rng.uniform(0, 2)),
                worst_case_cost=float(rng.uniform(0, 2)),
                gap=float(rng.uniform(0, 1e-3)),
                defect=1e-7,
                solve_time_s=0.25,
                iterations=17,
                message="Solve_Succeeded",
            )
        )
    return rows
