"""The server stands on library_db alone, and indexes a library by its typed mesh columns."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from library_db import init_db, load_library, make_engine
from server.index import IndexOptions, LibraryIndex
from server_helpers import tensor_grid, write_library

ROOT = Path(__file__).parents[2]


def test_server_modules_import_no_offline_code():
    code = (
        "import sys, server.app, server.registry, server.index, server.settings; "
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('offline', 'clients', 'casadi')); "
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True, env={"PYTHONPATH": str(ROOT)})
    assert out.stdout.strip() == ""


def test_index_takes_the_mesh_from_the_library_columns(tmp_path):
    eng = init_db(make_engine(tmp_path / "lib.sqlite"))
    write_library(eng, "syn", tensor_grid(2, 3), N=7)
    data = load_library(eng, "syn")
    assert (data.nodes, data.intervals) == (7, 1)
    index = LibraryIndex.from_library(data, IndexOptions())
    assert (index.nodes, index.intervals, index.info.intervals) == (7, 1, 1)
    # clipping bounds of the tangent blend come from the u_lb/u_ub columns
    np.testing.assert_array_equal(index._u_lb, [-100.0])
    data.nodes = 5  # a recorded mesh that does not fit the stored node times
    with pytest.raises(ValueError, match=r"^nodes: library 'syn' records 1 x 5 LGL nodes but stores 7 node times"):
        LibraryIndex.from_library(data, IndexOptions())
    eng.dispose()
