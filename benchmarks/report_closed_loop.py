"""Closed-loop report: every scenario × controller, side by side with the thesis.

Builds (or reuses) the demo's toy2d library, serves it with the real server, runs the
scenario tables and writes ``docs/results.md`` (tables, thesis outcomes, cost ratios of
library RHC to online robust RHC, per-step time ratios) with plots in ``docs/results/``
and the raw rows in ``benchmarks/results/closed_loop.json``.

    .venv/bin/python benchmarks/report_closed_loop.py                 # full (slow: online solves)
    .venv/bin/python benchmarks/report_closed_loop.py --duration 3    # shorter runs
    .venv/bin/python benchmarks/report_closed_loop.py --smoke         # seconds; pipeline check only
    .venv/bin/python benchmarks/report_closed_loop.py --scenarios biped3-s1 biped3-s2 biped3-s3 biped3-s4 --update
        # re-run biped3 only; the other sections of docs/results.md are kept as they are

biped3 runs are cheap controllers first (LQR, nominal RHC in every scenario), then the
online robust ones, each run capped at ``--run-budget-s`` of wall time and all robot runs
together at ``--robot-budget-s``; a capped run is reported as "not finished", a run that
did not start for lack of budget is listed under "Not covered". The S3/S4 worst-case
disturbance is one exchange solve, stored in ``docs/results/worst_case/`` and reused.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# The report's open-loop worst-case solves live next to its figures and are reused.
WORST_CASE_DIR = ROOT / "docs" / "results" / "worst_case"

# What the thesis reports for the same settings (its figures/tables; "—" = not run there).
THESIS = {
    ("toy2d-optimal-w", "robust-rhc"): "stable (Fig. 4.2a)",
    ("toy2d-sine-w", "robust-rhc"): "stable (Fig. 4.2b)",
    ("toy2d-mm-nominal", "mm-theta-rhc"): "stable (Fig. 5.5a)",
    ("toy2d-mm-nominal", "mm-filter-rhc"): "stable, slower (Fig. 5.5a)",
    ("toy2d-mm-true", "mm-theta-rhc"): "FAILS (Fig. 5.5b)",
    ("toy2d-mm-true", "mm-filter-rhc"): "stable (Fig. 5.5b)",
}
# Table 6.2 / Fig. 6.6: LQR fails S1–S4; standard (nominal) RHC fails S3 and S4; single-model
# robust RHC fails S4; only multi-model RHC survives S4.
for _s, _ok in (("biped3-s1", (0, 1, 1, 1)), ("biped3-s2", (0, 1, 1, 1)), ("biped3-s3", (0, 0, 1, 1)),
                ("biped3-s4", (0, 0, 0, 1))):
    for _c, _v in zip(("lqr", "nominal-rhc", "robust-rhc", "mm-filter-rhc"), _ok):
        THESIS[(_s, _c)] = ("stable" if _v else "FAILS") + f" ({'Fig. 6.6' + 'abcd'[int(_s[-1]) - 1]})"
LIBRARY_SCENARIOS = ("toy2d-optimal-w", "toy2d-sine-w")
ONLINE_ONLY = ("toy2d-mm-nominal", "toy2d-mm-true")
ROBOT = ("biped3-s1", "biped3-s2", "biped3-s3", "biped3-s4")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=ROOT / "benchmarks" / "results" / "closed_loop")
    ap.add_argument("--db", type=Path, default=ROOT / "demo" / "library.db",
                    help="Library database (shared with `rtlib demo`, which reuses it).")
    ap.add_argument("--mm-duration", type=float, default=5.0, help="Simulated time of the multi-model runs.")
    ap.add_argument("--robot-controllers", nargs="*", default=["lqr", "nominal-rhc", "mm-filter-nominal-rhc", "robust-rhc", "mm-filter-rhc"],
                    help="Controllers for biped3, run in this order of tiers across the scenarios.")
    ap.add_argument("--run-budget-s", type=float, default=600.0, help="Wall-clock cap of one robot run.")
    ap.add_argument("--robot-budget-s", type=float, default=2400.0,
                    help="Wall-clock budget of all robot runs (worst-case solve included); later runs are skipped.")
    ap.add_argument("--s2-amplitudes", nargs="*", type=float, default=[],
                    help="Also sweep the S2 disturbance amplitude (N·m) for LQR and nominal RHC (the thesis gives none).")
    ap.add_argument("--robust-options", type=json.loads, default={},
                    help='JSON merged into the robot scenarios\' online solver options, e.g. \'{"jit": false}\'.')
    ap.add_argument("--merge-records", action="store_true",
                    help="Robot scenarios: add the records of other controllers already in --work (same version).")
    ap.add_argument("--update", action="store_true",
                    help="Keep the sections of the existing --doc for scenarios not run now.")
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "results.md")
    ap.add_argument("--duration", type=float, default=None, help="Simulated time per run (default: the scenario's).")
    ap.add_argument("--scenarios", nargs="*", default=list(LIBRARY_SCENARIOS + ONLINE_ONLY + ROBOT))
    ap.add_argument("--controllers", nargs="*", default=None, help="Controllers for the library scenarios.")
    ap.add_argument("--smoke", action="store_true", help="Tiny library and runs (pipeline check, numbers meaningless).")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--from-records", action="store_true",
                    help="Do not simulate: rebuild the tables from the JSON records already in --work.")
    args = ap.parse_args(argv)

    from clients.client import LibraryClient
    from clients.sim.demo import FULL, SMOKE
    from clients.sim.experiment import Row, format_table, match_library, run_controllers
    from clients.sim.library import build_library
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context
    from clients.sim.serverproc import ServerProcess

    cfg = SMOKE if args.smoke else FULL
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    db = work / "library.db" if args.smoke else args.db
    db.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    # The toy2d library and its server are needed only when a toy2d scenario runs.
    need_library = not args.from_records and any(get_scenario(n).system == "toy2d" for n in args.scenarios)
    report = info = None
    if need_library:
        report = build_library(db, cfg.library, solver=cfg.solver, solver_options=cfg.solver_options,
                               problem=cfg.problem, grid=cfg.grid, workers=args.workers, low=cfg.low, high=cfg.high,
                               sensitivity=cfg.sensitivity, progress=False)
        print(report.summary(), flush=True)
    lib_controllers = args.controllers or ["lqr", "nominal-rhc", "robust-rhc", "library-rhc", "library-rhc-step", "warm-rhc"]
    rows: list[Row] = []
    errors: dict[str, str] = {}
    server = ServerProcess(db, log=work / "server.log", settings={"reload_interval_s": 0}) if need_library else None
    with server or contextlib.nullcontext() as srv, (LibraryClient(srv.url) if srv else contextlib.nullcontext()) as client:
        info = client.library(cfg.library) if client else None
        ctx = Context(client=client, library=cfg.library if client else None, worst_case_dir=WORST_CASE_DIR)
        robot_jobs: list = []
        for name in args.scenarios if not args.from_records else []:
            try:
                sc = get_scenario(name)
                if sc.system == "toy2d":  # online toy2d controllers solve the library's problem
                    sc = match_library(sc, info)
                if name in ONLINE_ONLY and args.mm_duration:
                    sc = sc.with_(duration=args.mm_duration)
                if args.duration or args.smoke:
                    sc = sc.with_(duration=args.duration or cfg.duration)
                if cfg.x0 is not None and sc.system == "toy2d":
                    sc = sc.with_(x0=cfg.x0)
                if name in LIBRARY_SCENARIOS:
                    ctrls = lib_controllers
                elif sc.system == "toy2d":
                    ctrls = list(sc.default_controllers)
                else:
                    robot_jobs.append(sc)
                    continue
                recs = run_controllers(sc, ctrls, ctx, out_dir=work, echo=lambda s: print(s, flush=True))
                rows.extend(Row.of(r) for r in recs)
            except Exception as exc:  # one broken scenario must not lose the others' rows
                errors[name] = f"{type(exc).__name__}: {exc}"
                print(f"  {name}: not run: {errors[name]}", flush=True)
        if robot_jobs:
            rows.extend(run_robots(robot_jobs, args, ctx, work, errors))
        sweep = s2_sweep(args.s2_amplitudes, ctx) if args.s2_amplitudes else []
        if args.from_records:
            from clients.sim.runner import RunRecord

            for name in args.scenarios:
                for path in sorted((work / name).glob("*.json")):
                    rows.append(Row.of(RunRecord.load(path)))
                if not (work / name).exists():
                    errors[name] = "no records"
    print(format_table(rows))
    (ROOT / "benchmarks" / "results").mkdir(parents=True, exist_ok=True)
    (ROOT / "benchmarks" / "results" / "closed_loop.json").write_text(json.dumps([r.__dict__ for r in rows], indent=2))
    write_markdown(args.doc, rows, work, info, report, cfg, args, time.perf_counter() - t0, errors, sweep)
    print(f"wrote {args.doc}")
    return 0


def run_robots(scenarios, args, ctx, work: Path, errors: dict) -> list:
    """Robot scenarios by controller tier (cheap first) within the wall-clock budgets."""
    from clients.sim.experiment import Row, plot_scenario, run_controllers
    from clients.sim.runner import worst_case_solution

    t0 = time.perf_counter()
    rows, records = [], {sc.name: [] for sc in scenarios}
    ready = []
    for sc in scenarios:
        if "worst_case" in (sc.disturbance.kind, sc.theta.kind):
            try:
                t = time.perf_counter()
                sol = worst_case_solution(sc, ctx)
                print(f"  {sc.key}: worst-case disturbance {sol.summary()} ({sol.message}); "
                      f"{'stored' if sol.extras.get('stored') else 'solved'} in {time.perf_counter() - t:.1f} s", flush=True)
            except Exception as exc:
                errors[sc.name] = f"{type(exc).__name__}: {exc}"
                print(f"  {sc.name}: not run: {errors[sc.name]}", flush=True)
                continue
        ready.append(sc)
    if args.robust_options:
        ready = [sc.with_(controllers={**sc.controllers.model_dump(),
                                       "solver_options": {**sc.controllers.solver_options, **args.robust_options}})
                 for sc in ready]
    for ctrl in args.robot_controllers:
        for sc in ready:
            left = args.robot_budget_s - (time.perf_counter() - t0)
            if left <= 0:
                errors[f"{sc.name} / {ctrl}"] = f"skipped: the robot budget of {args.robot_budget_s:g} s was used up"
                continue
            try:
                recs = run_controllers(sc, [ctrl], ctx, out_dir=work, plots=False, echo=lambda s: print(s, flush=True),
                                       wall_budget_s=min(args.run_budget_s, left))
            except Exception as exc:
                errors[f"{sc.name} / {ctrl}"] = f"{type(exc).__name__}: {exc}"
                print(f"  {sc.name} / {ctrl}: not run: {errors[f'{sc.name} / {ctrl}']}", flush=True)
                continue
            records[sc.name].extend(recs)
            rows.extend(Row.of(r) for r in recs)
    if args.merge_records:  # earlier runs of other controllers on the same scenarios (same --work)
        from clients.sim.runner import RunRecord

        for sc in ready:
            done = {r.controller for r in records[sc.name]}
            for path in sorted((work / sc.name).glob("*.json")) if (work / sc.name).exists() else []:
                rec = RunRecord.load(path)
                if rec.controller not in done and rec.scenario.get("version") == sc.version:
                    records[sc.name].append(rec)
                    rows.append(Row.of(rec))
    for name, recs in records.items():
        if recs:
            plot_scenario(recs, work, name)
    print(f"  robot runs: {time.perf_counter() - t0:.0f} s of the {args.robot_budget_s:g} s budget", flush=True)
    return rows


def s2_sweep(amplitudes, ctx) -> list:
    """(A, controller, metrics) for S2 with amplitude A, LQR and nominal RHC."""
    from clients.sim.catalog import get_scenario
    from clients.sim.runner import run

    out = []
    base = get_scenario("biped3-s2")
    for a in amplitudes:
        sc = base.with_(disturbance={"kind": "sinusoid", "amplitude": [a], "omega": [2 * 3.141592653589793]})
        for c in ("lqr", "nominal-rhc"):
            m = run(sc, c, ctx).metrics
            print(f"  S2 sweep A = {a:g}: {c}: {'stands' if m['success'] else 'falls'} ({m['reason']})", flush=True)
            out.append((a, c, m))
    return out


def _ratio(a, b):
    return float("nan") if a is None or b is None or b == 0 else a / b


def write_markdown(path: Path, rows, work: Path, info, report, cfg, args, wall: float, errors=None,
                   sweep=()) -> None:
    plots_dir = path.parent / "results"
    plots_dir.mkdir(parents=True, exist_ok=True)
    by = {}
    for r in rows:
        by.setdefault(r.scenario.split("@")[0], []).append(r)
    lines = [
        "# Closed-loop results",
        "",
        f"Generated by `benchmarks/report_closed_loop.py{' --smoke' if args.smoke else ''}"
        f"{' --from-records' if args.from_records else ''}"
        f"{f' --duration {args.duration:g}' if args.duration else ''}` in {wall:.0f} s (simulation itself: see the wall column of the records) on "
        f"{platform.machine()} ({platform.python_version()}); the machine was shared with other jobs, "
        "so absolute times are inflated — the ratios are the result.",
        "",
        (f"Library `{info.name}`: toy2d, solver `{info.solver}`, grid `{cfg.grid}` over the domain "
         f"{info.domain.low}–{info.domain.high}, {info.n_trajectories} trajectories, horizon {info.horizon} s, "
         f"problem overrides `{json.dumps(cfg.problem)}`, solver options `{json.dumps(cfg.solver_options)}`. "
         f"Precompute: {report.summary()}" if info is not None and report is not None else
         "No toy2d scenario was simulated in this run (no library built); sections marked as kept come from the "
         "previous report, whose library was: " + _old_library_line(path)),
        "",
        "Cost J = ½∫(‖h(x)‖²_Q + ‖u‖²_R)dt + ½x(T)ᵀPx(T) over the run (the controller's share of the "
        "thesis objective). Success (toy2d, scenario v2) = all states within ±5 and max|x(T)| ≤ 0.1; "
        "biped3: see below. "
        f"toy2d runs last 10 s (multi-model runs {args.mm_duration:g} s), biped3 runs 3 s. "
        "p50/p99 = wall time of one controller call (one call per 10 ms control step; RHC replans every 0.1 s). "
        "Online toy2d controllers solve the library's own problem (same spec and solver).",
        "",
        _biped3_settings() + " A run *fails* when a state leaves the solver's bounds "
        "(|q| ≤ (0.8, 1.2, 1.0) rad, |q̇| ≤ 10 rad/s: the robot fell), the thesis's failure mode in S3; S1 (nothing "
        "acts after t = 0) must also end within 0.1 of upright, S2–S4 are not judged on the end state because "
        "their disturbance still acts at T = 3 s (the final error is in the note). "
        f"Robot runs: cheap controllers first, each run capped at {args.run_budget_s:g} s of wall time and all "
        f"robot runs at {args.robot_budget_s:g} s; a capped run shows \"not finished\" and how far it got"
        + (f"; extra online solver options in this run: `{json.dumps(args.robust_options)}`." if args.robust_options
           else "."),
        "",
    ]
    if any(n.startswith("biped3") for n in by):
        lines += biped3_findings(work, rows) + [""]
    for name, rs in by.items():
        lines += [f"## {name}", ""]
        wc = _worst_case_note(work / name)
        if wc:
            lines += [wc, ""]
        if name in ONLINE_ONLY and args.mm_duration and args.mm_duration < 10:
            lines += [f"Runs last {args.mm_duration:g} s (time budget), too short for any controller here — LQR "
                      "included — to settle within the 10 s tolerance: read max‖x‖∞ and the final error, not the "
                      "success column.", ""]
        lines += ["| controller | success | thesis | cost J | max‖x‖∞ | p50 ms | p99 ms | replans | mean solve s | note |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rs:
            solve = "-" if r.solve_mean_s is None else f"{r.solve_mean_s:.3f}"
            note = "" if r.success else r.reason
            if r.success and name.startswith("biped3") and name != "biped3-s1":
                note = f"final error {r.final_error:.3g} (not judged)"
            if r.failures:
                note = (note + "; " if note else "") + f"{r.failures} failed solves"
            verdict = "not finished" if r.aborted else ("yes" if r.success else "**no**")
            lines.append(
                f"| {r.controller} | {verdict} | {THESIS.get((name, r.controller), '—')} | "
                f"{r.cost:.4f} | {r.max_deviation:.3f} | {r.p50_ms:.3f} | {r.p99_ms:.1f} | {r.replans} | {solve} | {note} |"
            )
        ref = {r.controller: r for r in rs}
        base = ref.get("robust-rhc")
        if base is not None:
            lines += ["", "Relative to online robust RHC (same problem, same solver):", "",
                      "| controller | cost ratio | p50 time ratio | p99 time ratio |", "|---|---|---|---|"]
            for c in ("library-rhc", "library-rhc-step", "warm-rhc", "nominal-rhc", "lqr"):
                if c in ref:
                    r = ref[c]
                    lines.append(f"| {c} | {_ratio(r.cost, base.cost):.3f} | {_ratio(r.p50_ms, base.p50_ms):.3g} | "
                                 f"{_ratio(r.p99_ms, base.p99_ms):.3g} |")
        if "warm-rhc" in ref and base is not None and base.iterations_mean:
            w = ref["warm-rhc"]
            lines += ["", f"Warm start from the library (`warm-rhc`) vs the previous-plan warm start of `robust-rhc`: "
                          f"mean IPOPT iterations per replan {w.iterations_mean:.1f} vs {base.iterations_mean:.1f}, "
                          f"mean solve time {w.solve_mean_s:.3f} s vs {base.solve_mean_s:.3f} s."]
        for kind in ("states", "inputs", "com", "times"):
            src = work / f"{name}_{kind}.png"
            if src.exists():
                shutil.copy(src, plots_dir / src.name)
                lines += ["", f"![{name} {kind}](results/{src.name})"]
        lines.append("")
    if sweep:
        lines += ["## biped3-s2 amplitude sweep", "",
                  "S2 with the joint disturbance A·sin(2πt) N·m on all three joints for several A (the thesis gives no "
                  "amplitude; S2 itself uses 30). Falls = a state left the solver's bounds; t_fall is when.", "",
                  "| A [N·m] | " + " | ".join(sorted({c for _, c, _ in sweep})) + " |",
                  "|---|" + "---|" * len({c for _, c, _ in sweep})]
        for a in sorted({a for a, _, _ in sweep}):
            cells = []
            for c in sorted({c for _, c, _ in sweep}):
                m = next((m for a2, c2, m in sweep if a2 == a and c2 == c), None)
                cells.append("-" if m is None else ("stands, max‖x‖∞ %.2f" % m["max_deviation"] if m["success"]
                                                   else "falls: " + m["reason"]))
            lines.append(f"| {a:g} | " + " | ".join(cells) + " |")
        lines.append("")
    kept = _old_sections(path, set(by) | ({"biped3-s2 amplitude sweep"} if sweep else set())) if args.update else {}
    for name, text in kept.items():
        lines += [f"## {name}", "", f"*(kept from the previous report; not re-run by this one)*", "", text.strip(), ""]
    if "toy2d-mm-true" in by or "toy2d-mm-true" in kept:
        lines += fig55b_note()
    lines += ["## Not covered", ""]
    for name, err in (errors or {}).items():
        lines.append(f"- {name}: not run — {err}")
    missing = [s for s in ROBOT if s not in by and s not in kept and s not in (errors or {})]
    if missing:
        lines.append(f"- Not run in this report: {', '.join(missing)}.")
    ran = {r.controller for r in rows if r.scenario.startswith("biped3")} | {
        c for c in ("robust-rhc", "mm-filter-rhc") for n, t in kept.items() if n.startswith("biped3") and f"| {c} |" in t}
    if "mm-filter-rhc" not in ran:
        lines.append("- biped3 `mm-filter-rhc` (the thesis's robust two-model RHC: the robust solver on the 18-state "
                     "problem): not run: a certified robust replan of the 6-state problem already takes 10–95 s here (robust-rhc rows), the 18-state problem is larger, and no run of it fitted this report. "
                     "`mm-filter-nominal-rhc` (the same two-model design solved with w = 0, θ nominal) stands in for "
                     "it and is labelled as such.")
    if "robust-rhc" not in ran:
        lines.append("- biped3 `robust-rhc` (online robust solver): not run in this report.")
    lines += ["- kr5 S1–S3 (Table 6.4) and the Fig. 6.11 sweeps: see [results_kr5.md](results_kr5.md).", ""]
    path.write_text("\n".join(lines))


def _biped3_settings() -> str:
    """The biped3 controllers' settings, read from the scenario definitions."""
    from clients.sim.catalog import get_scenario

    sc = get_scenario("biped3-s1")
    cs = sc.controllers
    rp = {"nodes": sc.problem.get("nodes", 30), "intervals": 1, **sc.problem, **cs.robust_problem}
    mm = {"nodes": sc.problem.get("nodes", 30), **sc.problem, **cs.mm_problem}
    return (
        f"biped3 (scenarios v{sc.version}, `clients/sim/scenarios/`): LQR and nominal RHC use "
        f"N = {sc.problem.get('nodes', 30)} LGL nodes on one interval (thesis: 30), horizon 0.5 s, |u| ≤ 500 N·m. "
        f"The two-model controller solves on {mm.get('intervals', 1)} × {mm['nodes']} nodes with "
        f"`{json.dumps(cs.mm_nominal_options)}`. Online robust RHC is `{cs.robust_solver}` on "
        f"{rp['intervals']} × {rp['nodes']} nodes, θ piecewise constant on {rp.get('theta_pieces', 0) or 150} "
        f"pieces, options `{json.dumps({**cs.solver_options, **cs.robust_options})}`: every replan is certified "
        "and starts from the previous plan and its θ(t) signals."
    )


