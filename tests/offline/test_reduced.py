"""Reduced nominal NLP (kinematic states eliminated) and coarse-to-fine initialisation."""

from __future__ import annotations

import numpy as np
import pytest

from offline.problem import SpecError
from offline.solvers import make_solver
from offline.solvers.coarse_to_fine import coarse_to_fine
from offline.solvers.reduced import ReducedNominal, kinematic_structure
from offline.systems import get_system, kr5


def test_structure_found_from_the_right_hand_side():
    ks = kinematic_structure(get_system("toy2d").problem("single").nominal)
    assert ks.free == (0,) and ks.derived == ((1, 0),) and ks.clocks == ()
    nom, filt = kr5.SYSTEM.problem("mm_filter", nodes=5).models
    ks = kinematic_structure(nom)
    assert ks.free == tuple(range(6)) and ks.derived == tuple((6 + k, k) for k in range(6)) and ks.clocks == (12,)
    ks = kinematic_structure(filt)  # the filter's ẏ states are derived from its y states
    assert ks.clocks == (12,) and len(ks.free) == 12
    assert ((14, 13), (16, 15)) == tuple(p for p in ks.derived if p[0] in (14, 16))


@pytest.mark.parametrize("nodes,intervals", [(20, 1), (8, 3)])
def test_reduced_nlp_is_the_same_problem(nodes, intervals):
    pr = get_system("toy2d").problem("single", nodes=nodes, intervals=intervals)
    full = make_solver("nominal", certify=False).build(pr)
    red = ReducedNominal(certify=False).build(pr)
    assert red.nlp["x"].size1() == full.nlp["x"].size1() - full.col.n  # x₂ is gone
    a, b = full.solve([1.0, 1.0]), red.solve([1.0, 1.0])
    assert a.success and b.success, (a.message, b.message)
    assert abs(a.cost - b.cost) < 1e-7 * abs(a.cost)
    np.testing.assert_allclose(b.x[0], a.x[0], atol=1e-5)
    np.testing.assert_allclose(b.u, a.u, atol=1e-4)
    # x₂ is rebuilt as D·x₁, and the initial condition on it still holds
    assert abs(b.x[0][0, 1] - 1.0) < 1e-8


def test_coarse_to_fine_seeds_the_fine_solve():
    pr = get_system("toy2d").problem("single", nodes=30)
    c2f = coarse_to_fine(make_solver("nominal", certify=False), pr, coarse_nodes=8)
    sol = c2f.solve([1.0, 1.0])
    direct = make_solver("nominal", certify=False).build(pr).solve([1.0, 1.0])
    assert sol.success and sol.extras["coarse"]["used"] and sol.extras["coarse"]["nodes"] == 8
    assert abs(sol.cost - direct.cost) < 1e-6
    assert sol.iterations <= direct.iterations
    with pytest.raises(SpecError, match="coarse_nodes"):
        coarse_to_fine(make_solver("nominal"), pr, coarse_nodes=30)
