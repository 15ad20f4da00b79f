"""The trees agree with the brute-force oracle."""

import numpy as np
import pytest

from server.neighbors import NeighborError, ScaledNeighbors

LOW = np.array([-1.0, -10.0, 0.0, -2.0, -0.5, -3.0])
HIGH = np.array([1.0, 10.0, 4.0, 2.0, 0.5, 3.0])


def _fit(algorithm, d, n, metric="euclidean", seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(LOW[:d], HIGH[:d], (n, d))
    nn = ScaledNeighbors(center=(LOW[:d] + HIGH[:d]) / 2, half_width=(HIGH[:d] - LOW[:d]) / 2, algorithm=algorithm, metric=metric, leaf_size=8)
    return nn.fit(X), X, rng


@pytest.mark.parametrize("algorithm", ["kd_tree", "ckdtree"])
@pytest.mark.parametrize("metric", ["euclidean", "manhattan", "chebyshev"])
@pytest.mark.parametrize("d", [2, 6])
@pytest.mark.parametrize("k", [1, 5])
def test_tree_matches_brute_force(algorithm, metric, d, k):
    tree, X, rng = _fit(algorithm, d, 500, metric)
    oracle, _, _ = _fit("brute", d, 500, metric)
    Q = rng.uniform(LOW[:d] * 1.2, HIGH[:d] * 1.2, (200, d))  # some queries outside the box too
    dt, it = tree.query(Q, k=k)
    do, io = oracle.query(Q, k=k)
    assert dt.shape == it.shape == (200, k)
    np.testing.assert_allclose(dt, do, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(it, io)  # continuous random data: no ties


def test_brute_force_is_exhaustive_search():
    nn, X, rng = _fit("brute", 3, 50)
    q = rng.uniform(LOW[:3], HIGH[:3], (1, 3))
    z = (X - nn.center) / nn.half_width
    zq = (q - nn.center) / nn.half_width
    full = np.sqrt(((z - zq) ** 2).sum(axis=1))
    dist, idx = nn.query(q, k=50)
    np.testing.assert_allclose(dist[0], np.sort(full))
    np.testing.assert_array_equal(idx[0], np.argsort(full))


@pytest.mark.parametrize("algorithm", ["kd_tree", "ckdtree", "brute"])
def test_distances_are_in_domain_scaled_units(algorithm):
    # x2 spans ±10, x1 ±1: a step of 1 in x2 is 10× closer than a step of 1 in x1
    nn = ScaledNeighbors(center=[0.0, 0.0], half_width=[1.0, 10.0], algorithm=algorithm).fit([[0.5, 0.0], [0.0, 4.0]])
    dist, idx = nn.query([[0.0, 0.0]], k=2)
    np.testing.assert_allclose(dist[0], [0.4, 0.5])
    np.testing.assert_array_equal(idx[0], [1, 0])


def test_spacing_is_nearest_other_point():
    nn = ScaledNeighbors(center=[0.0], half_width=[2.0], algorithm="kd_tree").fit([[0.0], [1.0], [3.0]])
    np.testing.assert_allclose(nn.spacing(), [0.5, 0.5, 1.0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(algorithm="ball"), "algorithm: unknown value 'ball'; possible values: kd_tree, ckdtree, brute"),
        (dict(metric="cosine"), "metric: unknown value 'cosine'"),
        (dict(leaf_size=0), "leaf_size"),
        (dict(half_width=[1.0, 0.0]), "half_width: must be finite and > 0"),
        (dict(half_width=[1.0]), "half_width: expected 2 values"),
    ],
)
def test_constructor_rejects_bad_arguments(kwargs, match):
    args = dict(center=[0.0, 0.0], half_width=[1.0, 1.0]) | kwargs
    with pytest.raises(ValueError, match=match):
        ScaledNeighbors(**args)


def test_query_checks():
    nn, X, _ = _fit("kd_tree", 2, 10)
    with pytest.raises(NeighborError, match=r"k: must be an integer in \[1, 10\]"):
        nn.query(X[:1], k=11)
    with pytest.raises(NeighborError, match="k: must be"):
        nn.query(X[:1], k=0)
    with pytest.raises(NeighborError, match=r"X: expected shape \(q, 2\)"):
        nn.query(np.zeros((1, 3)))
    with pytest.raises(NeighborError, match="fit: call fit"):
        ScaledNeighbors(center=[0.0], half_width=[1.0]).query([[0.0]])
    with pytest.raises(NeighborError, match="X: stored states must be finite"):
        ScaledNeighbors(center=[0.0], half_width=[1.0]).fit([[np.nan]])
