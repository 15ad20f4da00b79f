"""Compiled functions in the build cache: a second process loads the shared library
instead of compiling it and gets the same numbers; a changed expression compiles anew;
the libraries are evicted and pruned with the other files."""

import json
import os
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from offline import buildcache
from offline.buildcache import compiled_function, compiler_available

pytestmark = pytest.mark.skipif(not compiler_available(), reason="no C compiler on the PATH")

ROOT = Path(__file__).resolve().parents[2]


def _fn(scale: float = 1.0) -> ca.Function:
    x, c = ca.SX.sym("x", 3), ca.SX.sym("c", 2)
    y = ca.vertcat(ca.sin(x[0]) * x[1] * c[0] * scale, x[2] ** 2 + c[1] * ca.exp(x[0]))
    return ca.Function("toy_piece", [x, c], [y])


def _values(fn: ca.Function) -> list[float]:
    """Outputs and the gradient of a mapped call (through the compiled reverse derivative)."""
    X = ca.MX.sym("X", 3, 4)
    C = ca.DM([[1.0, 2.0, -1.0, 0.5], [0.3, -0.2, 0.1, 0.0]])
    J = ca.sum1(ca.sum2(fn.map(4)(X, C)))
    grad = ca.Function("grad", [X], [J, ca.gradient(J, X)])
    xv = np.array([[0.1, -0.4, 0.7, 1.2], [0.5, 0.2, -0.3, 0.9], [-1.0, 0.4, 0.8, 0.1]])
    return [float(v) for out in grad(xv) for v in np.asarray(out).ravel()]


_CHILD = """
import json, sys
sys.path.insert(0, {root!r})
sys.path.insert(0, {here!r})
from test_build_cache_compiled import _fn, _values
from offline import buildcache
fn = buildcache.compiled_function(_fn({scale}))
print(json.dumps({{"values": _values(fn), "hits": buildcache.STATS["compiled_hits"],
                  "misses": buildcache.STATS["compiled_misses"], "rebuilt": buildcache.STATS["rebuilt"]}}))
"""


def _child(cache: Path, scale: float = 1.0) -> dict:
    code = _CHILD.format(root=str(ROOT), here=str(Path(__file__).parent), scale=scale)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "RTLIB_CACHE_DIR": str(cache)}, cwd=str(cache.parent))
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_second_process_loads_the_library_and_gets_the_same_numbers(tmp_path):
    cache = tmp_path / "cache"
    first = _child(cache)
    assert (first["hits"], first["misses"]) == (0, 1)
    (lib,) = cache.glob("*.so")
    second = _child(cache)
    assert (second["hits"], second["misses"]) == (1, 0)
    assert second["values"] == first["values"]  # bit for bit
    np.testing.assert_allclose(first["values"], _values(_fn()), rtol=1e-14, atol=1e-15)  # = the SX function
    assert list(cache.glob("*.tmp")) == [] and list(cache.glob("*.c")) == []
    changed = _child(cache, scale=1.5)  # another expression under the same name
    assert (changed["hits"], changed["misses"]) == (0, 1)
    assert changed["values"] != first["values"]
    assert len(list(cache.glob("*.so"))) == 2 and lib.exists()


def test_other_flags_compile_anew(tmp_path, monkeypatch):
    monkeypatch.setenv("RTLIB_CACHE_DIR", str(tmp_path))
    before = dict(buildcache.STATS)
    compiled_function(_fn(2.0))
    compiled_function(_fn(2.0), flags=("-O1",))
    compiled_function(_fn(2.0))
    assert buildcache.STATS["compiled_misses"] - before["compiled_misses"] == 2
    assert buildcache.STATS["compiled_hits"] - before["compiled_hits"] == 1
    assert len(list(tmp_path.glob("*.so"))) == 2


def test_libraries_are_evicted_by_the_size_cap_and_pruned_when_stale(tmp_path, monkeypatch):
    monkeypatch.setenv("RTLIB_CACHE_DIR", str(tmp_path))
    compiled_function(_fn(3.0))
    (old,) = tmp_path.glob("*.so")
    os.utime(old, (1e9, 1e9))  # long unused
    compiled_function(_fn(4.0))
    by_path = {e.path: e for e in buildcache.entries(tmp_path)}
    assert old in by_path and not by_path[old].stale and len(by_path) == 2
    size = max(e.bytes for e in by_path.values())
    buildcache.prune(tmp_path, limit_bytes=1.5 * size, stale=False)
    left = [e.path for e in buildcache.entries(tmp_path)]
    assert old not in left and len(left) == 1
    # a library of another CasADi version or compiler (another tag in its name) is stale
    (kept,) = left
    other = kept.with_name(kept.stem.split("-")[0] + "-000000000000.so")
    other.write_bytes(kept.read_bytes())
    assert {e.path: e.stale for e in buildcache.entries(tmp_path)} == {kept: False, other: True}
    buildcache.prune(tmp_path)
    assert [e.path for e in buildcache.entries(tmp_path)] == [kept]