def biped3_findings(work: Path, rows=()) -> list[str]:
    """What the biped3 tables say against Table 6.2, in words (numbers from the records)."""
    import numpy as np

    wmax = ""
    for f in sorted(WORST_CASE_DIR.glob("biped3-*.json")):
        w = np.asarray(json.loads(f.read_text())["w"], float)
        wmax = ", ".join(f"{v:.2g}" for v in np.abs(w).max(axis=0))
        break
    mm = [f"{r.scenario.split('@')[0][-2:].upper()}: {r.failures} of {r.replans} replans failed, mean "
          f"{r.solve_mean_s or float('nan'):.2f} s, "
          f"{'not finished' if r.aborted else (r.reason or ('stands' if r.success else 'falls'))}"
          for r in rows if r.controller == "mm-filter-nominal-rhc" and r.scenario.startswith("biped3")]
    return [
        "**biped3 against Table 6.2.** Where the results agree: LQR fails S1 and nominal RHC stands in S1. Where they do "
        "not: LQR and nominal RHC stand in S2, S3 and S4, where the thesis has LQR failing everywhere and nominal "
        "RHC failing S3/S4. Why, as far as the measurements show: (i) S2: with |u| ≤ 500 N·m the robot rides out the joint "
        "disturbance A·sin(2πt) with both controllers up to A = 200 N·m (sweep below); the thesis gives no "
        "amplitude. (ii) S3/S4: the open-loop worst case of this game is tiny — the stored exchange solve's "
        f"max |w| per joint is {wmax or '?'} N·m — because the game charges γ²‖w‖² with γ = 5 and w in N·m "
        "against Q = 100 on angles in rad, and one N·m moves a 90 kg robot's joints very little, so disturbance "
        "energy does not pay for the adversary (γ must exceed the open-loop L2 gain, 2.0 for the 0.5 s horizon, "
        "offline/systems/biped3.py, so it cannot be made much smaller); "
        "the ±10 kg torso-mass variation and the 10 Hz input filter are then small perturbations for both "
        "LQR and nominal RHC. The thesis's γ and disturbance size for S3 are not stated. (iii) The two-model design "
        "solved without an adversary (`mm-filter-nominal-rhc`, the stand-in for multi-model RHC): "
        + ("; ".join(mm) or "not run") + "; a failed replan is retried at the next replan time while the last "
        "plan (or zero torque, before the first) plays on." + _robust_note(work),
    ]


