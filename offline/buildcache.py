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

Compiled functions (:func:`compiled_function`) are stored beside them as shared libraries:
CasADi generates the function's C source (with its first forward and reverse derivatives),
gcc compiles it once, and every later process loads the library with ``casadi.external``.
Their key is a SHA-256 of the function's serialisation, the compiler's identity and flags and CasADi's
version, so an edited expression, another compiler or other flags compile anew; the size
cap and the eviction above count them with the other files. Each library ends in a trailer
holding the SHA-256 of the bytes before it (the dynamic loader ignores bytes past the ELF's
own): a library whose bytes do not match it (cut short, overwritten) is compiled again
instead of loaded, since loading a truncated shared library kills the process (SIGBUS).

Callers::

    solver = cached_nlpsol("mcp", "ipopt", nlp, opts, key=build_key(problem, spec, "mcp"))
    fn = cached_function(key, lambda: ca.Function(...))
    fast = compiled_function(sx_fn)  # C, compiled once per expression, compiler and flags
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import subprocess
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
STATS = {"hits": 0, "misses": 0, "rebuilt": 0, "not_stored": 0, "load_s": 0.0, "build_s": 0.0, "save_s": 0.0,
         "compiled_hits": 0, "compiled_misses": 0, "compile_s": 0.0, "compile_cpu_s": 0.0,
         "codegen_s": 0.0, "compiled_key_s": 0.0}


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
                if m.x_ref is not None:  # (absent from the bytes otherwise: earlier keys stand)
                    arrays += b"x_ref" + np.ascontiguousarray(m.x_ref, float).tobytes()
                f, h = m.f.serialize(), m.h.serialize()
                for text in (f, h):  # a Python callback serialises but cannot be read back
                    ca.Function.deserialize(text)
                models.append({"name": m.name, "uses_theta": m.uses_theta, "states": list(m.state_names),
                               "f": _fingerprint(f), "h": _fingerprint(h), "arrays": _fingerprint(arrays)})
            memo = {"spec": problem.spec.model_dump(mode="json"), "models": models}
            if problem.u_ref is not None:  # (absent otherwise: earlier keys stand)
                memo["u_ref"] = np.asarray(problem.u_ref, float).tolist()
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

# -- compiled functions -------------------------------------------------------------------

#: Flags every compiled function gets besides the caller's: a position-independent shared library.
_SHARED_FLAGS = ("-shared", "-fPIC")

#: Version of the stored libraries' layout (the trailer); part of their tag.
_LIBRARY_FORMAT = 2

#: What precedes the SHA-256 at the end of a stored library.
_TRAILER_MAGIC = b"rtlib-so-sha256\0"
_TRAILER_BYTES = len(_TRAILER_MAGIC) + 32


def _seal(path: str) -> None:
    """Append the trailer (magic and the SHA-256 of the file's bytes) to a compiled library."""
    with open(path, "rb+") as fh:
        digest = hashlib.sha256(fh.read()).digest()
        fh.write(_TRAILER_MAGIC + digest)


def _intact(path: Path) -> bool:
    """Whether a stored library ends in a trailer that matches the bytes before it."""
    try:
        data = path.read_bytes()
    except OSError:
        return False
    body, trailer = data[:-_TRAILER_BYTES], data[-_TRAILER_BYTES:]
    return (len(data) > _TRAILER_BYTES and trailer[: len(_TRAILER_MAGIC)] == _TRAILER_MAGIC
            and hashlib.sha256(body).digest() == trailer[len(_TRAILER_MAGIC):])


def _compiler() -> str | None:
    return shutil.which("gcc") or shutil.which("cc")


def compiler_available() -> bool:
    """Whether a C compiler (gcc or cc) is on the PATH."""
    return _compiler() is not None


@functools.cache
def _compiler_identity() -> str:
    """The compiler's resolved path and the first line of its ``--version``."""
    cc = _compiler()
    if cc is None:
        raise RuntimeError("compiled_function: no C compiler (gcc/cc) on the PATH")
    out = subprocess.run([cc, "--version"], capture_output=True, text=True, check=True).stdout
    return os.path.realpath(cc) + "\n" + (out.splitlines() or [""])[0]


@functools.cache
def _compiler_tag() -> str:
    """Twelve hex digits naming the cache format, CasADi's version and the compiler; a stored
    library with another tag in its name is stale."""
    try:
        ident = _compiler_identity()
    except (RuntimeError, OSError, subprocess.CalledProcessError):
        ident = "none"
    return _fingerprint(canonical_json({"format": CACHE_FORMAT, "library_format": _LIBRARY_FORMAT,
                                        "casadi": ca.__version__, "compiler": ident}))[:12]


