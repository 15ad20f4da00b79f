"""Compiled (jit) piece functions: same numbers as the SX virtual machine, no files left
in the working directory."""

import numpy as np
import pytest

from offline.finegrid import FineGrid, interval_function, jit_available
from offline.systems import get_system

pytestmark = pytest.mark.skipif(not jit_available(), reason="no C compiler on the PATH")


def test_compiled_piece_matches_and_keeps_the_working_directory_clean(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    pr = get_system("toy2d").problem(nodes=8)
    grid = FineGrid(pr.horizon, intervals=150, substeps=2)
    model = pr.models[0]
    vm = interval_function(pr, model, grid, jit=False)
    compiled = interval_function(pr, model, grid, jit=True)
    args = [np.array([0.3, -0.2]), np.linspace(-1, 1, pr.nu * grid.n_stage), np.array([0.1]), np.array([0.05]), 0.4]
    for a, b in zip(vm(*args), compiled(*args)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-14)
    # derivatives are compiled too, on first use
    jac_vm, jac_c = vm.jacobian(), compiled.jacobian()
    out = [np.zeros(2), np.zeros(1)]
    np.testing.assert_allclose(np.asarray(jac_c(*args, *out)[0]), np.asarray(jac_vm(*args, *out)[0]), rtol=1e-10)
    assert list(tmp_path.iterdir()) == []
