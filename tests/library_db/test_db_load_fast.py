"""load_library's stacked fast path gives exactly what decoding row by row gives, and
falls back to the row-by-row path whenever the rows are not uniform."""

import numpy as np
import pytest
from libdb_helpers import fake_rows, make_library

import library_db.read as read
from library_db.codec import CodecError
from library_db.write import add_trajectories

FIELDS = ("ids", "grid_index", "x0", "t", "u", "x", "w", "theta", "sensitivity", "cost", "worst_case_cost", "gap", "defect", "status")


def _both(engine, monkeypatch, name="lib"):
    fast = read.load_library(engine, name)
    calls = []
    real = read._stack_uniform
    monkeypatch.setattr(read, "_stack_uniform", lambda *a: calls.append(real(*a)) or None)
    slow = read.load_library(engine, name)
    monkeypatch.setattr(read, "_stack_uniform", real)
    return fast, slow, calls[0]


def _assert_same(fast, slow):
    for f in FIELDS:
        a, b = getattr(fast, f), getattr(slow, f)
        assert (a is None) == (b is None), f
        if a is not None:
            assert a.shape == b.shape and a.dtype == b.dtype, f
            assert np.array_equal(a, b, equal_nan=a.dtype != object), f
            assert a.flags.writeable and a.flags.c_contiguous, f
    assert fast.status_counts == slow.status_counts


@pytest.mark.parametrize("models", [(2,), (2, 4)])
def test_uniform_rows_take_the_fast_path_and_agree(engine, monkeypatch, models):
    make_library(engine, n_models=len(models))
    rows = fake_rows(12, models=models)
    rows[3]["cost"] = None  # NULLs become NaN on both paths
    rows[4] = dict(grid_index=4, x0=[0.0, 0.0], status="failed", message="no")
    add_trajectories(engine, "lib", rows)
    fast, slow, stacked = _both(engine, monkeypatch)
    assert stacked is not None  # the fast path did answer
    assert fast.n_trajectories == 11
    _assert_same(fast, slow)


def test_mixed_sensitivity_falls_back_and_drops_it(engine, monkeypatch):
    make_library(engine)
    rows = fake_rows(6)
    rows[2]["sensitivity"] = None
    add_trajectories(engine, "lib", rows)
    fast, slow, stacked = _both(engine, monkeypatch)
    assert stacked is None and fast.sensitivity is None
    _assert_same(fast, slow)


def test_node_times_equal_to_rounding_fall_back_and_load(engine, monkeypatch):
    make_library(engine)
    rows = fake_rows(5)
    rows[1]["t"] = rows[1]["t"] + 1e-14 * np.arange(5)
    add_trajectories(engine, "lib", rows)
    fast, slow, stacked = _both(engine, monkeypatch)
    assert stacked is None
    _assert_same(fast, slow)


def test_a_row_of_the_wrong_shape_still_names_the_trajectory(engine):
    make_library(engine)
    rows = fake_rows(4)
    rows[2]["u"] = np.zeros((5, 2))
    ids = add_trajectories(engine, "lib", rows)
    with pytest.raises(CodecError, match=rf"trajectory {ids[2]}\.u: shape \(5, 2\) does not match"):
        read.load_library(engine, "lib")
