"""A benchmark's child process, run to its end or a time limit while its memory is sampled.

Used by the benchmark scripts that run each measured case in a fresh process (a cold build
cache, a memory cap); imported from the scripts' own directory.
"""

from __future__ import annotations

import resource
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class ChildRun:
    """What :func:`run_sampled` saw: the child's output, exit, wall and CPU time (the
    children's rusage over the run: the child and everything it waited for) and the
    largest value each sampler returned."""

    stdout: str
    stderr: str
    returncode: int
    timed_out: bool
    wall_s: float
    cpu_s: float
    peaks: dict[str, float] = field(default_factory=dict)


def proc_status_gb(pid: int, key: str) -> float:
    """A ``/proc/<pid>/status`` memory line (``VmRSS``, ``VmHWM``) in GB; 0 once the process is gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1e6
    except OSError:
        pass
    return 0.0


def run_sampled(cmd: list[str], *, env: dict, cwd, timeout: float | None,
                preexec_fn: Callable[[], None] | None = None,
                samplers: dict[str, Callable[[int], float]] | None = None,
                period_s: float = 0.5) -> ChildRun:
    """Run ``cmd`` to its end or until ``timeout`` seconds (then it is killed), calling each
    sampler with the child's pid every ``period_s`` while it runs and keeping its maximum."""
    samplers = samplers or {}
    peaks = dict.fromkeys(samplers, 0.0)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=preexec_fn)

    def sample() -> None:
        while proc.poll() is None:
            for name, fn in samplers.items():
                peaks[name] = max(peaks[name], fn(proc.pid))
            time.sleep(period_s)

    threading.Thread(target=sample, daemon=True).start()
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
        timed_out = False
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
        timed_out = True
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ChildRun(stdout, stderr, proc.returncode, timed_out, time.perf_counter() - t0,
                    (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime), peaks)
