"""The speed targets of certified robust solves, old code against new, side by side.

``old`` is the code of main at commit 5df9b29 with its defaults, extracted with
``git archive`` into ``--old-tree`` (default ``benchmarks/results/old-5df9b29``; no git
worktree is registered); ``new`` is this checkout with the settings a library run file
would set (``NEW`` below; empty where the new defaults are meant). Every case runs in
fresh subprocesses (this script with ``--worker``, or ``rtlib solve``), old then new
alternately per repeat, one at a time, so the shared machine's load falls on both alike.
Each tree has its own build-cache directory: the first ``rtlib solve`` fills it (cold),
the later ones load from it (warm).

Cases (``--cases``, comma-separated):

* ``toy2d_mcp``, ``toy2d_exchange`` — ``rtlib solve --system toy2d -p nodes=50 --x0 1,1``
  in a fresh process: the time the command reports and the whole command's wall time;
* ``toy2d_exchange_chain`` — exchange solves on Sobol states in one process, as a library
  worker runs them (the builds of each scenario count fall on the first points);
* ``biped3_nominal`` — certified nominal points (nominal solve + certificate) on Sobol
  states, warm-started from the previous point as a library worker does;
* ``biped3_rounds`` — MCP with θ(t) rounds (``theta_rounds=4, gap_tol=0.01``, 10 × 7
  mesh, 5 θ pieces) in a warm chain of initial states, as ``bench_robots.py --chain``;
* ``kr5_rounds`` — one kr5 MCP solve with θ(t) rounds (5 × 4 mesh, γ = 10) under
  ``ulimit -v`` (``--kr5-mem-gb``) with its peak RSS (VmHWM, sampled, so a run the cap
  stops has one too) and a time limit (``--kr5-timeout``). ``--kr5-old COMMIT`` runs the
  same case on that commit's sources (``git archive`` into ``benchmarks/results/old-COMMIT``)
  after the new code, under the same cap; without it the old code's run of 2026-12-16
  (461 s, 8–15 GB) is cited from docs/benchmarks.md;
* ``kr5_rounds_v4`` — the same solve (θ pieces, rounds, cap; compiled certificate) on
  scenarios v4's online robust problem (kr5-s1's mesh and ``controllers.robust_problem``:
  posture term, γ = 10), new code only.

The first point of a worker includes its one-off builds (compiled pieces, sibling NLPs)
and is reported apart; medians are over the rest. Prints a table with each target and
by how much it is missed, and writes JSON (``--json``)::

    .venv/bin/python benchmarks/bench_targets.py                         # all but kr5
    .venv/bin/python benchmarks/bench_targets.py --cases kr5_rounds --kr5-mem-gb 4 --kr5-old 1ba378c
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from childproc import proc_status_gb, run_sampled  # beside this script

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
OLD_COMMIT = "5df9b29"

#: Settings of the new code per case (solver options on top of the case's own).
NEW = {
    "toy2d_mcp": {},
    "toy2d_exchange": {"graph": "mx"},  # not the default: SX solves faster once built (docs/benchmarks.md)
    "toy2d_exchange_chain": {"graph": "mx"},
    "biped3_nominal": {"certify_cold_starts": "theta_ub", "certify_jit": True},
    "biped3_rounds": {"certify_jit": True},  # every cold start: θ_ub alone misses MCP controls' worst cases
    "kr5_rounds": {},
    "kr5_rounds_v4": {"certify_jit": True},
}
#: Targets: (what is compared, seconds).
TARGETS = {
    "toy2d_mcp": ("warm solve reported", 0.05),
    "toy2d_exchange": ("warm solve reported", 0.5),
    "toy2d_exchange_chain": ("median s / point", None),
    "biped3_nominal": ("median s / point", 1.0),
    "biped3_rounds": ("median s / point", 1.5),
    "kr5_rounds": ("solve s", 120.0),
    "kr5_rounds_v4": ("solve s", 120.0),
}
KR5_X0 = "0,-1.58813,1.79118,0,0.230702,0,0.0831959,0.529852,-0.482395,0.00338198,-0.214053,0,0"
KR5_PROBLEM = {"nodes": 4, "intervals": 5, "horizon": 0.5, "R": [1e-5, 1e-5, 1e-5, 1e-2, 1e-2, 1e-2],
               "gamma": 10.0, "theta_pieces": 5}
KR5_OPTIONS = {"control_modes": 3, "theta_rounds": 3, "certify_substeps": 1,
               "certify_ipopt": {"mumps_scaling": 0, "mu_strategy": "adaptive"}}
#: The old code's kr5 run, from docs/benchmarks.md ("θ(t) rounds on the arm", 2026-12-16).
KR5_OLD_CITED = {"solve_s": 461.275, "peak_gb": "8-15 (8.4 GB after the 3-signal NLP on 5 x 6 nodes, "
                 "14.7 GB on 5 x 8)", "status": "not_certified", "worst_case": 0.100896, "cited": True}


# -- workers (run inside the tree under test; only APIs that both trees have) -------------
def _sobol_states(problem, n: int):
    from scipy.stats import qmc

    lo, hi = problem.domain_low, problem.domain_high
    return lo + (hi - lo) * qmc.Sobol(len(lo), seed=0).random(n)


def _chain(problem, solver, states) -> list[dict]:
    rows, prev = [], None
    for x0 in states:
        t0, c0 = time.perf_counter(), time.process_time()
        sol = solver.solve(x0, warm_start=prev)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        prev = sol if sol.success else None
        rows.append({"wall_s": wall, "cpu_s": cpu, "status": sol.status, "cost": sol.cost, "worst_case": sol.worst_case_cost,
                     "gap": sol.gap, "iterations": sol.iterations, "message": sol.message,
                     "rounds": len(sol.extras.get("theta_rounds", [])),
                     "round_times": [{k: rd.get(k) for k in ("ipopt_s", "solve_s", "certify_s", "iterations", "gap")}
                                     for rd in sol.extras.get("theta_rounds", [])]})
    return rows


def _kr5_v4_problem() -> dict:
    """kr5-s1's (v4) online robust problem (its problem with ``controllers.robust_problem`` on top:
    8 nodes on one 0.5 s interval, the posture term, γ = 10) with θ(t) on KR5_PROBLEM's pieces."""
    from clients.sim.catalog import get_scenario

    sc = get_scenario("kr5-s1")
    return {**sc.problem, **sc.controllers.robust_problem, "theta_pieces": KR5_PROBLEM["theta_pieces"]}


