"""Checkpoints of an exchange solve between rounds: the control's node values, τ and the
scenario set (on the scenario grid, and as found on the fine grid), so that a stopped solve
resumes at its next round instead of at the first.

A checkpoint belongs to one problem, solver setting and initial state (:func:`key`); a file
written for another is ignored. Files are written atomically (a temporary file, then a
rename), so a solve killed while writing leaves the previous checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from offline.buildcache import problem_fingerprint
from offline.certify import Scenario


def key(problem, spec, x0) -> str | None:
    """A digest of the problem's fingerprint, the spec's canonical settings without the
    round cap (a resumed solve may allow more rounds) and x0; None when the problem has no
    fingerprint (its solves are not checkpointed)."""
    fp = problem_fingerprint(problem)
    if fp is None:
        return None
    settings = {k: v for k, v in spec.canonical().items() if k != "max_rounds"}
    text = json.dumps({"problem": fp, "solver": settings, "x0": np.asarray(x0, float).tolist()}, sort_keys=True,
                      default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _stack(scenarios: list[Scenario]) -> tuple[np.ndarray, np.ndarray]:
    return np.stack([s.w for s in scenarios]), np.stack([s.theta for s in scenarios])


def save(path: Path, digest: str, rounds: int, iterations: int, U: np.ndarray, tau: float,
         scenarios: list[Scenario], found: list[Scenario]) -> None:
    """Write the state after ``rounds`` finished rounds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sw, sth = _stack(scenarios)
    fw, fth = _stack(found) if found else (np.zeros((0,)), np.zeros((0,)))
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, key=np.array(digest), rounds=rounds, iterations=iterations, U=U, tau=tau,
                 scenario_w=sw, scenario_theta=sth, found_w=fw, found_theta=fth)
    os.replace(tmp, path)


def load(path: Path, digest: str) -> dict | None:
    """The checkpoint at ``path`` if it was written for ``digest``, else None."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        z = np.load(path)
        if str(z["key"]) != digest:
            return None
        found = [Scenario(w, th) for w, th in zip(z["found_w"], z["found_theta"])] if z["found_w"].ndim == 3 else []
        return {"rounds": int(z["rounds"]), "iterations": int(z["iterations"]), "U": z["U"], "tau": float(z["tau"]),
                "scenarios": [Scenario(w, th) for w, th in zip(z["scenario_w"], z["scenario_theta"])],
                "found": found}
    except (OSError, ValueError, KeyError):
        return None