def test_with_the_cache_off_it_still_compiles(monkeypatch):
    monkeypatch.setenv("RTLIB_CACHE_DIR", "off")
    fn = compiled_function(_fn(5.0))
    np.testing.assert_allclose(_values(fn), _values(_fn(5.0)), rtol=1e-14, atol=1e-15)


_BR_CHILD = """
import json, sys
sys.path.insert(0, {root!r})
import numpy as np
from offline import buildcache
from offline.certify import BestResponse
from offline.solvers import make_solver
from offline.systems import get_system
pr = get_system("toy2d").problem(nodes=12)
sol = make_solver("nominal", certify=False).build(pr).solve(np.array([1.0, 1.0]))
res = BestResponse(pr, graph="pieces", jit={jit}, cold_starts="nominal,theta_ub").solve(sol.x0, sol.t, sol.u)
print(json.dumps({{"per_start": res.per_start, "iterations": res.per_start_iterations, "times": res.per_start_times,
                  "hits": buildcache.STATS["compiled_hits"], "misses": buildcache.STATS["compiled_misses"]}}))
"""


def test_a_compiled_certificate_in_a_second_process_loads_its_pieces(tmp_path):
    """The best response's compiled pieces: compiled by the first process, loaded by the
    second, with the same worst cases to the bit, and those of the uncompiled graph."""
    cache = tmp_path / "cache"
    runs = []
    for jit in (True, True, False):
        code = _BR_CHILD.format(root=str(ROOT), jit=jit)
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                             env={**os.environ, "RTLIB_CACHE_DIR": str(cache)}, cwd=str(tmp_path))
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    first, second, vm = runs
    assert first["misses"] == 2 and first["hits"] == 0  # the grid piece's fn and jac (hess stays SX)
    assert second["misses"] == 0 and second["hits"] == 2
    assert second["per_start"] == first["per_start"] and second["iterations"] == first["iterations"]
    np.testing.assert_allclose(first["per_start"], vm["per_start"], rtol=1e-9)
    # each start's CPU time, and within it the NLP functions' (the rest is IPOPT's own)
    for run in runs:
        assert len(run["times"]) == len(run["per_start"]) == 2
        for t in run["times"]:
            parts = [t[k] for k in ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")]
            assert all(p >= 0.0 for p in parts) and t["total"] > 0.0
            assert sum(parts) <= t["total"] * 1.05 + 1e-3


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty"])
def test_a_damaged_library_is_compiled_again_not_loaded(tmp_path, damage):
    """A stored library cut short (a full disk, a killed copy), overwritten with other bytes
    or empty: the next process finds it unloadable, compiles it again into the same place
    and gets the numbers of the SX function."""
    cache = tmp_path / "cache"
    first = _child(cache, scale=6.0)
    (lib,) = cache.glob("*.so")
    good = lib.read_bytes()
    lib.write_bytes({"truncated": good[: len(good) // 3], "garbage": b"\x7fELF" + b"\xab" * 4000,
                     "empty": b""}[damage])
    again = _child(cache, scale=6.0)
    assert (again["hits"], again["misses"], again["rebuilt"]) == (0, 1, 1)
    assert again["values"] == first["values"]
    np.testing.assert_allclose(again["values"], _values(_fn(6.0)), rtol=1e-14, atol=1e-15)
    (lib2,) = cache.glob("*.so")
    assert lib2 == lib and lib.stat().st_size == len(good)
    assert list(cache.glob("*.tmp")) == []
    third = _child(cache, scale=6.0)  # and the rebuilt one is loaded
    assert (third["hits"], third["misses"], third["rebuilt"]) == (1, 0, 0)


def test_the_key_names_the_expression_and_the_flags_not_the_object(tmp_path, monkeypatch):
    """The same expression built twice (two Function objects) is one library; another
    constant in it, another output or another flag is another library."""
    monkeypatch.setenv("RTLIB_CACHE_DIR", str(tmp_path))
    before = dict(buildcache.STATS)
    compiled_function(_fn(8.0))
    compiled_function(_fn(8.0))  # a fresh, equal Function
    assert buildcache.STATS["compiled_misses"] - before["compiled_misses"] == 1
    assert buildcache.STATS["compiled_hits"] - before["compiled_hits"] == 1
    compiled_function(_fn(8.0 + 1e-12))  # a constant changed in its last digits
    x, c = ca.SX.sym("x", 3), ca.SX.sym("c", 2)
    compiled_function(ca.Function("toy_piece", [x, c], [ca.sin(x[0]) * x[1] * c[0] * 8.0]))
    compiled_function(_fn(8.0), flags=("-O0", "-g"))
    compiled_function(_fn(8.0), derivatives=False)
    assert buildcache.STATS["compiled_misses"] - before["compiled_misses"] == 5
    assert len(list(tmp_path.glob("*.so"))) == 5
    # a function without derivatives in its library is still a working function
    fn = compiled_function(_fn(8.0), derivatives=False)
    np.testing.assert_allclose(np.asarray(fn([0.1, 0.2, 0.3], [1.0, 2.0])).ravel(),
                               np.asarray(_fn(8.0)([0.1, 0.2, 0.3], [1.0, 2.0])).ravel(), rtol=1e-14)
