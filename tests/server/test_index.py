"""LibraryIndex: exact hits, the blending arithmetic, in_domain, and input checks."""

import numpy as np
import pytest

from library_db.trajectory import interpolate
from server.index import IndexOptions, LibraryIndex, LibraryInfo, QueryError
from server_helpers import synthetic_index, tensor_grid

METHODS = ["nearest", "idw", "tangent"]


@pytest.fixture(scope="module")
def grid_index():
    return synthetic_index(tensor_grid(2, 5), m=2)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("k", [None, 1, 4])
def test_query_at_stored_state_returns_that_trajectory_exactly(grid_index, method, k):
    index, plan, _ = grid_index
    for row in (0, 7, 24):
        x0 = index.x0[row]
        r = index.query(x0, method=method, k=k)
        u, x = plan(x0)
        assert r.ids[0] == index.ids[row]
        np.testing.assert_array_equal(r.plan_u, index.u[row])  # bit-exact, not just close
        np.testing.assert_array_equal(r.u, index.u[row][0])
        np.testing.assert_allclose(r.plan_u, u, atol=1e-12)
        assert r.weight[0] == 1.0 and r.weight.sum() == 1.0
        assert r.in_domain


def test_tangent_is_exact_for_a_linear_family(grid_index):
    index, plan, _ = grid_index
    rng = np.random.default_rng(1)
    for q in rng.uniform(-1.4, 1.4, (20, 2)):
        u_true, _ = plan(q)
        tangent = index.query(q, method="tangent", k=4)
        np.testing.assert_allclose(tangent.plan_u, u_true, atol=1e-10)
        idw = index.query(q, method="idw", k=4)
        nearest = index.query(q, method="nearest")
        # the blends are not exact for this family, and blending 4 beats 1 on average
        assert np.abs(idw.plan_u - u_true).max() > 1e-6
        assert np.abs(nearest.plan_u - u_true).max() > 1e-6


def test_idw_is_the_inverse_distance_weighted_mean(grid_index):
    index, _, _ = grid_index
    q = np.array([0.3, -0.2])
    r = index.query(q, method="idw", k=3)
    z = (index.x0 - 0.0) / 1.5
    d = np.sqrt((((q / 1.5) - z) ** 2).sum(axis=1))
    nearest3 = np.argsort(d)[:3]
    w = d[nearest3] ** -2.0
    w /= w.sum()
    np.testing.assert_allclose(r.distance, d[nearest3])
    np.testing.assert_allclose(r.weight, w)
    np.testing.assert_array_equal(r.ids, index.ids[nearest3])
    np.testing.assert_allclose(r.plan_u, np.tensordot(w, index.u[nearest3], axes=1))
    np.testing.assert_allclose(r.plan_x, np.tensordot(w, index.x[nearest3], axes=1))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("t", [0.0, 1.234, 3.0])
def test_batch_agrees_with_single_queries(grid_index, method, t):
    index, _, _ = grid_index
    states = np.random.default_rng(2).uniform(-2.0, 2.0, (30, 2))
    batch = index.query_many(states, method=method, t=t, k=3)
    for s, b in zip(states, batch):
        one = index.query(s, method=method, t=t, k=3)
        np.testing.assert_allclose(b.plan_u, one.plan_u, atol=1e-13)
        np.testing.assert_allclose(b.plan_x, one.plan_x, atol=1e-13)
        np.testing.assert_allclose(b.u, one.u, atol=1e-13)
        np.testing.assert_array_equal(b.ids, one.ids)
        assert b.in_domain == one.in_domain


def test_u_at_time_t_is_the_plan_interpolant(grid_index):
    index, _, t_nodes = grid_index
    q = np.array([0.1, 0.9])
    r0 = index.query(q, method="tangent")
    for t in (0.0, 0.05, 1.0, 2.999, 3.0):
        r = index.query(q, method="tangent", t=t)
        np.testing.assert_allclose(r.u, interpolate(t_nodes, r0.plan_u, [t])[0], atol=1e-12)
    np.testing.assert_allclose(r0.plan_t, t_nodes)
    assert r0.plan_t[0] == 0.0