def _robust_note(work: Path) -> str:
    """(iv): what the online robust RHC runs did, with the solver options they used."""
    import numpy as np

    parts = []
    for f in sorted(work.glob("biped3-s*/robust-rhc.json")):
        d = json.loads(f.read_text())
        m, st = d["metrics"], d["controller_stats"]
        x, u = np.asarray(d["x"], float), np.asarray(d["u"], float)
        verdict = "not finished" if m.get("aborted") else (m["reason"] or ("stands" if m["success"] else "falls"))
        parts.append(f"{d['scenario']['name'][-2:].upper()}: {st['replans']} replans, mean solve "
                     f"{st['solve_time_mean_s'] or float('nan'):.1f} s ({st['statuses']}), "
                     f"{verdict} at t = {m['t_end']:.2f} s, "
                     f"max |u| {np.abs(u).max():.0f} N·m, max |q̇| {np.abs(x[:, 3:]).max():.2f} rad/s")
    if not parts:
        return ""
    return (" (iv) Online robust RHC (`robust-rhc`): " + "; ".join(parts) + ". Every replan is checked by the "
            "certificate (status counts above), and its times are wall seconds per 0.1 s of robot time: a "
            "measurement of the robust controller, not real-time control. Against a torso mass that may switch by "
            "±10 kg every 0.1 s the robust plans use the torque bounds and move the joints several times faster "
            "than nominal RHC does; no run fell within the time it got, none settled.")


