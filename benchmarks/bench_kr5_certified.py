"""Certified kr5 robust solves from closed-loop states of S1: which formulation does the
certificate accept (status ``certified``, gap ≤ gap_tol) within the speed budget?

Each *formulation* (``FORMS``) is the scenario's online robust problem (kr5-s1's problem with
``controllers.robust_problem`` on top, :func:`clients.sim.context.controller_problem`;
variant ``mm_filter`` for the two-model design) with a problem update, solved by the
scenario's robust solver settings (``solver_options`` then ``robust_options``) with the
certificate on (``CERT``) and the formulation's solver options on top.

* ``states`` — the plant states at the replans of a short closed-loop run of kr5-s1 with the
  scenario's ``robust-rhc`` (the controller as it runs online), to ``--states-json``.
* ``run`` — per formulation, one fresh subprocess (this script with ``--worker``) builds the
  solver once and solves from each chosen state cold (from the nominal optimum, the solver's
  default start), as an online controller or a library worker would; the first solve pays
  the one-off builds. The process runs under an address-space cap (``--mem-gb``) and a time
  limit (``--timeout``), with ``nice -n 5``. The driver measures its wall and CPU time
  (children's ``rusage``: gcc included) and samples the peak RSS of the worker and of its
  whole process tree; the worker reports each solve's wall and CPU time. One chain per
  (formulation, states) is appended to ``--json``; a rerun skips chains that ran (resumable;
  a failed chain runs again and keeps the rows it finished). ``--tag`` labels a chain (the
  same one again, e.g. with the build cache filled); each row keeps every best response's
  per-start kinds, values, iterations and CPU times, and the chain the build cache's
  counters. ``BENCH_PIECES_JIT=casadi`` compiles the certificate's pieces with CasADi's
  per-process jit instead of the build cache (for comparison); ``BENCH_PROFILE_DIR``
  writes a cProfile file per solve.
* ``loop`` — ``--duration`` s of ``--scenario`` with robust RHC on a single-model formulation,
  certified at every replan (``--no-certify``: as the scenario runs it), every replan's
  status, gap and time logged, to ``--loop-json``.
* ``table`` — prints the ``run`` results::

    nice -n 5 .venv/bin/python benchmarks/bench_kr5_certified.py states --duration 2.5
    nice -n 5 .venv/bin/python benchmarks/bench_kr5_certified.py run --forms const --states 10,0,5,15,20,24
    nice -n 5 .venv/bin/python benchmarks/bench_kr5_certified.py loop --forms const --scenario kr5-s2 --duration 1
    .venv/bin/python benchmarks/bench_kr5_certified.py table
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from childproc import proc_status_gb, run_sampled  # noqa: E402  (beside this script)

RESULTS = HERE / "results"
STATES_JSON = RESULTS / "kr5_certified_states.json"
RUNS_JSON = RESULTS / "kr5_certified.json"
LOOP_JSON = RESULTS / "kr5_certified_loop.json"

#: certificate settings of every formulation: one RK4 step per fine-grid piece, the compiled
#: best response, MUMPS without its own scaling (the kr5 settings of bench_targets.py)
CERT = {"certify": True, "certify_jit": True, "certify_substeps": 1,
        "certify_ipopt": {"mumps_scaling": 0, "mu_strategy": "adaptive"}}

#: S2's θ(t) = 0.2 sin πt changes at most this fast, /s
S2_RATE = 0.2 * math.pi

#: formulation → (variant, problem update, solver options on top of the scenario's and CERT)
FORMS = {
    # the v4 robust problem as it is, θ(t) on 5 pieces, no rounds (no certificate status)
    "pieces5": ("single", {"theta_pieces": 5}, {"theta_rounds": 0}),
    # θ constant over the horizon (one value per replan): rounds fit any mesh
    "const": ("single", {}, {"theta_class": {"kind": "constant"}, "theta_rounds": 2}),
    # θ(t) at S2's largest rate, |dθ/dt| ≤ 0.2π /s, on 5 pieces: no rounds on one interval, so a
    # gap without a certificate status
    "rate": ("single", {}, {"theta_class": {"kind": "rate", "pieces": 5, "rate": [S2_RATE]}, "theta_rounds": 0}),
    # the two-model design (nominal + 10 Hz input low-pass) with the same class
    "mm-const": ("mm_filter", {}, {"theta_class": {"kind": "constant"}, "theta_rounds": 2}),
    # the same without compiling the certificate's pieces (gcc on the filter model's pieces
    # does not fit the address-space cap)
    "mm-const-nojit": ("mm_filter", {}, {"theta_class": {"kind": "constant"}, "theta_rounds": 2,
                                         "certify_jit": False}),
    # γ above the two-model game's open-loop gain (11 along the nominal plans of the states; 10 is refused)
    "mm-const-g15": ("mm_filter", {"gamma": 15.0}, {"theta_class": {"kind": "constant"}, "theta_rounds": 2,
                                                    "certify_jit": False}),
    # the same with the compiled certificate (its pieces from the build cache, compiled once)
    "mm-const-g15-jit": ("mm_filter", {"gamma": 15.0}, {"theta_class": {"kind": "constant"}, "theta_rounds": 2}),
    # feedback min–max (u = v + K(x − x̄) inside the game), K the LQR gain at the scenario's x0
    # posture at rest (see posture_lqr_gain), R × 10; θ constant class
    "fb-const": ("single", {"feedback": "posture_lqr"}, {"theta_class": {"kind": "constant"}, "theta_rounds": 2,
                                                          "certify_jit": False}),
}
#: R multiplier of the posture LQR gain of the feedback formulations
FB_R_SCALE = 10.0


def posture_lqr_gain(problem, x: "np.ndarray", r_scale: float = FB_R_SCALE) -> "np.ndarray":
    """K (nu × nx) of the LQR on the nominal model linearised at the posture of ``x`` at rest
    (speeds 0) under the torque that holds it, with Q_x = CᵀQC and R · ``r_scale``. The clock
    (last state: its row of A and B is zero while h depends on it, so the Riccati equation of
    offline.models.feedback.lqr_gain has no finite solution) is left out; K is 0 on it."""
    import casadi as ca
    import numpy as np
    from scipy.linalg import solve_continuous_are

    m = problem.nominal
    xs, us, ws = ca.SX.sym("x", m.nx), ca.SX.sym("u", problem.nu), ca.SX.sym("w", problem.nw)
    xd = m.f(xs, us, ws, problem.theta_nominal, 0.0)
    F = ca.Function("F", [xs, us, ws], [xd, ca.jacobian(xd, xs), ca.jacobian(xd, us), ca.jacobian(m.h(xs), xs)])
    x = np.array(x, float)
    x[6:12] = 0.0
    f0, _, B, _ = (np.asarray(v, float) for v in F(x, np.zeros(problem.nu), np.zeros(problem.nw)))
    u_hold = np.linalg.lstsq(B[6:12], -f0.ravel()[6:12], rcond=None)[0]
    _, A, B, C = (np.asarray(v, float) for v in F(x, u_hold, np.zeros(problem.nw)))
    n = 12
    A, B, C = A[:n, :n], B[:n], C[:, :n]
    R = r_scale * problem.R
    P = solve_continuous_are(A, B, C.T @ problem.Q @ C, R)
    K = np.zeros((problem.nu, m.nx))
    K[:, :n] = -np.linalg.solve(R, B.T @ P)
    if not np.all(np.linalg.eigvals(A + B @ K[:, :n]).real < 0):
        raise SystemExit("posture_lqr_gain: the gain does not stabilise the linearisation")
    return K


def _scenario():
    from clients.sim.catalog import get_scenario

    return get_scenario("kr5-s1")


def build_problem(form: str):
    from clients.sim.context import controller_problem

    variant, update, _ = FORMS[form]
    sc = _scenario()
    cs = sc.controllers.model_dump()
    if update.get("feedback") == "posture_lqr":
        open_loop = controller_problem(sc, variant, robust=True)
        update = {**update, "feedback": {"K": posture_lqr_gain(open_loop, sc.x0).tolist()}}
    cs["robust_problem"] = {**cs["robust_problem"], **update}
    return controller_problem(sc.with_(controllers=cs), variant, robust=True)


def solver_options(form: str) -> dict:
    cs = _scenario().controllers
    return {**cs.solver_options, **cs.robust_options, **CERT, **FORMS[form][2]}


# -- the states -------------------------------------------------------------------------
def make_states(duration: float, path: Path) -> dict:
    """Plant states at the replans of ``duration`` s of kr5-s1 under the scenario's robust RHC."""
    import numpy as np

    from clients.sim.context import Context
    from clients.sim.kr5_runs import build_kr5_controller, run_kr5

    sc = _scenario().with_(duration=duration)
    ctx = Context()
    ctrl = build_kr5_controller("robust-rhc", sc, ctx)
    states, solve = [], ctrl.built.solve

    def logged(x, warm_start=None, **kw):
        sol = solve(x, warm_start=warm_start, **kw)
        states.append({"replan": len(states), "t": round(len(states) * sc.replan_period, 6),
                       "x": np.asarray(x, float).tolist(), "status": sol.status, "solve_s": sol.solve_time_s})
        print(f"replan {len(states) - 1}: t={states[-1]['t']:.1f} status={sol.status} solve={sol.solve_time_s:.2f}s",
              flush=True)
        return sol

    ctrl.built.solve = logged
    rec = run_kr5(sc, ctrl, ctx)
    out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "scenario": sc.key,
           "controller": "robust-rhc", "duration": duration, "success": rec.metrics.get("success"),
           "rms_error": rec.metrics.get("rms_error"), "states": states, "load_avg": os.getloadavg()[0]}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    return out


