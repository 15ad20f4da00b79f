"""The precompute's store API without a solver: open, queue, commit, read back, resume."""

import numpy as np
import pytest

from library_db import library_config, load_library, solved_trajectories
from library_db.precompute_api import LibraryMeta, TrajectoryData, commit_points, open_library
from library_db.write import ConfigMismatch

CONFIG = library_config({"system": "toy2d", "nodes": 5}, {"kind": "nominal", "max_iter": 60})
META = LibraryMeta(
    system="toy2d", solver="nominal", horizon=3.0, state_names=["x1", "x2"], control_names=["u"],
    domain_low=np.array([-1.0, -1.0]), domain_high=np.array([1.0, 1.0]), disturbance_names=["w"], theta_names=["theta"],
    grid_spec="tensor:2",
)
POINTS = np.array([[-1.0, -1.0], [-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]])


def solved(gi, x0, n=5, status="optimal"):
    t = np.linspace(0.0, 3.0, n)
    return TrajectoryData(
        gi, x0, status=status, attempts=1, message="Solve_Succeeded", t=t, x=[np.outer(1 - t / 3, x0)], u=np.full((n, 1), gi),
        w=np.zeros((n, 1)), theta=np.zeros((n, 1)), cost=float(gi), worst_case_cost=float(gi) + 0.5, gap=0.5, defect=1e-8,
        iterations=7 + gi,
    )


def test_open_commit_read_back_and_resume(engine):
    lib = open_library(engine, "lib", CONFIG, META, POINTS)
    assert (lib.created, lib.new_points, lib.already_done) == (True, 4, 0)
    assert [gi for gi, _ in lib.pending] == [0, 1, 2, 3]
    np.testing.assert_array_equal(np.stack([x for _, x in lib.pending]), POINTS)

    # points 0..2 handed out; 0 and 1 finish (1 fails without arrays), 2 is still running when the run dies
    commit_points(engine, lib.id, [0, 1, 2], [solved(0, POINTS[0]), TrajectoryData(1, POINTS[1], status="failed", attempts=2, message="boom")])
    recs = solved_trajectories(engine, lib.id)
    assert [r.grid_index for r in recs] == [0] and recs[0].library == "lib"
    np.testing.assert_array_equal(recs[0].x[0], solved(0, POINTS[0]).x[0])
    assert (recs[0].iterations, recs[0].worst_case_cost, recs[0].message) == (7, 0.5, "Solve_Succeeded")

    # reopening: nothing new, the running job is pending again, the failed one only on request
    again = open_library(engine, "lib", CONFIG, META, POINTS)
    assert (again.created, again.new_points, again.already_done) == (False, 0, 1)
    assert [gi for gi, _ in again.pending] == [2, 3]
    retry = open_library(engine, "lib", CONFIG, META, POINTS, retry_failed=True)
    assert [gi for gi, _ in retry.pending] == [1, 2, 3]

    # a retried point replaces its failed row
    commit_points(engine, lib.id, [], [solved(1, POINTS[1])])
    data = load_library(engine, "lib", statuses=("optimal", "failed"))
    assert sorted(data.grid_index.tolist()) == [0, 1] and data.revision == 2


def test_open_refuses_another_config_or_domain(engine):
    open_library(engine, "lib", CONFIG, META, POINTS)
    other = library_config({"system": "toy2d", "nodes": 6}, {"kind": "nominal", "max_iter": 60})
    with pytest.raises(ConfigMismatch, match="problem.nodes: stored 5, requested 6"):
        open_library(engine, "lib", other, META, POINTS)
    wide = LibraryMeta(**{**META.__dict__, "domain_low": np.array([-2.0, -2.0])})
    with pytest.raises(ConfigMismatch, match=r"domain.low: stored \[-1.0, -1.0\], requested \[-2.0, -2.0\]"):
        open_library(engine, "lib", CONFIG, wide, POINTS)
