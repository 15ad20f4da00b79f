"""The on-disk build cache (offline.buildcache): cached builds solve bit-identically,
corrupt or stale files are rebuilt, concurrent writers leave one valid file, keys are
the same in every process and differ when a model's function does."""

from __future__ import annotations

import multiprocessing as mp
import subprocess
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from offline import buildcache
from offline.solvers import make_solver
from offline.systems import get_system


def _problem(**overrides):
    return get_system("toy2d").problem("single", **overrides)


def _files(root: Path) -> list[Path]:
    return sorted(root.glob("*.casadi"))


def _square(x_scale: float = 2.0) -> ca.Function:
    x = ca.SX.sym("x")
    return ca.Function("sq", [x], [x_scale * x**2])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("RTLIB_CACHE_DIR", str(tmp_path))
    for k in buildcache.STATS:
        monkeypatch.setitem(buildcache.STATS, k, 0 if isinstance(buildcache.STATS[k], int) else 0.0)
    # store every build here, however quick (the policy has its own test)
    monkeypatch.setattr(buildcache, "_BYTES_PER_BUILD_SECOND", float("inf"))
    return tmp_path


def _solve(name: str, **options):
    return make_solver(name, certify=False, **options).build(_problem(nodes=20)).solve([1.0, 1.0])


@pytest.mark.parametrize("name,options", [("nominal", {}), ("mcp", {}), ("exchange", {"graph": "mx", "max_rounds": 3})])
def test_cached_build_solves_bit_identically(cache, monkeypatch, name, options):
    monkeypatch.setenv("RTLIB_CACHE_DIR", "off")
    plain = _solve(name, **options)
    assert not _files(cache)
    monkeypatch.setenv("RTLIB_CACHE_DIR", str(cache))
    cold = _solve(name, **options)
    misses = buildcache.STATS["misses"]
    assert misses >= 1 and buildcache.STATS["hits"] == 0 and _files(cache)
    warm = _solve(name, **options)  # a new problem object: nothing shared but the files
    assert buildcache.STATS["hits"] == misses and buildcache.STATS["misses"] == misses
    for sol in (cold, warm):
        assert sol.status == plain.status
        assert sol.cost == plain.cost
        assert sol.iterations == plain.iterations
        assert np.array_equal(sol.u, plain.u)


