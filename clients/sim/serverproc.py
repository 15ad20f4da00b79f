"""Run the real library server as a subprocess (for the demo, benchmarks and tests).

The server is the real app (``server.app:create_app``) run by uvicorn in a child
process — what ``rtlib serve`` does — configured through its ``RTLIB_*`` environment
settings, on a free loopback port; it is considered up once ``/health`` answers ``ok``.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from clients.client import LibraryClient, LibraryConnectionError


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class ServerProcess:
    """``with ServerProcess(db) as srv: srv.url`` — start, wait for health, stop.

    Parameters
    ----------
    db:
        Library database path or SQLAlchemy URL.
    port:
        TCP port; a free one is picked when None.
    startup_timeout:
        Seconds to wait for ``/health``.
    log:
        File that receives the server's stdout/stderr (default: discarded).
    settings:
        Other server settings (``server.settings.Settings`` fields), passed as ``RTLIB_*``.
    """

    def __init__(self, db: str | Path, port: int | None = None, host: str = "127.0.0.1",
                 startup_timeout: float = 60.0, log: Path | None = None, extra_args: list[str] | None = None,
                 settings: dict | None = None):
        self.db = str(db)
        self.host = host
        self.port = port or free_port(host)
        self.startup_timeout = startup_timeout
        self.log = Path(log) if log else None
        self.extra_args = list(extra_args or [])
        self.settings = dict(settings or {})  # server Settings fields, e.g. {"reload_interval_s": 0}
        self.proc: subprocess.Popen | None = None
        self._log_fh = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def start(self) -> "ServerProcess":
        cmd = [sys.executable, "-m", "uvicorn", "server.app:create_app", "--factory", "--host", self.host,
               "--port", str(self.port), "--log-level", "warning", *self.extra_args]
        if self.log:
            self.log.parent.mkdir(parents=True, exist_ok=True)
            self._log_fh = open(self.log, "wb")
        out = self._log_fh or subprocess.DEVNULL
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env["RTLIB_DB"] = self.db
        env["RTLIB_HOST"] = self.host
        env["RTLIB_PORT"] = str(self.port)
        env.update({f"RTLIB_{k.upper()}": str(v) for k, v in self.settings.items()})
        self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env)
        client = LibraryClient(self.url, timeout=2.0, retries=0)
        try:
            deadline = time.monotonic() + self.startup_timeout
            while True:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"server exited with code {self.proc.returncode} before becoming healthy"
                                       + (f" (log: {self.log})" if self.log else ""))
                try:
                    client.wait_until_healthy(timeout=min(1.0, max(0.0, deadline - time.monotonic())), interval=0.1)
                    break
                except LibraryConnectionError:
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"server at {self.url} not healthy within {self.startup_timeout} s") from None
        except BaseException:
            self.stop()
            raise
        finally:
            client.close()
        return self

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self.proc = None
        if self._log_fh:
            self._log_fh.close()
            self._log_fh = None

    def __enter__(self) -> "ServerProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
