"""Eviction from the build cache: stale files (another version key) are found by their
header, the directory cap removes stale files first and then the least recently used,
a hit counts as a use, and ``rtlib cache`` reports and prunes."""

from __future__ import annotations

import json
import os
import time

import casadi as ca
import pytest
from typer.testing import CliRunner

from clients.cli.app import app
from offline import buildcache


def _fn(scale: float) -> ca.Function:
    x = ca.SX.sym("x")
    return ca.Function("f", [x], [scale * x**2])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("RTLIB_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("RTLIB_CACHE_LIMIT_MB", "1000")
    monkeypatch.setattr(buildcache, "_BYTES_PER_BUILD_SECOND", float("inf"))
    return tmp_path


def _store(i: int, used: float) -> os.PathLike:
    """Build and store function i; its file's last use is set to ``used``."""
    before = set(buildcache.entries())
    buildcache.cached_function({"role": f"test.prune.{i}"}, lambda: _fn(float(i)))
    (new,) = set(buildcache.entries()) - before
    os.utime(new.path, (used, used))
    return new.path


def _make_stale(path) -> None:
    """Rewrite a file's header with another version key, as an older rtlib would have."""
    data = path.read_bytes()
    magic = buildcache._MAGIC
    end = data.index(b"\n", len(magic))
    header = json.loads(data[len(magic):end])
    header["version"] = {**header["version"], "rtlib": "0.0.0-old"}
    mtime = path.stat().st_mtime
    path.write_bytes(magic + json.dumps(header, sort_keys=True).encode() + data[end:])
    os.utime(path, (mtime, mtime))


def test_entries_tell_stale_from_current_by_header(cache):
    now = time.time()
    a, b = _store(1, now - 30), _store(2, now - 20)
    _make_stale(a)
    (cache / "not-a-cache.casadi").write_bytes(b"garbage")
    by_path = {e.path: e for e in buildcache.entries(cache)}
    assert by_path[a].stale and not by_path[b].stale and by_path[cache / "not-a-cache.casadi"].stale
    assert [e.path for e in buildcache.entries(cache)][0] == a  # least recently used first


def test_prune_removes_stale_then_least_recently_used_down_to_the_cap(cache):
    now = time.time()
    paths = [_store(i, now - 100 + 10 * i) for i in range(4)]  # paths[0] used longest ago
    _make_stale(paths[3])  # the newest file is stale: it goes first all the same
    size = paths[0].stat().st_size
    result = buildcache.prune(cache, limit_bytes=2.5 * size, stale=False)
    left = {e.path for e in buildcache.entries(cache)}
    assert left == {paths[1], paths[2]}
    assert result.removed == 2 and result.kept == 2
    # a hit makes a file recent: paths[1] is loaded now, so paths[2] is the one evicted
    buildcache.cached_function({"role": "test.prune.1"}, lambda: pytest.fail("must load, not build"))
    buildcache.prune(cache, limit_bytes=1.5 * size, stale=False)
    assert {e.path for e in buildcache.entries(cache)} == {paths[1]}


def test_a_write_over_the_cap_evicts_but_keeps_the_new_file(cache, monkeypatch):
    now = time.time()
    first = _store(1, now - 50)
    monkeypatch.setenv("RTLIB_CACHE_LIMIT_MB", str(first.stat().st_size * 1.5 / 1e6))
    second = _store(2, now)
    assert {e.path for e in buildcache.entries(cache)} == {second}
    # a stale file below the cap stays (another checkout may still use it): no thrashing
    monkeypatch.setenv("RTLIB_CACHE_LIMIT_MB", "1000")
    _make_stale(second)
    third = _store(3, now)
    assert {e.path for e in buildcache.entries(cache)} == {second, third}


def test_bad_limit_names_the_variable(cache, monkeypatch):
    monkeypatch.setenv("RTLIB_CACHE_LIMIT_MB", "lots")
    with pytest.raises(ValueError, match="RTLIB_CACHE_LIMIT_MB"):
        buildcache.limit_bytes()


def test_cli_reports_and_prunes(cache):
    now = time.time()
    a, b = _store(1, now - 30), _store(2, now - 20)
    _make_stale(a)
    runner = CliRunner()
    out = runner.invoke(app, ["cache", "info"])
    assert out.exit_code == 0, out.output
    assert "files      2" in out.output and "stale      1" in out.output
    out = runner.invoke(app, ["cache", "prune"])
    assert out.exit_code == 0 and "removed 1 files" in out.output
    assert [e.path for e in buildcache.entries(cache)] == [b]
    out = runner.invoke(app, ["cache", "prune", "--all"])
    assert "removed 1 files" in out.output and not buildcache.entries(cache)
    out = runner.invoke(app, ["cache", "prune", "--limit-mb", "-1"])
    assert out.exit_code == 2 and "--limit-mb" in out.output
