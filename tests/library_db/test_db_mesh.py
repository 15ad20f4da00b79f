"""Typed mesh and bound columns of a library, and the read functions beyond load_library."""

import math

import numpy as np
import pytest

from library_db import (
    NotFound,
    add_trajectories,
    ensure_library,
    failure_messages,
    job_counts,
    load_library,
    solved_trajectories,
    trajectory_ids,
    writer_session,
)
from library_db.jobs import register_points

from libdb_helpers import fake_rows

COMMON = dict(system="toy2d", solver="nominal", horizon=3.0, state_names=["x1", "x2"], control_names=["u"], domain_low=[-1, -1], domain_high=[1, 1])


def _create(engine, name="lib", config=None, **kwargs):
    with writer_session(engine) as s, s.begin():
        lib, created = ensure_library(s, name, config=config or {}, **COMMON, **kwargs)
        assert created
        return lib.id


def test_given_mesh_and_bounds_are_stored(engine):
    _create(engine, nodes=8, intervals=2, u_lb=[-math.inf], u_ub=[0.5])
    data = load_library(engine, "lib")
    assert (data.nodes, data.intervals) == (8, 2)
    assert data.u_lb.tolist() == [-math.inf] and data.u_ub.tolist() == [0.5]


def test_left_out_they_come_from_the_problem_part_of_the_config(engine):
    config = {"schema": 1, "problem": {"nodes": 9, "intervals": 3, "u_lb": [-2.0], "u_ub": [2.0]}, "solver": {"intervals": 7}}
    _create(engine, config=config)
    _create(engine, name="bare")
    data, bare = load_library(engine, "lib"), load_library(engine, "bare")
    assert (data.nodes, data.intervals, data.u_lb.tolist(), data.u_ub.tolist()) == (9, 3, [-2.0], [2.0])
    assert (bare.nodes, bare.intervals, bare.u_lb.size, bare.u_ub.size) == (None, 1, 0, 0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"intervals": 0}, r"^intervals: must be an integer ≥ 1, got 0"),
        ({"nodes": 1.5}, r"^nodes: must be an integer ≥ 2, got 1.5"),
        ({"u_lb": [-1.0, -1.0], "u_ub": [1.0, 1.0]}, r"^u_lb/u_ub: expected 1 values each \(one per control\), got 2 and 2"),
        ({"u_lb": [1.0], "u_ub": [0.0]}, r"^u_lb/u_ub: bounds must be ordered"),
    ],
)
def test_bad_mesh_or_bounds_are_refused_by_name(engine, kwargs, message):
    with pytest.raises(ValueError, match=message):
        _create(engine, **kwargs)


def test_solved_trajectories_are_the_usable_ones_as_records(engine):
    lib_id = _create(engine, nodes=5)
    rows = fake_rows(3)
    rows[1].update(status="failed", message="Infeasible_Problem_Detected")
    rows.append(dict(grid_index=3, x0=[0.0, 0.0], status="failed", message="worker died"))
    ids = add_trajectories(engine, "lib", rows)
    got = solved_trajectories(engine, lib_id)
    assert [r.id for r in got] == [ids[0], ids[2]] and all(r.success for r in got)
    np.testing.assert_array_equal(got[1].u, rows[2]["u"])
    np.testing.assert_array_equal(got[1].x[0], rows[2]["x"][0])
    assert trajectory_ids(engine, "lib") == ids and trajectory_ids(engine, "lib", include_failed=False) == [ids[0], ids[2]]
    assert failure_messages(engine, "lib") == ["Infeasible_Problem_Detected", "worker died"]
    with pytest.raises(NotFound, match="^library_id: no library with id 99"):
        solved_trajectories(engine, 99)


def test_job_counts_by_state(engine):
    lib_id = _create(engine)
    assert job_counts(engine, "lib") == {}
    with writer_session(engine) as s, s.begin():
        register_points(s, lib_id, np.zeros((3, 2)) + np.arange(3)[:, None])
    assert job_counts(engine, "lib") == {"pending": 3}
    with pytest.raises(NotFound, match="^library: unknown library 'other'"):
        job_counts(engine, "other")