def _library_tag(path: Path) -> str | None:
    """The tag in a stored library's name (``<key>-<tag>.so``)."""
    parts = path.stem.split("-")
    return parts[1] if len(parts) == 2 else None


def _children_cpu() -> float:
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


@functools.cache
def _scratch_dir() -> Path:
    """This process's directory for libraries compiled with the cache off, removed at exit."""
    import atexit

    path = tempfile.mkdtemp(prefix="rtlib-cc-")
    atexit.register(shutil.rmtree, path, True)
    return Path(path)


def compiled_function(fn: ca.Function, flags: tuple[str, ...] = ("-O0",), derivatives: bool = True) -> ca.Function:
    """``fn`` (an SX function) as C compiled into a shared library and loaded with
    ``casadi.external``: the same inputs give the same outputs.

    With ``derivatives`` the library also holds ``fn.forward(1)`` and ``fn.reverse(1)``,
    which CasADi calls by name for any number of directions (the gradient of a mapped
    call); higher derivatives are not compiled (an external function has no expression
    to differentiate). The library is stored in :func:`cache_dir` under a SHA-256 of the
    function's CasADi serialisation, the compiler's identity, ``flags`` and CasADi's version: a second
    process loads it without compiling, any change of the expression compiles anew. It is
    compiled under a temporary name and renamed into place. A stored library whose bytes
    do not match its trailer, or that the loader refuses, is compiled again in its place
    (``STATS['rebuilt']``). With the cache off it goes to this process's scratch directory.
    """
    cc = _compiler()
    if cc is None:
        raise RuntimeError("compiled_function: no C compiler (gcc/cc) on the PATH")
    name = fn.name()
    t0 = time.perf_counter()
    flags = tuple(flags)
    # CasADi's serialisation describes the function completely (it is read back into the
    # same function) and costs less than generating its C, which a hit then skips.
    key = _fingerprint(canonical_json({"function": _fingerprint(fn.serialize()), "name": name,
                                       "derivatives": bool(derivatives), "flags": list(flags),
                                       "compiler": _compiler_identity(), "casadi": ca.__version__,
                                       "format": CACHE_FORMAT}))
    STATS["compiled_key_s"] += time.perf_counter() - t0
    root = cache_dir()
    directory = _scratch_dir() if root is None else root
    path = directory / f"{key[:40]}-{_compiler_tag()}.so"
    if path.is_file():
        if _intact(path):  # before loading: the loader dies on a truncated library
            try:
                loaded = ca.external(name, str(path))
                _touch(path)
                STATS["compiled_hits"] += 1
                return loaded
            except RuntimeError:  # refused by the loader: compile again
                pass
        STATS["rebuilt"] += 1
    STATS["compiled_misses"] += 1
    t1 = time.perf_counter()
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    gen.add(fn)
    if derivatives:
        gen.add(fn.forward(1))
        gen.add(fn.reverse(1))
    source = gen.dump().encode()
    STATS["codegen_s"] += time.perf_counter() - t1
    t1, c1 = time.perf_counter(), _children_cpu()
    directory.mkdir(parents=True, exist_ok=True)
    fd, src = tempfile.mkstemp(dir=directory, prefix=path.name[:-3] + ".c.", suffix=".tmp")
    with os.fdopen(fd, "wb") as fh:
        fh.write(source)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=path.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        run = subprocess.run([cc, *flags, *_SHARED_FLAGS, "-x", "c", src, "-o", tmp], capture_output=True, text=True)
        if run.returncode != 0:
            raise RuntimeError(f"compiled_function: {cc} failed on {name} ({run.returncode}): {run.stderr[-2000:]}")
        _seal(tmp)
        os.chmod(tmp, 0o755)
        os.replace(tmp, path)
    finally:
        for leftover in (src, tmp):
            try:
                os.unlink(leftover)
            except FileNotFoundError:
                pass
    STATS["compile_s"] += time.perf_counter() - t1
    STATS["compile_cpu_s"] += _children_cpu() - c1
    if root is not None:
        try:
            prune(root, limit_bytes=limit_bytes(), stale=False, keep=path)
        except OSError:
            pass
    return ca.external(name, str(path))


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
    for path in [*root.glob("*.casadi"), *root.glob("*.so")]:
        try:
            st = path.stat()
        except FileNotFoundError:  # removed by another process meanwhile
            continue
        stale = (_library_tag(path) != _compiler_tag()) if path.suffix == ".so" else _header_version(path) != current
        found.append(CacheEntry(path, st.st_size, st.st_mtime, stale))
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
    for tmp in [*root.glob("*.casadi.*.tmp"), *root.glob("*.so.*.tmp"), *root.glob("*.c.*.tmp")]:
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
           "compiled_function", "compiler_available",
           "cached_nlpsol", "entries", "limit_bytes", "problem_fingerprint", "prune", "version_key"]