def test_uniform_plan_grid_interpolates_the_nodes_exactly():
    # node values of a degree-(N−1) polynomial family: resampling must be exact
    index, plan, t_nodes = synthetic_index(tensor_grid(2, 3), N=7, plan_samples=11)
    r = index.query([0.0, 0.0], method="nearest")
    np.testing.assert_allclose(r.plan_t, np.linspace(0, 3.0, 11))
    np.testing.assert_allclose(r.plan_u, interpolate(t_nodes, index.u[r.ids[0] - 100], r.plan_t), atol=1e-12)
    assert r.plan_u.shape == (11, 1) and r.plan_x.shape == (11, 2)


def test_in_domain_flag():
    index, _, _ = synthetic_index(tensor_grid(2, 5))  # spacing 0.75 → scaled 0.5
    assert index.coverage_radius == pytest.approx(0.5 * np.sqrt(2) / 2, rel=1e-6)
    assert index.query([0.375, 0.375]).in_domain  # a cell centre: the farthest covered point
    assert not index.query([1.6, 0.0]).in_domain  # outside the box
    r = index.query([1.6, 0.0], method="nearest")
    assert r.ids.size == 1 and np.isfinite(r.plan_u).all()  # still answers with the nearest plan
    # remove the centre point: its neighbourhood is no longer covered
    x0 = tensor_grid(2, 5)
    holed, _, _ = synthetic_index(np.delete(x0, 12, axis=0))
    assert not holed.query([0.0, 0.0]).in_domain
    assert holed.query([0.75, 0.75]).in_domain


def test_tangent_controls_are_clipped_to_the_bounds():
    index, _, _ = synthetic_index(tensor_grid(2, 3), u_bounds=([-0.1], [0.1]))
    r = index.query([0.4, -0.3], method="tangent")
    assert r.plan_u.max() <= 0.1 and r.plan_u.min() >= -0.1 and abs(r.u[0]) <= 0.1


def test_default_method_falls_back_without_sensitivity():
    index, _, _ = synthetic_index(tensor_grid(2, 3), sensitivity=False)
    assert index.default_method == "idw"
    assert index.query([0.1, 0.1]).method == "idw"
    with pytest.raises(QueryError, match="method: 'tangent' needs stored sensitivities"):
        index.query([0.1, 0.1], method="tangent")


@pytest.mark.parametrize(
    "state, kwargs, match",
    [
        ([0.0], {}, r"state: expected 2 values \(x1, x2\), got 1"),
        ([0.0, 0.0, 0.0], {}, "state: expected 2 values"),
        ([np.nan, 0.0], {}, "state: values must be finite"),
        ([np.inf, 0.0], {}, "state: values must be finite"),
        ([0.0, 0.0], {"k": 0}, r"k: must be an integer in \[1, 9\]"),
        ([0.0, 0.0], {"k": 10}, r"k: must be an integer in \[1, 9\]"),
        ([0.0, 0.0], {"t": -0.1}, r"t: must be in \[0, 3\]"),
        ([0.0, 0.0], {"t": 3.5}, r"t: must be in \[0, 3\]"),
        ([0.0, 0.0], {"method": "cubic"}, "method: unknown value 'cubic'"),
    ],
)
def test_bad_queries_name_the_field(state, kwargs, match):
    index, _, _ = synthetic_index(tensor_grid(2, 3))
    with pytest.raises(QueryError, match=match):
        index.query(state, **kwargs)


def test_options_are_checked():
    with pytest.raises(ValueError, match="default_method: unknown value 'best'"):
        IndexOptions(default_method="best")
    with pytest.raises(ValueError, match="plan_samples"):
        IndexOptions(plan_samples=1)
    with pytest.raises(ValueError, match="ids: library 'empty' has no usable trajectories"):
        LibraryIndex.build(
            info=LibraryInfo(name="empty", domain_low=(-1.0,), domain_high=(1.0,)),
            ids=[], x0=np.zeros((0, 1)), t=np.linspace(0, 1, 3), u=np.zeros((0, 3, 1)), x=np.zeros((0, 3, 1)),
        )


@pytest.mark.parametrize("algorithm", ["kd_tree", "ckdtree", "brute"])
def test_backends_give_the_same_answers(algorithm):
    ref, _, _ = synthetic_index(tensor_grid(3, 4), algorithm="brute")
    other, _, _ = synthetic_index(tensor_grid(3, 4), algorithm=algorithm)
    for q in np.random.default_rng(3).uniform(-1.5, 1.5, (20, 3)):
        a, b = ref.query(q, method="idw", k=5), other.query(q, method="idw", k=5)
        np.testing.assert_allclose(a.plan_u, b.plan_u, atol=1e-12)