def closed_loop(form: str, scenario: str, duration: float, certify: bool) -> dict:
    """``duration`` s of ``scenario`` with robust RHC on formulation ``form`` (a single-model
    one), certified at every replan (``certify``) or as the scenario runs it (certificate off);
    every replan's status, gap and times are logged."""
    import numpy as np

    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from clients.sim.kr5_runs import build_kr5_controller, run_kr5

    variant, update, opts = FORMS[form]
    if variant != "single":
        raise SystemExit(f"--forms: the closed loop runs single-model formulations, not {form!r} ({variant})")
    sc = get_scenario(scenario).with_(duration=duration)
    cs = sc.controllers.model_dump()
    cs["robust_problem"] = {**cs["robust_problem"], **update}
    if certify:
        cs["robust_options"] = {**cs["robust_options"], **CERT, **opts}
    sc = sc.with_(controllers=cs)
    ctx = Context()
    ctrl = build_kr5_controller("robust-rhc", sc, ctx)
    log, solve = [], ctrl.built.solve

    def logged(x, warm_start=None, **kw):
        t0, c0 = time.perf_counter(), time.process_time()
        sol = solve(x, warm_start=warm_start, **kw)
        log.append({"replan": len(log), "status": sol.status, "cost": sol.cost, "worst_case": sol.worst_case_cost,
                    "gap": sol.gap, "rounds": len(sol.extras.get("theta_rounds", [])),
                    "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                    "u0": np.asarray(sol.u, float)[:, 0].tolist()})
        print(f"replan {len(log) - 1}: {sol.status} gap={sol.gap:.3g} wall={log[-1]['wall_s']:.1f}s "
              f"cpu={log[-1]['cpu_s']:.1f}s", flush=True)
        return sol

    ctrl.built.solve = logged
    t0 = time.perf_counter()
    rec = run_kr5(sc, ctrl, ctx)
    q = np.asarray(rec.x, float)
    return {"form": form, "scenario": sc.key, "duration": duration, "certify": certify,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "wall_s": time.perf_counter() - t0,
            "load_avg_end": os.getloadavg()[0], "success": rec.metrics.get("success"),
            "reason": rec.metrics.get("reason"), "sse": rec.metrics.get("sse"), "rms_error": rec.metrics.get("rms_error"),
            "max_abs_q5": float(np.nanmax(np.abs(q[:, 4]))), "replans": log,
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6}


# -- the solves (in a fresh process) -------------------------------------------------------
def worker(form: str, states: list[list[float]]) -> dict:
    """Build once, then solve from each state cold (from the nominal optimum, the solver's
    default start), as one online controller or library worker would: the first solve
    pays the one-off builds (the certificate's compiled pieces, sibling NLPs)."""
    import numpy as np

    from offline import certify
    from offline.solvers import make_solver

    best_responses = []  # every best response of a solve: its starts' kinds, values, iterations, CPU times
    solve_br = certify.BestResponse.solve

    def logged_br(self, *args, **kw):
        res = solve_br(self, *args, **kw)
        best_responses.append({"wall_s": res.solve_time_s, "kinds": res.start_kinds, "values": res.per_start,
                               "iterations": res.per_start_iterations, "times": res.per_start_times})
        return res

    certify.BestResponse.solve = logged_br
    if os.environ.get("BENCH_PIECES_JIT") == "casadi":  # the pieces compiled by CasADi's jit (per process), for comparison
        from offline import pieces
        from offline.finegrid import jit_options

        build = pieces.Piece.build.__func__

        def casadi_jit(cls, name, z, c, y, opts=None, compiled=False):
            return build(cls, name, z, c, y, jit_options() if compiled else opts)

        pieces.Piece.build = classmethod(casadi_jit)
    t0 = time.perf_counter()
    problem = build_problem(form)
    solver = make_solver("mcp", **solver_options(form)).build(problem)
    build_s = time.perf_counter() - t0
    rows = []
    for x0 in states:
        x = np.asarray(x0, float)
        if hasattr(problem, "lift_state"):  # a feedback problem solves from (x, x)
            x = problem.lift_state(x)
        t1, c1 = time.perf_counter(), time.process_time()
        best_responses.clear()
        prof = _profiler()
        sol = solver.solve(x) if prof is None else prof.runcall(solver.solve, x)
        if prof is not None:
            prof.dump_stats(os.path.join(os.environ["BENCH_PROFILE_DIR"], f"{form}_{len(rows)}.prof"))
        rounds = sol.extras.get("theta_rounds", [])
        rows.append({"solve_wall_s": time.perf_counter() - t1, "solve_cpu_s": time.process_time() - c1,
                     "status": sol.status, "cost": sol.cost, "worst_case": sol.worst_case_cost, "gap": sol.gap,
                     "iterations": sol.iterations, "message": sol.message[:300],
                     "rounds": [{k: rd.get(k) for k in ("signals", "claimed", "worst_case", "gap", "iterations",
                                                        "solve_s", "certify_s")} for rd in rounds],
                     "certify_s": sol.extras.get("certify_time_s"), "best_responses": list(best_responses),
                     "rss_gb": proc_status_gb(os.getpid(), "VmRSS")})
        print(json.dumps({"progress": len(rows), **rows[-1]}, default=float), file=sys.stderr, flush=True)
    from offline import buildcache

    return {"build_s": build_s, "config_hash": problem.spec.config_hash(), "rows": rows,
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, "build_cache": buildcache.STATS}


def _profiler():
    """A cProfile profiler per solve when ``BENCH_PROFILE_DIR`` names a directory (the
    worker writes ``<form>_<solve>.prof`` there), else None."""
    if not os.environ.get("BENCH_PROFILE_DIR"):
        return None
    import cProfile

    return cProfile.Profile()


def _tree_rss_gb(root: int) -> float:
    """Resident memory of ``root`` and all its descendants (the certificate's gcc included)."""
    parent = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    parent[int(d)] = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    tree, todo = {root}, [root]
    while todo:
        p = todo.pop()
        for c, pp in parent.items():
            if pp == p and c not in tree:
                tree.add(c)
                todo.append(c)
    return sum(proc_status_gb(p, "VmRSS") for p in tree)


def run_chain(form: str, states: list[list[float]], mem_gb: float, timeout: float) -> dict:
    """One worker process for ``states``: its result, wall and CPU time (children's rusage:
    the worker and everything it waited for, gcc included), and the sampled peaks of its own
    resident memory and of its whole process tree's."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    cmd = ["nice", "-n", "5", sys.executable, str(Path(__file__).resolve()), "--worker", form,
           "--x0", json.dumps(states)]
    cap = int(mem_gb * 1e9)
    load0 = os.getloadavg()[0]
    run = run_sampled(cmd, env=env, cwd=ROOT, timeout=timeout,
                      preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (cap, cap)),
                      samplers={"own": lambda pid: proc_status_gb(pid, "VmRSS"), "tree": _tree_rss_gb})
    out = {"process_wall_s": run.wall_s, "process_cpu_s": run.cpu_s,
           "peak_rss_sampled_gb": run.peaks["own"], "peak_tree_rss_sampled_gb": run.peaks["tree"],
           "load_avg_start": load0, "load_avg_end": os.getloadavg()[0]}
    done = [json.loads(line) for line in run.stderr.splitlines() if line.startswith('{"progress"')]
    if run.timed_out or run.returncode != 0:
        tail = [line for line in run.stderr.strip().splitlines() if not line.startswith('{"progress"')] or [""]
        out.update(failed=True, error=f"stopped after the {timeout:g} s limit" if run.timed_out else tail[-1][:300],
                   returncode=run.returncode, rows=done)
        return out
    out.update(json.loads(run.stdout.strip().splitlines()[-1]))
    return out


# -- the table ----------------------------------------------------------------------------
def _fmt(v, spec: str) -> str:
    return "–" if v is None or v != v else format(v, spec)


def table(chains: list[dict]) -> str:
    head = ("| formulation | state (t s) | status | claim | worst case | gap | rounds | solve wall / CPU s | "
            "RSS GB (process peak, tree peak) | load |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for ch in chains:
        for i, (k, r) in enumerate(zip(ch["replans"], ch.get("rows") or [])):
            lines.append(
                f"| {ch['form']}{' (first: builds)' if i == 0 else ''} | {k} ({ch['t'][i]:.1f}) | {r.get('status')} | "
                f"{_fmt(r.get('cost'), '.6g')} | {_fmt(r.get('worst_case'), '.6g')} | {_fmt(r.get('gap'), '.3%')} | "
                f"{len(r.get('rounds') or [])} | {r['solve_wall_s']:.1f} / {r['solve_cpu_s']:.1f} | "
                f"{max(ch.get('peak_rss_gb') or 0, ch['peak_rss_sampled_gb']):.2f}, {ch['peak_tree_rss_sampled_gb']:.2f} | "
                f"{ch['load_avg_start']:.1f}–{ch['load_avg_end']:.1f} |")
        if ch.get("failed"):
            lines.append(f"| {ch['form']} | (stopped) | failed: {ch.get('error')} | | | | | | | |")
        lines.append(f"| {ch['form']}: whole process | {len(ch['replans'])} states | build {_fmt(ch.get('build_s'), '.1f')} s "
                     f"| | | | | {ch['process_wall_s']:.1f} / {ch['process_cpu_s']:.1f} | | |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("step", nargs="?", choices=("states", "run", "loop", "table"), default="table")
    ap.add_argument("--duration", type=float, default=2.5, help="closed-loop seconds of the states step")
    ap.add_argument("--forms", default="const", help=f"comma-separated formulations: {', '.join(FORMS)}")
    ap.add_argument("--states", default="10", help="comma-separated replan numbers of the states file, "
                    "solved in this order in one process per formulation")
    ap.add_argument("--scenario", default="kr5-s1", help="scenario of the loop step")
    ap.add_argument("--no-certify", action="store_true", help="loop step: the certificate off (as the scenario runs)")
    ap.add_argument("--loop-json", type=Path, default=LOOP_JSON)
    ap.add_argument("--mem-gb", type=float, default=4.0, help="address-space cap of each worker")
    ap.add_argument("--timeout", type=float, default=1800.0, help="time limit of each worker, s")
    ap.add_argument("--states-json", type=Path, default=STATES_JSON)
    ap.add_argument("--json", type=Path, default=RUNS_JSON)
    ap.add_argument("--tag", default="", help="run step: a label kept with each chain and part of its identity "
                    "(the same chain again, e.g. with a filled build cache)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--x0", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        print(json.dumps(worker(a.worker, json.loads(a.x0)), default=float))
        return
    if a.step == "states":
        out = make_states(a.duration, a.states_json)
        print(f"{len(out['states'])} states, success={out['success']}, rms={out['rms_error']} -> {a.states_json}")
        return
    if a.step == "loop":
        loops = json.loads(a.loop_json.read_text()) if a.loop_json.exists() else {"runs": []}
        res = closed_loop(a.forms.split(",")[0], a.scenario, a.duration, not a.no_certify)
        loops["runs"].append(res)
        a.loop_json.parent.mkdir(parents=True, exist_ok=True)
        a.loop_json.write_text(json.dumps(loops, indent=1, default=float))
        st = [r["status"] for r in res["replans"]]
        print(f"{res['scenario']} {res['form']} certify={res['certify']} {res['duration']:g} s: success={res['success']} "
              f"sse={res['sse']:.4g} rms={res['rms_error']:.4g} max|q5|={res['max_abs_q5']:.3f} "
              f"statuses={ {s_: st.count(s_) for s_ in set(st)} } max gap={max(r['gap'] for r in res['replans']):.3g} "
              f"mean replan wall={sum(r['wall_s'] for r in res['replans']) / len(st):.1f}s -> {a.loop_json}")
        return
    done = json.loads(a.json.read_text()) if a.json.exists() else {"chains": []}
    if a.step == "run":
        states = json.loads(a.states_json.read_text())["states"]
        picks = [int(s) for s in a.states.split(",")]
        for form in a.forms.split(","):
            if form not in FORMS:
                raise SystemExit(f"--forms: unknown formulation {form!r}; known: {', '.join(FORMS)}")
            def same(c):
                return c["form"] == form and c["replans"] == picks and c.get("tag", "") == a.tag

            if any(same(c) and not c.get("failed") for c in done["chains"]):
                continue  # resumable: this chain ran (a failed one runs again and replaces it)
            done["chains"] = [c for c in done["chains"] if not same(c)]
            chain = {"form": form, "replans": picks, "tag": a.tag, "build_cache_dir": os.environ.get("RTLIB_CACHE_DIR"),
                     "pieces_jit": os.environ.get("BENCH_PIECES_JIT", "cache"), "t": [states[k]["t"] for k in picks],
                     "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "variant": FORMS[form][0],
                     "problem_update": FORMS[form][1], "options": solver_options(form), "mem_cap_gb": a.mem_gb,
                     **run_chain(form, [states[k]["x"] for k in picks], a.mem_gb, a.timeout)}
            done["chains"].append(chain)
            a.json.parent.mkdir(parents=True, exist_ok=True)
            a.json.write_text(json.dumps(done, indent=1, default=float))
            print(f"{form}: wall={chain['process_wall_s']:.1f} cpu={chain['process_cpu_s']:.1f} "
                  f"{'failed: ' + chain['error'] if chain.get('failed') else ''}", flush=True)
    print(table(done["chains"]))


if __name__ == "__main__":
    main()
