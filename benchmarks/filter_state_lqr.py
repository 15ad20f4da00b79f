"""S4's cutoff axis with two linear controllers, no replanning: is the gain the limit?

* ``lqr``: u = Kx, K the LQR gain of biped3's linearisation (the feedback libraries' K);
* ``lqr-filt<fd>-sim``: the LQR gain of the linearisation with an fd-Hz 2nd-order filter
  model on every input, u = Kₓx + K_ξ ξ̂, where ξ̂ is the controller's own simulation of that
  filter driven by the (saturated) commands it sent (exact between control steps). The
  plant's real filter has the level's cutoff, not fd.

Runs are `rtlib margins`' draws (run i from the seed pair (seed, i)), the worst case read
from ``--worst-case-dir``:

    python benchmarks/filter_state_lqr.py --levels 5,4,3 --runs 5 --design-cutoff 4
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from filter_gain_stability import filtered, linearise, lqr
from scipy.linalg import expm

from clients.sim.catalog import get_scenario
from clients.sim.context import Context
from clients.sim.controllers import Controller
from clients.sim.margins import AXES, MarginSettings, run_scenario
from clients.sim.runner import build_true_system, simulate
from offline.models.augment import lowpass_matrices
from offline.systems import build_problem, get_system


class LinearWithFilterSim(Controller):
    """u = clip(Kₓx + K_ξ ξ̂), ξ̂ the fd-Hz filter simulated on the commands sent (fd None: u = clip(Kx))."""

    def __init__(self, name: str, K: np.ndarray, n: int, fd: float | None, dt: float, u_max: float) -> None:
        super().__init__()
        self.name, self.K, self.n, self.fd, self.u_max = name, K, n, fd, u_max
        m = K.shape[0]
        if fd is not None:
            a, b, _ = lowpass_matrices(fd, 1.0)
            Ae, Be = np.zeros((2 * m, 2 * m)), np.zeros((2 * m, m))
            for j in range(m):
                idx = [j, m + j]
                Ae[np.ix_(idx, idx)], Be[idx, j] = a, b
            M = expm(np.block([[Ae, Be], [np.zeros((m, 3 * m))]]) * dt)
            self.Ad, self.Bd = M[:2 * m, :2 * m], M[:2 * m, 2 * m:]

    def reset(self, t0, x0) -> None:
        super().reset(t0, x0)
        self.xi = np.zeros(2 * self.K.shape[0])

    def control(self, t, x):
        u = self.K[:, :self.n] @ x + (self.K[:, self.n:] @ self.xi if self.fd is not None else 0.0)
        u = np.clip(u, -self.u_max, self.u_max)
        if self.fd is not None:
            self.xi = self.Ad @ self.xi + self.Bd @ u
        return u


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", default="5,4,3", help="Cutoff levels [Hz].")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--design-cutoff", type=float, default=4.0, help="The filter model's cutoff fd [Hz].")
    ap.add_argument("--worst-case-dir", type=Path, default=Path("docs/results/worst_case"))
    args = ap.parse_args()
    problem = build_problem(get_system("biped3").spec("single", nodes=7, intervals=10))
    A, B, C = linearise(problem)
    Q, R = C.T @ problem.Q @ C, problem.R
    n = A.shape[0]
    base = get_scenario(AXES["cutoff"].base)
    dt, u_max = base.control_period, float(problem.spec.u_ub[0])
    Af, Bf = filtered(A, B, args.design_cutoff)
    Qf = np.zeros_like(Af)
    Qf[:n, :n] = Q
    ctrls = [LinearWithFilterSim("lqr", lqr(A, B, Q, R), n, None, dt, u_max),
             LinearWithFilterSim(f"lqr-filt{args.design_cutoff:g}-sim", lqr(Af, Bf, Qf, R), n, args.design_cutoff, dt, u_max)]
    ctx = Context(worst_case_dir=args.worst_case_dir)
    st = MarginSettings(runs=args.runs, seed=args.seed)
    print("level controller: survived/runs, fall times [s], costs")
    for level in (float(v) for v in args.levels.split(",")):
        for c in ctrls:
            out = []
            for run in range(args.runs):
                sc = run_scenario("cutoff", level, run, st)
                rec = simulate(sc, c, ctx, system=build_true_system(sc.with_(x0=base.x0), ctx))
                out.append((bool(rec.metrics["success"]), float(rec.metrics["t_end"]), float(rec.metrics["cost"])))
            ok = sum(o[0] for o in out)
            falls = [f"{o[1]:.2f}" for o in out if not o[0]]
            print(f"{level:g} Hz {c.name}: {ok}/{len(out)}, falls at {falls or '-'}, "
                  f"cost {min(o[2] for o in out):.3g}–{max(o[2] for o in out):.3g}", flush=True)


if __name__ == "__main__":
    main()
