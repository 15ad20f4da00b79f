"""Which fixed gain K keeps biped3 stable behind a slower input filter: linear check.

The feedback min–max libraries play u = v + K(x − x̄) between replans on the measured
plant state. This script takes biped3's linearisation at upright (A, B), puts the
2nd-order low-pass of the plant's actuator (cutoff fc, ζ = 1) between u and the joints,
samples the loop at the scenarios' control period (zero-order hold) and prints the
spectral radius of the sampled closed loop under u = Kx (< 1: stable; the filter's own
states are not fed back, since the controller does not measure them) for:

* ``lqr r=…``: the LQR gain of the plant alone with R · r (the libraries' ``r_scale``);
* ``filt<fd>Hz r=… reduced``: the LQR gain of the plant with a fd-Hz filter model,
  its columns on the plant states only (the filter-state columns dropped);
* ``filt<fd>Hz r=… sim``: that whole gain, its filter-state columns on the controller's
  own simulation of the fd-Hz filter driven by the commands it sent (the loop then has
  the plant's filter at fc and the simulated one at fd).

    python benchmarks/filter_gain_stability.py --cutoffs 10,5,4,3 --r-scales 1,3,10,30,100
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.linalg import expm, solve_continuous_are

from offline.models.augment import lowpass_matrices
from offline.models.feedback import linearise
from offline.systems import build_problem, get_system


def filtered(A, B, cutoff_hz: float, zeta: float = 1.0):
    """(A, B) of the plant driven through the low-pass on every input; state (x, y, ẏ)."""
    a, b, c = lowpass_matrices(cutoff_hz, zeta)
    n, m = B.shape
    Af, Bf = np.zeros((n + 2 * m,) * 2), np.zeros((n + 2 * m, m))
    Af[:n, :n], Af[:n, n:n + m] = A, B * c[0]
    for j in range(m):
        idx = [n + j, n + m + j]
        Af[np.ix_(idx, idx)], Bf[idx, j] = a, b
    return Af, Bf


def lqr(A, B, Q, R):
    return -np.linalg.solve(R, B.T @ solve_continuous_are(A, B, Q, R))


def spectral_radius(A, B, K, cutoff_hz: float, dt: float, sim_hz: float | None = None) -> float:
    """Of the sampled loop plant + filter(cutoff) under u = K x (plant states only), or with
    ``sim_hz`` under u = Kₓx + K_ξξ̂, ξ̂ a sim_hz filter driven by u (K: plant then filter columns)."""
    n, m = B.shape
    Af, Bf = filtered(A, B, cutoff_hz)
    if sim_hz is not None:  # append the simulated filter's states (the filter part of filtered(0, 0, sim_hz))
        As, Bs = filtered(np.zeros((0, 0)), np.zeros((0, m)), sim_hz)
        Af = np.block([[Af, np.zeros((Af.shape[0], 2 * m))], [np.zeros((2 * m, Af.shape[0])), As]])
        Bf = np.vstack([Bf, Bs])
    N = Af.shape[0]
    M = expm(np.block([[Af, Bf], [np.zeros((m, N + m))]]) * dt)
    Kf = np.zeros((m, N))
    Kf[:, :n] = K[:, :n]
    if sim_hz is not None:
        Kf[:, N - 2 * m:] = K[:, n:]
    return float(max(abs(np.linalg.eigvals(M[:N, :N] + M[:N, N:] @ Kf))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cutoffs", default="10,5,4,3", help="Plant filter cutoffs [Hz].")
    ap.add_argument("--r-scales", default="1,3,10,30,100", help="R multipliers of the plant's LQR gain.")
    ap.add_argument("--design-cutoffs", default="10,5,4", help="Filter models of the filtered-model LQR gains [Hz].")
    ap.add_argument("--dt", type=float, default=0.01, help="Control period (zero-order hold) [s].")
    args = ap.parse_args()
    cutoffs = [float(v) for v in args.cutoffs.split(",")]
    problem = build_problem(get_system("biped3").spec("single", nodes=7, intervals=10))
    A, B, C = linearise(problem)
    Q, R = C.T @ problem.Q @ C, problem.R
    gains = {f"lqr r={float(r):g}": (lqr(A, B, Q, float(r) * R), None) for r in args.r_scales.split(",")}
    n = A.shape[0]
    for fd in (float(v) for v in args.design_cutoffs.split(",")):
        Af, Bf = filtered(A, B, fd)
        Qf = np.zeros_like(Af)
        Qf[:n, :n] = Q
        for r in (1.0, 10.0):
            K = lqr(Af, Bf, Qf, r * R)
            gains[f"filt{fd:g}Hz r={r:g} reduced"] = (K[:, :n], None)
            gains[f"filt{fd:g}Hz r={r:g} sim"] = (K, fd)
    print(f"spectral radius of the sampled loop (dt = {args.dt:g} s) under u = Kx; < 1 stable")
    print(f"{'K':26s}" + "".join(f"{fc:>8g}" for fc in cutoffs) + "  max|K|")
    for name, (K, sim) in gains.items():
        print(f"{name:26s}" + "".join(f"{spectral_radius(A, B, K, fc, args.dt, sim):8.4f}" for fc in cutoffs)
              + f"  {np.abs(K[:, :n]).max():6.0f}")


if __name__ == "__main__":
    main()