def worker(case: str, options: dict, points: int) -> dict:
    import numpy as np

    from offline.solvers import make_solver
    from offline.systems import get_system

    t0 = time.perf_counter()
    if case == "toy2d_exchange_chain":
        problem = get_system("toy2d").problem(nodes=50)
        solver = make_solver("exchange", **options).build(problem)
        build = time.perf_counter() - t0
        rows = _chain(problem, solver, _sobol_states(problem, points))
    elif case == "biped3_nominal":
        problem = get_system("biped3").problem()
        solver = make_solver("nominal", **options).build(problem)
        build = time.perf_counter() - t0
        rows = _chain(problem, solver, _sobol_states(problem, points))
    elif case == "biped3_rounds":
        from benchmarks.bench_robots import initial_states  # noqa: PLC0415 (the same states as bench_robots)
        from offline.systems import biped3

        problem = biped3.SYSTEM.problem("single", nodes=7, intervals=10, theta_pieces=5)
        solver = make_solver("mcp", certify=True, theta_rounds=4, gap_tol=0.01, **options).build(problem)
        build = time.perf_counter() - t0
        rows = _chain(problem, solver, initial_states(problem, points))
    elif case in ("kr5_rounds", "kr5_rounds_v4"):
        from offline.systems import kr5

        problem = kr5.SYSTEM.problem("single", **(_kr5_v4_problem() if case == "kr5_rounds_v4" else KR5_PROBLEM))
        solver = make_solver("mcp", certify=True, **{**KR5_OPTIONS, **options}).build(problem)
        build = time.perf_counter() - t0
        rows = _chain(problem, solver, [np.array([float(v) for v in KR5_X0.split(",")])])
    else:
        raise SystemExit(f"--worker: unknown case {case!r}")
    return {"build_s": build, "rows": rows, "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6}


# -- the driver ----------------------------------------------------------------------------
def old_tree(path: Path, commit: str = OLD_COMMIT) -> Path:
    """The sources of ``commit`` (default: main at OLD_COMMIT), extracted once (git archive, no worktree)."""
    if not (path / "offline").is_dir():
        path.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(path)], input=archive.stdout, check=True)
    return path