def test_corrupt_file_is_rebuilt(cache):
    key = {"role": "test.corrupt"}
    first = buildcache.cached_function(key, _square)
    (path,) = _files(cache)
    data = path.read_bytes()
    for broken in (data[: len(data) // 2], data[:-10] + b"0123456789", b"garbage"):
        path.write_bytes(broken)
        fn = buildcache.cached_function(key, _square)
        assert float(fn(3.0)) == float(first(3.0)) == 18.0
        assert path.read_bytes() == data  # rewritten whole
    assert buildcache.STATS["rebuilt"] == 3 and buildcache.STATS["hits"] == 0
    buildcache.cached_function(key, lambda: pytest.fail("a valid file must not be rebuilt"))
    assert buildcache.STATS["hits"] == 1


def test_stale_version_is_rebuilt(cache, monkeypatch):
    key = {"role": "test.stale"}
    buildcache.cached_function(key, _square)
    monkeypatch.setattr(buildcache, "version_key", lambda: {"format": -1, "rtlib": "old", "casadi": "old"})
    fn = buildcache.cached_function(key, lambda: _square(5.0))
    assert float(fn(1.0)) == 5.0 and buildcache.STATS["rebuilt"] == 1
    assert len(_files(cache)) == 1  # the stale file was replaced, not kept beside the new one


def test_failed_signature_check_rebuilds(cache):
    key = {"role": "test.check"}
    buildcache.cached_function(key, _square)
    fn = buildcache.cached_function(key, lambda: _square(3.0), check=lambda f: f.name() == "other")
    assert float(fn(1.0)) == 3.0 and buildcache.STATS["hits"] == 0


def test_cache_off_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("RTLIB_CACHE_DIR", "off")
    assert buildcache.cache_dir() is None
    monkeypatch.chdir(tmp_path)
    buildcache.cached_function({"role": "test.off"}, _square)
    assert not list(tmp_path.rglob("*"))


def _slow_writer(root: str, scale: float, done) -> None:
    import os

    os.environ["RTLIB_CACHE_DIR"] = root

    def build():
        time.sleep(0.3)  # both processes are inside the build at the same time
        x = ca.SX.sym("x", 200)
        return ca.Function("big", [x], [ca.sum1(ca.sin(x) * scale)])

    buildcache.cached_function({"role": "test.concurrent"}, build)
    done.put(scale)


def test_concurrent_writers_leave_one_valid_file(cache):
    ctx = mp.get_context("spawn")
    done = ctx.Queue()
    procs = [ctx.Process(target=_slow_writer, args=(str(cache), 1.0, done)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    assert sorted([done.get(timeout=5), done.get(timeout=5)]) == [1.0, 1.0]
    assert len(_files(cache)) == 1 and not list(cache.glob("*.tmp"))
    fn = buildcache.cached_function({"role": "test.concurrent"}, lambda: pytest.fail("must load the written file"))
    assert float(fn(np.ones(200))) == pytest.approx(200 * np.sin(1.0))


def _key_hash(problem, spec) -> str:
    from library_db.identity import config_hash

    return config_hash(buildcache.build_key(problem, spec, "role"))


def test_keys_agree_across_processes_and_follow_the_model():
    spec = make_solver("mcp")
    here = _key_hash(_problem(nodes=20), spec)
    code = ("from offline.solvers import make_solver; from offline.systems import get_system; "
            "from offline import buildcache; from library_db.identity import config_hash; "
            "p = get_system('toy2d').problem('single', nodes=20); "
            "print(config_hash(buildcache.build_key(p, make_solver('mcp'), 'role')))")
    child = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert child.stdout.strip() == here
    assert _key_hash(_problem(nodes=21), spec) != here
    assert _key_hash(_problem(nodes=20), make_solver("mcp", eps=1e-5)) != here
    # same spec, another model function: another key
    pr = _problem(nodes=20)
    m = pr.models[0]
    x, u, w, th, t = (ca.SX.sym(n, m.f.size1_in(i)) for i, n in enumerate(("x", "u", "w", "theta", "t")))
    f2 = ca.Function("f", [x, u, w, th, t], [m.f(x, u, w, th, t) * 1.5], m.f.name_in(), m.f.name_out())
    other = type(pr)(**{**pr.__dict__, "models": (type(m)(**{**m.__dict__, "f": f2}),), "extras": {}})
    assert _key_hash(other, spec) != here


def test_builds_not_worth_storing_are_not_stored(cache, monkeypatch):
    x = ca.SX.sym("x", 50)
    big = lambda: ca.Function("big", [x], [ca.sum1(ca.sin(x) * ca.cos(x))])  # noqa: E731
    est = buildcache.estimated_bytes(big())
    assert 0.5 * len(big().serialize()) < est < 2 * len(big().serialize())
    monkeypatch.setenv("RTLIB_CACHE_MAX_MB", str(est / 2e6))  # above the size cap
    buildcache.cached_function({"role": "test.cap"}, big)
    assert not _files(cache) and buildcache.STATS["not_stored"] == 1
    monkeypatch.setenv("RTLIB_CACHE_MAX_MB", str(est * 2 / 1e6))
    monkeypatch.setattr(buildcache, "_BYTES_PER_BUILD_SECOND", est / 0.1)  # worth it from a 0.1 s build

    def slow(seconds):
        time.sleep(seconds)
        return big()

    buildcache.cached_function({"role": "test.cap"}, lambda: slow(0.0))
    assert not _files(cache) and buildcache.STATS["not_stored"] == 2
    buildcache.cached_function({"role": "test.cap"}, lambda: slow(0.3))
    assert len(_files(cache)) == 1 and buildcache.STATS["not_stored"] == 2


class _Twice(ca.Callback):
    def __init__(self):
        ca.Callback.__init__(self)
        self.construct("twice", {})

    def eval(self, args):
        return [2 * args[0]]


def test_a_model_casadi_cannot_serialise_is_not_cached(cache):
    pr = _problem(nodes=20)
    m = pr.models[0]
    cb = _Twice()
    other = type(pr)(**{**pr.__dict__, "models": (type(m)(**{**m.__dict__, "h": cb}),), "extras": {}})
    assert buildcache.build_key(other, make_solver("nominal"), "role") is None
    buildcache.cached_function(None, _square)
    assert not _files(cache) and buildcache.STATS["misses"] == 0