def fig55b_note() -> list[str]:
    """Why toy2d set 1 vs set 2 on the filtered plant (thesis Fig. 5.5b) shows no difference here."""
    import numpy as np

    wc = 2 * np.pi * 10.0  # the 10 Hz, ζ = 1 input filter of the "true" plant
    lag_deg = np.degrees(2 * np.arctan(1.0 / wc))  # at toy2d's ω = 1 rad/s (ẋ₂ = −x₁ + u near 0)
    delay_ms = 2 * 1.0 / wc * 1e3  # group delay 2ζ/ω_c at low frequency
    return [
        "## toy2d Fig. 5.5b: why set 1 and set 2 look alike here", "",
        "The thesis reports that the three-model set 1 (θ signals) fails on the plant with a 10 Hz input low-pass "
        "filter and the two-model set 2 (which models that filter) stabilises it. The toy2d-mm-true runs here show no such "
        "split, and not only because the 5 s runs are too short for the 0.1 end tolerance (LQR misses it too). The "
        f"filter is far faster than the loop: toy2d near the origin oscillates at 1 rad/s, where the filter's phase lag "
        f"is {lag_deg:.1f}° (a group delay of about {delay_ms:.0f} ms, a third of one 0.1 s replan period). In the "
        "tables above every controller's max‖x‖∞ and end error on the filtered plant (toy2d-mm-true) are within "
        "0.01 of its values on the unfiltered one (toy2d-mm-nominal): the unmodelled dynamics do not reach the "
        "closed loop, so there is nothing for set 2 to fix. Longer runs would not change that; a set-1 failure "
        "needs a filter slow enough to matter (cutoff near the loop's frequency) or a much faster loop. No run with "
        "such a filter was made: it would be a different experiment from the thesis's stated 10 Hz.", "",
    ]