def _limit(gb: float | None):
    if gb is None:
        return None
    return lambda: resource.setrlimit(resource.RLIMIT_AS, (int(gb * 1e9), int(gb * 1e9)))


def run_cli(tree: Path, cache: Path, solver: str, options: dict) -> dict:
    env = {**os.environ, "RTLIB_CACHE_DIR": str(cache), "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1"}
    opts = [a for k, v in options.items() for a in ("-o", f"{k}={json.dumps(v) if not isinstance(v, str) else v}")]
    cmd = [sys.executable, "-m", "clients.cli.app", "solve", "--system", "toy2d", "-p", "nodes=50",
           "--solver", solver, "--x0", "1,1", *opts]
    t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(["nice", "-n", "5", *cmd], env=env, cwd=tree, capture_output=True, text=True, timeout=1800)
    wall, c1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime)
    line = (proc.stdout.strip().splitlines() or [""])[0]
    m = re.search(r"status=(\S+) cost=(\S+) worst_case=(\S+) .*iterations=(\d+) time=([\d.]+)s", line)
    if m is None:
        raise SystemExit(f"{' '.join(cmd)} (in {tree}) printed {line!r}:\n{proc.stderr[-2000:]}")
    return {"status": m[1], "cost": float(m[2]), "worst_case": float(m[3]), "iterations": int(m[4]),
            "solve_s": float(m[5]), "wall_s": wall, "cpu_s": cpu, "line": line}


def run_worker(tree: Path, cache: Path, case: str, options: dict, points: int, mem_gb: float | None,
               timeout: float | None = None) -> dict:
    env = {**os.environ, "RTLIB_CACHE_DIR": str(cache), "PYTHONPATH": f"{tree}{os.pathsep}{ROOT}",
           "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    cmd = ["nice", "-n", "5", sys.executable, str(Path(__file__).resolve()), "--worker", case,
           "--options", json.dumps(options), "--points", str(points)]
    # nice execs python: the child's pid is the worker's
    run = run_sampled(cmd, env=env, cwd=tree, timeout=timeout, preexec_fn=_limit(mem_gb),
                      samplers={"hwm": lambda pid: proc_status_gb(pid, "VmHWM")})
    if run.timed_out or run.returncode != 0:
        err = f"stopped after the {timeout:g} s limit" if run.timed_out else None
        return {"failed": True, "returncode": run.returncode,
                "stderr": (run.stderr[-3000:] + ("\n" + err if err else "")),
                "process_s": run.wall_s, "peak_rss_sampled_gb": run.peaks["hwm"]}
    out = json.loads(run.stdout.strip().splitlines()[-1])
    out["process_s"], out["peak_rss_sampled_gb"] = run.wall_s, run.peaks["hwm"]
    return out


