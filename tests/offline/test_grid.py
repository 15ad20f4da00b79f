"""Grids: spelling, determinism, domain checks, explicit point files."""

import numpy as np
import pytest

from offline.grid import SPELLINGS, parse_grid, qmc_grid, tensor_grid
from offline.problem import SpecError

LO, HI = [-1.5, -1.5], [1.5, 1.5]


def test_tensor_same_count_per_axis():
    g = parse_grid("tensor:3", LO, HI)
    assert g.points.shape == (9, 2) and len(g) == 9 and g.dim == 2
    # C order: last axis fastest; ids are row numbers
    np.testing.assert_array_equal(g.points[:3], [[-1.5, -1.5], [-1.5, 0.0], [-1.5, 1.5]])
    np.testing.assert_array_equal(g.points[-1], [1.5, 1.5])
    assert len({tuple(p) for p in g.points}) == 9


def test_tensor_per_axis_and_single_point():
    g = parse_grid("tensor:4x2", LO, HI)
    assert g.points.shape == (8, 2)
    np.testing.assert_allclose(np.unique(g.points[:, 0]), np.linspace(-1.5, 1.5, 4))
    np.testing.assert_allclose(np.unique(g.points[:, 1]), [-1.5, 1.5])
    np.testing.assert_array_equal(tensor_grid([0, 2], [2, 4], 1), [[1.0, 3.0]])
    with pytest.raises(SpecError, match="gives 3 counts for a 2-dimensional"):
        parse_grid("tensor:2x2x2", LO, HI)
    with pytest.raises(SpecError, match="≥ 1"):
        parse_grid("tensor:0", LO, HI)


@pytest.mark.parametrize("kind", ["sobol", "halton"])
def test_qmc_is_deterministic_inside_and_spread(kind):
    a = parse_grid(f"{kind}:64", LO, HI).points
    b = parse_grid(f"{kind}:64", LO, HI).points
    np.testing.assert_array_equal(a, b)
    assert a.shape == (64, 2) and np.all(a >= -1.5) and np.all(a <= 1.5)
    # low discrepancy: every quadrant gets a fair share (a bad sequence would cluster)
    counts = [np.sum((np.sign(a[:, 0]) == sx) & (np.sign(a[:, 1]) == sy)) for sx in (-1, 1) for sy in (-1, 1)]
    assert min(counts) >= 12
    assert not np.array_equal(a, qmc_grid(kind, LO, HI, 64, seed=1))
    assert parse_grid(f"{kind}:10", LO, HI).points.shape == (10, 2)  # non powers of two are fine


def test_points_csv_and_npy(tmp_path):
    csv = tmp_path / "pts.csv"
    csv.write_text("# x1, x2\n0.1, 0.2\n\n-1.0,1.0  # a comment\n")
    g = parse_grid(f"points:{csv}", LO, HI)
    np.testing.assert_array_equal(g.points, [[0.1, 0.2], [-1.0, 1.0]])
    npy = tmp_path / "pts.npy"
    np.save(npy, np.array([[0.5, 0.5], [0.0, -0.5], [1.0, 1.0]]))
    assert parse_grid(f"points:{npy}", LO, HI).points.shape == (3, 2)


def test_bad_point_files(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("0.1,0.2\n0.3,abc\n")
    with pytest.raises(SpecError, match="line 2"):
        parse_grid(f"points:{bad}", LO, HI)
    ragged = tmp_path / "ragged.csv"
    ragged.write_text("0.1,0.2\n0.3\n")
    with pytest.raises(SpecError, match="same number"):
        parse_grid(f"points:{ragged}", LO, HI)
    wide = tmp_path / "wide.csv"
    wide.write_text("0.1,0.2,0.3\n")
    with pytest.raises(SpecError, match="3 values per state"):
        parse_grid(f"points:{wide}", LO, HI)
    with pytest.raises(SpecError, match="does not exist"):
        parse_grid(f"points:{tmp_path / 'nope.csv'}", LO, HI)
    txt = tmp_path / "p.txt"
    txt.write_text("1,2")
    with pytest.raises(SpecError, match=".csv or .npy"):
        parse_grid(f"points:{txt}", LO, HI)


def test_points_outside_the_domain_are_refused_unless_widened(tmp_path):
    f = tmp_path / "far.csv"
    f.write_text("0,0\n3,0\n")
    with pytest.raises(SpecError, match=r"point 1 = \[3.0, 0.0\] is outside the domain"):
        parse_grid(f"points:{f}", LO, HI)
    assert len(parse_grid(f"points:{f}", [-5, -5], [5, 5])) == 2


@pytest.mark.parametrize("bad", ["", "tensor", "tensor:", "tensor:3y3", "grid:9", "sobol:", "sobol:-4", "points:", "random:5"])
def test_bad_spellings_list_the_valid_ones(bad):
    with pytest.raises(SpecError) as info:
        parse_grid(bad, LO, HI)
    assert SPELLINGS in str(info.value)


def test_bad_domain():
    with pytest.raises(SpecError, match=r"low\[1\] = 2.0 is above"):
        parse_grid("tensor:2", [0, 2], [1, 1])
    with pytest.raises(SpecError, match="finite"):
        parse_grid("tensor:2", [0, -np.inf], [1, 1])