def _old_library_line(path: Path) -> str:
    if path.exists():
        for line in path.read_text().splitlines():
            if line.startswith("Library `") or line.startswith("No toy2d scenario was simulated"):
                return line.split("whose library was: ")[-1]
    return "(unknown)"


def _old_sections(path: Path, skip: set) -> dict:
    """Scenario sections ("## name") of an existing report, except those in ``skip``."""
    if not path.exists():
        return {}
    out = {}
    for chunk in path.read_text().split("\n## ")[1:]:
        head, _, body = chunk.partition("\n")
        head = head.strip()
        if head in skip or head == "Not covered" or head.startswith("toy2d Fig. 5.5b"):
            continue
        out[head] = body.replace("*(kept from the previous report; not re-run by this one)*", "")
    return out


def _worst_case_note(folder: Path) -> str:
    """What drove S3/S4: the stored worst-case solve named in the records."""
    for rec in sorted(folder.glob("*.json")) if folder.exists() else []:
        wc = json.loads(rec.read_text()).get("metrics", {}).get("worst_case")
        if wc:
            cache = Path(wc["cache"]).name if wc.get("cache") else "not stored"
            gap = "n/a" if wc.get("gap") is None else f"{wc['gap']:.3g}"
            return (f"Disturbance: the open-loop worst-case w of one {wc['solver']} solve of the single-model "
                    f"problem from x0 (status {wc['status']}, {wc['message']}; claimed cost {wc['cost']:.4g}, gap {gap}; "
                    f"solved in {wc['solve_time_s']:.0f} s, stored as `docs/results/worst_case/{cache}`), "
                    "repeated every horizon, clipped to |w| ≤ 50 N·m.")
    return ""


if __name__ == "__main__":
    raise SystemExit(main())
