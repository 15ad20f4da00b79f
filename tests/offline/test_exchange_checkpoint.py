"""Exchange checkpoints on toy2d: a solve stopped at its round cap resumes and, once
certified, removes its checkpoint."""

from __future__ import annotations

import numpy as np
import pytest

from offline.solvers import make_solver
from offline.systems import get_system

X0 = np.array([0.8, -0.6])


def test_a_certified_resumed_solve_removes_its_checkpoint(tmp_path):
    toy = get_system("toy2d").problem("single", nodes=20)
    ck = tmp_path / "toy.npz"
    first = make_solver("exchange", max_rounds=1).build(toy).solve(X0, checkpoint=ck)
    assert first.message.startswith("round cap 1 reached") and ck.exists()
    whole = make_solver("exchange", max_rounds=6).build(toy).solve(X0)
    rest = make_solver("exchange", max_rounds=6).build(toy).solve(X0, checkpoint=ck)
    assert rest.status == "certified" == whole.status, rest.message
    assert rest.extras["rounds"] == whole.extras["rounds"] and not ck.exists()
    assert rest.cost == pytest.approx(whole.cost, rel=1e-5)