def summarise(case: str, runs: list[dict]) -> dict:
    import numpy as np

    if case in ("toy2d_mcp", "toy2d_exchange"):
        cold, warm = runs[0], runs[1:] or runs[:1]
        return {"cold_solve_s": cold["solve_s"], "cold_wall_s": cold["wall_s"],
                "warm_solve_s": float(np.median([r["solve_s"] for r in warm])),
                "warm_wall_s": float(np.median([r["wall_s"] for r in warm])),
                "warm_cpu_s": float(np.median([r["cpu_s"] for r in warm])),
                "cost": cold["cost"], "worst_case": cold["worst_case"], "status": cold["status"]}
    run = runs[0]
    if run.get("failed"):
        last = (run["stderr"].strip().splitlines() or [""])[-1]
        return {"failed": True, "returncode": run["returncode"], "error": last, "process_s": run["process_s"],
                "peak_rss_gb": run.get("peak_rss_sampled_gb")}
    rows = run["rows"]
    rest = rows[1:] or rows
    return {"build_s": run["build_s"], "first_point_s": rows[0]["wall_s"],
            "median_point_s": float(np.median([r["wall_s"] for r in rest])),
            "max_point_s": float(max(r["wall_s"] for r in rest)),
            "median_point_cpu_s": float(np.median([r["cpu_s"] for r in rest])), "peak_rss_gb": run["peak_rss_gb"],
            "statuses": [r["status"] for r in rows], "worst_cases": [r["worst_case"] for r in rows],
            "costs": [r["cost"] for r in rows], "rounds": [r["rounds"] for r in rows]}


