"""Library points for kr5's circle tracking: the plant states at the replans of closed-loop
runs, with the clock wrapped to one period of the reference.

The kr5 state ends in the clock τ, the phase of the reference p_ref(τ) (thesis eq. 6.27,
:mod:`offline.systems.kr5`). Dynamics, reference and posture reference are 2π-periodic
in τ, so a plan from (q, q̇, τ) is the plan from (q, q̇, τ mod 2π): a library keyed by
(q, q̇, τ mod 2π) serves every revolution, and :func:`wrap_clock` is the map a library
controller applies to its queries (the system's ``periodic_states``, :data:`offline.systems.kr5.CLOCK_PERIOD`).

:func:`replan_states` runs a scenario with a controller of the registry and returns the
plant states it replanned from; :func:`write_points` stores them (clock wrapped) as a
``points:FILE.npy`` grid with the box that holds them.

    python -m clients.sim.kr5_library --scenarios kr5-s1 --controller robust-rhc --out build/kr5-points.npy
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from offline.systems.kr5 import CLOCK_PERIOD

#: the clock's index in the kr5 state
CLOCK_INDEX = 12


def wrap_clock(x) -> np.ndarray:
    """``x`` (one state or n × 13) with its clock τ replaced by τ mod 2π, in [0, 2π)
    (:func:`clients.sim.controllers.wrap_periodic` with kr5's ``periodic_states``)."""
    from clients.sim.controllers import wrap_periodic

    x = np.asarray(x, float)
    if x.shape[-1] != CLOCK_INDEX + 1:
        raise ValueError(f"x: a kr5 state has {CLOCK_INDEX + 1} values (q, q̇, clock), got {x.shape[-1]}")
    return wrap_periodic(x, {CLOCK_INDEX: CLOCK_PERIOD})


def replan_states(scenario, controller: str, ctx=None) -> tuple[np.ndarray, dict]:
    """The plant states (n × 13, clock not wrapped) at the replans of one closed-loop run of
    ``scenario`` (a kr5 scenario) with the registry's ``controller``, and the run's metrics.

    A replan is a call of the controller at a replan instant (every ``replan_period`` from
    the start); its state is the state the controller observed there.
    """
    from clients.sim.context import Context
    from clients.sim.kr5_runs import build_kr5_controller, run_kr5

    ctx = ctx or Context()
    ctrl = build_kr5_controller(controller, scenario, ctx)
    states: list[np.ndarray] = []
    step = int(round(scenario.replan_period / scenario.control_period))
    control = ctrl.control
    calls = [0]

    def recorded(t, x):
        if calls[0] % step == 0:
            states.append(np.array(x, float))
        calls[0] += 1
        return control(t, x)

    ctrl.control = recorded
    rec = run_kr5(scenario, ctrl, ctx)
    return np.array(states), dict(rec.metrics)


def points_box(points: np.ndarray, margin_q: float = 0.05, margin_v: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """A box around ``points`` (clock wrapped): their range widened by ``margin_q`` rad and
    ``margin_v`` rad/s, within Table 6.3's limits; the clock over [0, 2π]."""
    from offline.systems import kr5

    p = np.asarray(points, float)
    lo = np.concatenate([np.maximum(p[:, :6].min(0) - margin_q, kr5.Q_LOW),
                         np.maximum(p[:, 6:12].min(0) - margin_v, -kr5.V_MAX), [0.0]])
    hi = np.concatenate([np.minimum(p[:, :6].max(0) + margin_q, kr5.Q_HIGH),
                         np.minimum(p[:, 6:12].max(0) + margin_v, kr5.V_MAX), [CLOCK_PERIOD]])
    return lo, hi


def write_points(path: Path, states: np.ndarray) -> dict:
    """Write ``states`` with the clock wrapped to ``path`` (.npy) and return the box that
    holds them (``low``, ``high``) and their count."""
    pts = wrap_clock(states)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.save(path, pts)
    lo, hi = points_box(pts)
    return {"points": int(len(pts)), "low": lo.tolist(), "high": hi.tolist()}


def main(argv=None) -> None:
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", default="kr5-s1", help="comma-separated kr5 scenarios")
    ap.add_argument("--controller", default="robust-rhc")
    ap.add_argument("--duration", type=float, default=None, help="seconds per run (default: the scenario's)")
    ap.add_argument("--out", type=Path, required=True, help="points file (.npy); a .json beside it gets the runs")
    a = ap.parse_args(argv)
    ctx = Context()
    all_states, runs = [], []
    for name in (n for n in a.scenarios.split(",") if n):
        sc = get_scenario(name)
        if a.duration:
            sc = sc.with_(duration=a.duration)
        states, m = replan_states(sc, a.controller, ctx)
        all_states.append(states)
        runs.append({"scenario": sc.key, "controller": a.controller, "replans": int(len(states)),
                     **{k: m.get(k) for k in ("success", "reason", "sse", "rms_error", "max_error")}})
        print(f"{sc.key}: {len(states)} replan states, success {m.get('success')}, SSE {m.get('sse'):.4g}",
              flush=True)
    info = write_points(a.out, np.concatenate(all_states))
    a.out.with_suffix(".json").write_text(json.dumps({**info, "runs": runs}, indent=1))
    print(json.dumps({k: info[k] for k in ("points",)}))
    lo, hi = (",".join(f"{v:.6g}" for v in info[k]) for k in ("low", "high"))
    print(f"low = {lo}\nhigh = {hi}")


if __name__ == "__main__":
    sys.exit(main())
