"""The set of served libraries, rebuilt from the database and swapped atomically.

Readers take ``registry.snapshot`` once per request: an immutable mapping from
library name to :class:`Entry`. :meth:`Registry.refresh` polls the database's cheap
change token (``library_db.read.change_token``: revision and largest trajectory id
per library), rebuilds only the libraries that changed, and publishes a *new*
snapshot with one attribute assignment. A request that started on the old snapshot
finishes on it; no request ever sees a half-built index.

A library that fails to load keeps serving its previous index (if any); the error is
logged and kept in ``registry.errors``.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

from server.index import IndexOptions, LibraryIndex, LibraryInfo

log = logging.getLogger("rtlib.server")


@dataclass(frozen=True)
class Entry:
    """One library: its metadata and, when it has usable trajectories, its index."""

    info: LibraryInfo
    index: LibraryIndex | None
    n_trajectories: int
    token: tuple[int, int]  # (revision, max trajectory id) it was built from
    n_unserved: int = 0  # usable trajectories of a status this server does not serve (not_certified)


@dataclass(frozen=True)
class Snapshot:
    entries: Mapping[str, Entry] = field(default_factory=lambda: MappingProxyType({}))
    token: tuple | None = None
    built_at: float = 0.0


class Registry:
    """Libraries of one database, indexed in memory.

    Parameters
    ----------
    engine:
        SQLAlchemy engine of the library database (read only).
    options:
        How each library is indexed.
    names:
        Serve only these libraries (default: every library in the database).
    serve_uncertified:
        Also index ``not_certified`` trajectories (default: only ``SERVED_STATUSES``).
    """

    def __init__(self, engine, *, options: IndexOptions | None = None, names: list[str] | None = None,
                 serve_uncertified: bool = False) -> None:
        from library_db.models import OK_STATUSES, SERVED_STATUSES

        self.statuses = OK_STATUSES if serve_uncertified else SERVED_STATUSES
        self.unserved = tuple(s for s in OK_STATUSES if s not in self.statuses)  # usable, yet not served
        self.engine = engine
        self.options = options or IndexOptions()
        self.names = None if names is None else set(names)
        self.snapshot = Snapshot()
        self.errors: dict[str, str] = {}
        self.reloads = 0
        self._lock = threading.Lock()  # one refresh at a time; readers never take it

    def get(self, name: str) -> Entry | None:
        return self.snapshot.entries.get(name)

    def refresh(self) -> bool:
        """Rebuild changed libraries and swap them in; True when the snapshot changed."""
        from library_db.read import change_token, load_library

        with self._lock:
            token = tuple(t for t in change_token(self.engine) if self.names is None or t[0] in self.names)
            old = self.snapshot
            if token == old.token:
                return False
            entries: dict[str, Entry] = {}
            for name, revision, max_id in token:
                prev = old.entries.get(name)
                if prev is not None and prev.token == (revision, max_id):
                    entries[name] = prev
                    continue
                started = time.perf_counter()
                try:
                    data = load_library(self.engine, name, statuses=self.statuses)
                    info = LibraryInfo.from_library(data)
                    index = LibraryIndex.from_library(data, self.options) if data.n_trajectories else None
                except Exception as exc:  # a bad row must not take the server down; keep the old index
                    self.errors[name] = f"{type(exc).__name__}: {exc}"
                    log.error("library %r failed to load, keeping the previous index: %s", name, self.errors[name])
                    if prev is not None:
                        entries[name] = prev
                    continue
                self.errors.pop(name, None)
                unserved = sum(int(n) for st, n in (data.status_counts or {}).items() if st in self.unserved)
                entries[name] = Entry(info=info, index=index, n_trajectories=int(data.n_trajectories),
                                      token=(revision, max_id), n_unserved=unserved)
                log.info(
                    "indexed library %r: %d trajectories in %.1f ms", name, data.n_trajectories, 1e3 * (time.perf_counter() - started)
                )
            # after a failed load publish no token, so the next poll retries that library
            # (the others are reused through their per-entry tokens)
            failed = any(name in self.errors for name, _, _ in token)
            self.snapshot = Snapshot(entries=MappingProxyType(entries), token=None if failed else token, built_at=time.time())
            self.reloads += 1
            return True
