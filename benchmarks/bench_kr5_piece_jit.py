"""The kr5 certificate piece's own Jacobian and Hessian (``graph="pieces"``), mapped over
the 150 grid pieces at a random point: CPU time per map evaluation in CasADi's SX virtual
machine against the same function compiled with gcc -O0 (``offline.finegrid.jit_options``),
the compile's wall time and the largest difference of the results. Run from the
repository root; prints one line per function and writes JSON::

    .venv/bin/python benchmarks/bench_kr5_piece_jit.py
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_targets import KR5_OPTIONS, KR5_PROBLEM  # noqa: E402


def main() -> None:
    import casadi as ca
    import numpy as np

    from offline.certify import BestResponse
    from offline.finegrid import jit_options
    from offline.solvers import make_solver
    from offline.systems import kr5

    pr = kr5.SYSTEM.problem("single", **KR5_PROBLEM)
    br = BestResponse(pr, **{**make_solver("mcp", certify=True, **KR5_OPTIONS).certificate(), "graph": "pieces"})
    piece, _ = br._piece_cache[0]
    rng = np.random.default_rng(0)
    M = br.grid.intervals
    Z = 0.1 * rng.normal(size=(piece.nz, M))
    C = np.zeros((piece.fn.size1_in(1), M))
    S = rng.normal(size=(piece.ny, M))
    out = {}
    for name in ("jac", "hess"):
        f = getattr(piece, name)
        args = (Z, C, S) if name == "hess" else (Z, C)
        fm = f.map(M)
        t0 = time.process_time()
        for _ in range(3):
            r0 = fm(*args)
        vm = (time.process_time() - t0) / 3
        t0 = time.perf_counter()
        fj = ca.Function(f.name() + "_c", f.sx_in(), f.call(f.sx_in()), jit_options())
        comp_wall = time.perf_counter() - t0
        fjm = fj.map(M)
        t0 = time.process_time()
        for _ in range(3):
            r1 = fjm(*args)
        cj = (time.process_time() - t0) / 3
        err = float(np.max(np.abs(np.asarray(ca.DM(r0)) - np.asarray(ca.DM(r1)))))
        out[name] = {"instructions": int(f.n_instructions()), "vm_cpu_s_per_150": vm, "jit_cpu_s_per_150": cj,
                     "compile_wall_s": comp_wall, "max_abs_diff": err}
        print(name, out[name], flush=True)
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "bench_kr5_piece_jit.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