def measured(case: str, s: dict) -> float:
    if s.get("failed"):
        return float("nan")
    if case in ("toy2d_mcp", "toy2d_exchange"):
        return s["warm_solve_s"]
    return s.get("solve_s", s.get("median_point_s"))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default="toy2d_mcp,toy2d_exchange,biped3_nominal,biped3_rounds")
    ap.add_argument("--repeats", type=int, default=3, help="warm rtlib solve runs per toy2d case (after the cold one)")
    ap.add_argument("--points", type=int, default=4, help="states per biped3 worker (the first includes builds)")
    ap.add_argument("--old-tree", type=Path, default=HERE / "results" / f"old-{OLD_COMMIT}")
    ap.add_argument("--kr5-mem-gb", type=float, default=8.0, help="address-space cap of the kr5 worker")
    ap.add_argument("--kr5-timeout", type=float, default=1800.0, help="time limit of each kr5 worker, s")
    ap.add_argument("--kr5-options", default=None, help="solver options of the new kr5 run (JSON; default NEW's)")
    ap.add_argument("--kr5-old", default="", help="commit whose sources run the kr5 case as 'old' (default: cited)")
    ap.add_argument("--json", type=Path, default=HERE / "results" / "bench_targets.json")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--options", default="{}", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.worker, json.loads(args.options), args.points), default=float))
        return

    trees = {"old": old_tree(args.old_tree), "new": ROOT}
    out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "old": f"main at {OLD_COMMIT}, its defaults",
           "kr5_old": args.kr5_old or "cited",
           "new": "this checkout", "new_settings": NEW, "load_avg_start": os.getloadavg()[0], "cases": {}}
    with tempfile.TemporaryDirectory(prefix="rtlib-targets-") as tmp:
        caches = {k: Path(tmp) / k for k in trees}
        for case in args.cases.split(","):
            if case not in TARGETS:
                raise SystemExit(f"--cases: unknown case {case!r}; known: {', '.join(TARGETS)}")
            runs: dict[str, list[dict]] = {"old": [], "new": []}
            if case in ("toy2d_mcp", "toy2d_exchange"):
                solver = case.split("_")[1]
                for _ in range(1 + args.repeats):
                    for v in ("old", "new"):
                        runs[v].append(run_cli(trees[v], caches[v], solver, NEW[case] if v == "new" else {}))
                        print(f"{case} {v}: {runs[v][-1]['line']}  (wall {runs[v][-1]['wall_s']:.2f} s)", flush=True)
            elif case in ("kr5_rounds", "kr5_rounds_v4"):
                kr5_trees = {"new": ROOT}
                if args.kr5_old and case == "kr5_rounds":
                    kr5_trees["old"] = old_tree(HERE / "results" / f"old-{args.kr5_old}", args.kr5_old)
                for v, tree in kr5_trees.items():  # the new code first: its result is the one that must come back
                    new_opts = NEW[case] if args.kr5_options is None else json.loads(args.kr5_options)
                    runs[v].append(run_worker(tree, caches[v], case, new_opts if v == "new" else {}, 1,
                                              args.kr5_mem_gb, args.kr5_timeout))
                    print(f"{case} {v}: {json.dumps(summarise(case, runs[v]), default=float)}", flush=True)
            else:
                for v in ("old", "new"):
                    runs[v].append(run_worker(trees[v], caches[v], case, NEW[case] if v == "new" else {},
                                              args.points, None))
                    print(f"{case} {v}: {json.dumps(summarise(case, runs[v]), default=float)}", flush=True)
            summary = {v: summarise(case, rs) for v, rs in runs.items() if rs}
            if case in ("kr5_rounds", "kr5_rounds_v4"):
                if case == "kr5_rounds":
                    summary.setdefault("old", KR5_OLD_CITED)
                for s in summary.values():
                    if not s.get("failed") and "first_point_s" in s:
                        s["solve_s"] = s["first_point_s"]
            out["cases"][case] = {"summary": summary, "runs": runs, "load_avg": os.getloadavg()[0]}
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(out, indent=1, default=float))  # after every case: a cut run keeps it

    kr5_old = f" (kr5_rounds: old = {args.kr5_old})" if args.kr5_old else ""
    print(f"\n{out['date']}; old = main at {OLD_COMMIT} (defaults){kr5_old}, new = this checkout with NEW settings; "
          "one process at a time, shared machine")
    head = f"{'case':15s} {'measure':22s} {'old':>9s} {'new':>9s} {'old/new':>8s} {'target':>7s}  verdict"
    print(head + "\n" + "-" * len(head))
    for case, res in out["cases"].items():
        what, target = TARGETS[case]
        old, new = (measured(case, res["summary"].get(v, {"failed": True})) for v in ("old", "new"))
        sn = res["summary"].get("new", {})
        unsolved = [st for st in sn.get("statuses", [sn.get("status")]) if st not in (None, "optimal", "certified")]
        verdict = ("failed: " + sn.get("error", "")[:60] if new != new
                   else f"not met: status {unsolved[0]}" if unsolved
                   else "no target" if target is None else "met" if new <= target
                   else f"missed by {new / target:.1f}x ({new - target:+.2f} s)")
        res["target_s"], res["verdict"] = target, verdict
        print(f"{case:15s} {what:22s} {old:9.3f} {new:9.3f} {old / new:8.1f} {target or float('nan'):7.2f}  {verdict}")
        wo, wn = (res["summary"].get(v, {}).get("worst_cases") for v in ("old", "new"))
        if isinstance(wo, list) and isinstance(wn, list) and len(wo) == len(wn):
            dev = max(abs(n / o - 1) for o, n in zip(wo, wn))
            res["worst_case_max_rel_diff"] = dev
            print(f"{'':15s} worst cases new vs old, state by state: max relative difference {dev:.2g}")
        extra = {v: {k: s[k] for k in ("cold_solve_s", "cold_wall_s", "warm_wall_s", "warm_cpu_s", "first_point_s",
                                       "median_point_cpu_s", "build_s", "peak_rss_gb", "statuses", "rounds", "error",
                                       "process_s")
                     if k in s} for v, s in res["summary"].items()}
        print(f"{'':15s} {json.dumps(extra, default=lambda x: round(x, 3) if isinstance(x, float) else x)}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1, default=float))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
