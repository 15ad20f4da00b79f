"""On-disk cache of built CasADi functions (NLP solvers and their derivatives), so that a
fresh process does not rebuild the graphs of a problem it has seen.

A built function is stored under a key: a JSON dict naming what was built (the problem's
spec and a fingerprint of its models' functions, the solver's canonical settings, the
role of the function, its options and sizes). The file holds a header (format, version
key, the key itself, a SHA-256 of the payload) and CasADi's own serialisation
(``Function.serialize``). A file whose header, checksum or loaded signature does not
match is rebuilt and overwritten; files are written to a temporary name and renamed
into place, so concurrent writers never leave a partial file.

Settings: ``RTLIB_CACHE_DIR`` is the directory (default ``$XDG_CACHE_HOME/rtlib`` or
``~/.cache/rtlib``); ``off`` disables the cache. ``RTLIB_CACHE_MAX_MB`` (default 512) caps
the estimated size of one stored function. A build larger than that, or so large for its
build time that loading it would not be clearly faster than building it (a fully
inlined SX graph), is not serialised at all. ``RTLIB_CACHE_LIMIT_MB`` (default 4096) caps
the whole directory: after a write that takes it over the cap, files of another version
key go first (stale after an upgrade or a source edit: this version never reads them),
then the least recently used. ``rtlib cache prune`` removes every stale file at once.

Callers::

    solver = cached_nlpsol("mcp", "ipopt", nlp, opts, key=build_key(problem, spec, "mcp"))
    fn = cached_function(key, lambda: ca.Function(...))
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from library_db.identity import canonical_json

#: Layout of a cache file; bump it when the header or the key's meaning changes.
CACHE_FORMAT = 1
_MAGIC = b"RTLIB-BUILD-CACHE\n"

#: Bytes of CasADi's serialisation per SX instruction, roughly (for the size cap).
_BYTES_PER_INSTRUCTION = 80
#: A build is stored only when it took at least one second per this many bytes of its
#: serialisation: loading must be clearly cheaper than building (CasADi deserialises large
#: SX graphs at a rate comparable to building them, so storing those gains nothing).
_BYTES_PER_BUILD_SECOND = 8e6

#: Hits, misses, rebuilds and builds not worth storing, in this process (benchmarks, tests).
STATS = {"hits": 0, "misses": 0, "rebuilt": 0, "not_stored": 0, "load_s": 0.0, "build_s": 0.0, "save_s": 0.0}


def cache_dir() -> Path | None:
    """The cache directory from ``RTLIB_CACHE_DIR``; None when it is ``off``."""
    value = os.environ.get("RTLIB_CACHE_DIR")
    if value is not None and value.strip().lower() in ("off", "0", "none", "false", ""):
        return None
    if value:
        return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rtlib"


@functools.cache
def _version_key() -> tuple:
    try:
        from importlib.metadata import version

        rtlib = version("rtlib")
    except Exception:  # not installed (a bare checkout)
        rtlib = "unknown"
    return (("format", CACHE_FORMAT), ("rtlib", rtlib), ("casadi", ca.__version__), ("source", _source_digest()))


def _source_digest() -> str:
    """SHA-256 over the Python sources of the packages that build NLPs (offline and
    library_db): an edited transcription invalidates its stored builds even when the
    version number stays."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in ("offline", "library_db"):
        for path in sorted((root / pkg).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def version_key() -> dict:
    """What invalidates every stored build: the cache format, rtlib's and CasADi's versions
    and a digest of the sources that build NLPs."""
    return dict(_version_key())


def max_bytes() -> float:
    """The size cap of one stored function from ``RTLIB_CACHE_MAX_MB``."""
    value = os.environ.get("RTLIB_CACHE_MAX_MB", "512")
    try:
        return float(value) * 1e6
    except ValueError:
        raise ValueError(f"RTLIB_CACHE_MAX_MB: expected a number of megabytes, got {value!r}") from None


def estimated_bytes(fn: ca.Function) -> int:
    """Size of ``fn``'s serialisation estimated from its instructions and those of the
    functions it holds (an NLP solver's derivatives), without serialising it."""
    n = 0
    for f in [fn] + [fn.get_function(name) for name in fn.get_function()]:
        try:
            n += int(f.n_instructions())
        except RuntimeError:  # a function without an instruction list (a plugin)
            pass
    return n * _BYTES_PER_INSTRUCTION


def _fingerprint(value) -> str:
    return hashlib.sha256(value.encode() if isinstance(value, str) else value).hexdigest()


def problem_fingerprint(problem) -> dict | None:
    """The problem's spec plus a hash of each model's CasADi functions and arrays (a model
    built by other code under the same spec gets another key); None when a model function
    cannot be stored and read back. Memoised on the problem."""
    if "_build_fingerprint" not in problem.extras:
        models = []
        try:
            for m in problem.models:
                arrays = b"".join(np.ascontiguousarray(a, float).tobytes() for a in (m.x_lb, m.x_ub, m.P, m.lift))
                f, h = m.f.serialize(), m.h.serialize()
                for text in (f, h):  # a Python callback serialises but cannot be read back
                    ca.Function.deserialize(text)
                models.append({"name": m.name, "uses_theta": m.uses_theta, "states": list(m.state_names),
                               "f": _fingerprint(f), "h": _fingerprint(h), "arrays": _fingerprint(arrays)})
            memo = {"spec": problem.spec.model_dump(mode="json"), "models": models}
        except RuntimeError:  # a model function CasADi cannot store
            memo = None
        problem.extras["_build_fingerprint"] = memo
    return problem.extras["_build_fingerprint"]


def build_key(problem, spec, role: str, **extra) -> dict | None:
    """Key of one build: the problem's fingerprint, the solver's canonical settings
    (``spec`` may be None), the role (which function of the solver) and ``extra``.
    None (do not cache) when the problem has no fingerprint."""
    fp = problem_fingerprint(problem)
    if fp is None:
        return None
    return {"role": role, "problem": fp, "solver": None if spec is None else spec.canonical(), "extra": extra}


def _path(root: Path, key_text: str) -> Path:
    return root / f"{_fingerprint(key_text)[:40]}.casadi"


def _read(path: Path, key_text: str) -> ca.Function | None:
    """The stored function, or None when the file is missing, stale or corrupt."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError:
        return None
    try:
        if not data.startswith(_MAGIC):
            raise ValueError("not a cache file")
        head_end = data.index(b"\n", len(_MAGIC))
        header = json.loads(data[len(_MAGIC):head_end])
        payload = data[head_end + 1:]
        if header.get("version") != version_key() or header.get("key") != key_text:
            raise ValueError("stale")
        if header.get("sha256") != _fingerprint(payload):
            raise ValueError("checksum")
        return ca.Function.deserialize(payload.decode())
    except (ValueError, KeyError, UnicodeDecodeError, RuntimeError):
        STATS["rebuilt"] += 1
        return None


def _write(path: Path, key_text: str, fn: ca.Function) -> None:
    """Write atomically: a temporary file in the same directory, then a rename."""
    payload = fn.serialize().encode()
    header = json.dumps({"version": version_key(), "key": key_text, "sha256": _fingerprint(payload)},
                        sort_keys=True).encode()
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(_MAGIC + header + b"\n" + payload)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def cached_function(key: dict | None, build: Callable[[], ca.Function],
                    check: Callable[[ca.Function], bool] | None = None) -> ca.Function:
    """``build()``, or the function stored under ``key`` (built and stored on a miss).

    ``check(fn)``: whether a loaded function fits the caller (its signature); a failed
    check counts as stale and the function is rebuilt. With the cache off, or ``key``
    None (a build that must not be stored: one calling code compiled into this
    process's scratch directory), this is ``build()``.
    """
    root = cache_dir()
    if root is None or key is None:
        return build()
    key_text = canonical_json({"key": key})
    path = _path(root, key_text)
    t0 = time.perf_counter()
    fn = _read(path, key_text)
    if fn is not None and (check is None or check(fn)):
        _touch(path)
        STATS["hits"] += 1
        STATS["load_s"] += time.perf_counter() - t0
        return fn
    if fn is not None:
        STATS["rebuilt"] += 1
    STATS["misses"] += 1
    t0 = time.perf_counter()
    fn = build()
    t1 = time.perf_counter()
    STATS["build_s"] += t1 - t0
    size = estimated_bytes(fn)
    if size > max_bytes() or size > _BYTES_PER_BUILD_SECOND * (t1 - t0):
        STATS["not_stored"] += 1
        return fn
    try:
        _write(path, key_text, fn)
        prune(root, limit_bytes=limit_bytes(), stale=False, keep=path)
    except OSError:
        pass  # an unwritable cache only costs the next process a rebuild
    STATS["save_s"] += time.perf_counter() - t1
    return fn


def _json_options(opts: dict) -> dict:
    return json.loads(canonical_json({k: (v if isinstance(v, (str, int, float, bool)) or v is None else repr(v))
                                      for k, v in opts.items()}))


def cached_nlpsol(name: str, plugin: str, nlp: dict, opts: dict, key: dict | None) -> ca.Function:
    """``ca.nlpsol(name, plugin, nlp, opts)`` through the cache. The key adds the name,
    the plugin, the options and the NLP's sizes to ``key``; a loaded solver must have
    the same input sizes."""
    dims = {"x": int(nlp["x"].numel()), "p": int(nlp["p"].numel()) if "p" in nlp else 0,
            "g": int(nlp["g"].numel()) if "g" in nlp else 0}
    if key is None:
        return ca.nlpsol(name, plugin, nlp, opts)
    full = {**key, "nlpsol": {"name": name, "plugin": plugin, "options": _json_options(opts), "dims": dims}}

    def fits(fn: ca.Function) -> bool:
        return (fn.name() == name and fn.size1_in("x0") == dims["x"] and fn.size1_in("p") == dims["p"]
                and fn.size1_in("lbg") == dims["g"])

    return cached_function(full, lambda: ca.nlpsol(name, plugin, nlp, opts), check=fits)


def limit_bytes() -> float:
    """The cap on the whole cache directory from ``RTLIB_CACHE_LIMIT_MB``."""
    value = os.environ.get("RTLIB_CACHE_LIMIT_MB", "4096")
    try:
        limit = float(value)
    except ValueError:
        limit = -1.0
    if not limit >= 0:
        raise ValueError(f"RTLIB_CACHE_LIMIT_MB: expected a non-negative number of megabytes, got {value!r}")
    return limit * 1e6


def _touch(path: Path) -> None:
    """Mark a file as used now (its modification time orders the LRU eviction)."""
    try:
        os.utime(path)
    except OSError:
        pass


@dataclass(frozen=True)
class CacheEntry:
    """One file of the cache directory."""

    path: Path
    bytes: int
    used: float  #: last write or hit, seconds since the epoch
    stale: bool  #: another version key, or not a readable cache file: never loadable again


def _header_version(path: Path) -> dict | None:
    """The version key in a file's header, read from its first line only; None when the
    file is not a cache file."""
    try:
        with path.open("rb") as fh:
            if fh.read(len(_MAGIC)) != _MAGIC:
                return None
            return json.loads(fh.readline()).get("version")
    except (OSError, ValueError, AttributeError):
        return None


def entries(root: Path | None = None) -> list[CacheEntry]:
    """The files of the cache directory (default :func:`cache_dir`), least recently used first."""
    root = cache_dir() if root is None else Path(root)
    if root is None or not root.is_dir():
        return []
    current = version_key()
    found = []
    for path in root.glob("*.casadi"):
        try:
            st = path.stat()
        except FileNotFoundError:  # removed by another process meanwhile
            continue
        found.append(CacheEntry(path, st.st_size, st.st_mtime, _header_version(path) != current))
    return sorted(found, key=lambda e: e.used)


@dataclass(frozen=True)
class PruneResult:
    removed: int
    freed_bytes: int
    kept: int
    kept_bytes: int


def prune(root: Path | None = None, *, limit_bytes: float | None = None, stale: bool = True,
          everything: bool = False, keep: Path | None = None) -> PruneResult:
    """Remove the stale files (with ``stale``), then files until the rest is at most
    ``limit_bytes`` (no cap when None), stale ones first and then the least recently used;
    ``everything`` empties the cache. ``keep`` (the file just written) is never removed.
    Files another process removes meanwhile are skipped; a reader that loses its file
    only rebuilds it."""
    listed = entries(root)
    removed = freed = 0
    kept = []
    for e in listed:
        if e.path != keep and (everything or (stale and e.stale)):
            if _unlink(e.path):
                removed, freed = removed + 1, freed + e.bytes
        else:
            kept.append(e)
    total = sum(e.bytes for e in kept)
    removed += _remove_orphans(listed[0].path.parent if listed else (cache_dir() if root is None else Path(root)))
    if limit_bytes is not None:
        for e in sorted(kept, key=lambda e: not e.stale):  # stale first, each group least recently used first
            if total <= limit_bytes:
                break
            if e.path != keep and _unlink(e.path):
                removed, freed, total = removed + 1, freed + e.bytes, total - e.bytes
                kept.remove(e)
    return PruneResult(removed, freed, len(kept), total)


#: A temporary file older than this was left by a writer that died.
_ORPHAN_AGE_S = 3600.0


def _remove_orphans(root: Path | None) -> int:
    if root is None or not root.is_dir():
        return 0
    now, n = time.time(), 0
    for tmp in root.glob("*.casadi.*.tmp"):
        try:
            if now - tmp.stat().st_mtime > _ORPHAN_AGE_S:
                n += _unlink(tmp)
        except FileNotFoundError:
            pass
    return n


def _unlink(path: Path) -> bool:
    try:
        path.unlink()
        return True
    except FileNotFoundError:
        return False


__all__ = ["CACHE_FORMAT", "STATS", "CacheEntry", "PruneResult", "build_key", "cache_dir", "cached_function",
           "cached_nlpsol", "entries", "limit_bytes", "problem_fingerprint", "prune", "version_key"]
