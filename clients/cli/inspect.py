"""``rtlib inspect DB`` and ``rtlib export DB``: look into a library file without the solvers.

The numbers come from :mod:`library_db.summary`; this module prints and writes them.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Annotated, Optional

import typer


def _fmt_stats(st: dict) -> str:
    if not st or st.get("n", 0) == 0:
        return "n/a"
    return f"min {st['min']:.4g}  median {st['median']:.4g}  mean {st['mean']:.4g}  max {st['max']:.4g}  (n={st['n']})"


def inspect(
    db: Annotated[str, typer.Argument(help="SQLite file or SQLAlchemy URL.")],
    name: Annotated[Optional[str], typer.Option(help="Only this library.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of text.")] = False,
) -> None:
    """Print the libraries in DB: counts by status, cost/gap statistics, domain coverage."""
    from library_db.engine import make_engine, to_url
    from library_db.migrate import init_db
    from library_db.read import NotFound, list_libraries
    from library_db.summary import describe

    if "://" not in db and not Path(db).exists():
        typer.echo(f"error: db: no such file {db!r}", err=True)
        raise typer.Exit(code=2)
    engine = init_db(make_engine(db))
    try:
        names = [name] if name else [lib.name for lib in list_libraries(engine)]
        try:
            infos = [describe(engine, n) for n in names]
        except NotFound as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(code=2) from None
    finally:
        engine.dispose()
    if as_json:
        typer.echo(json.dumps(_jsonable(infos), indent=2))
        return
    typer.echo(f"{to_url(db)}: {len(infos)} librar{'y' if len(infos) == 1 else 'ies'}")
    for i in infos:
        cov = i["coverage"]
        typer.echo(
            f"\n{i['name']}  system={i['system']}/{i['variant']}  solver={i['solver']}  models={i['models']}  "
            f"horizon={i['horizon']} s  nodes={i['nodes']}  config={i['config_hash'][:12]}\n"
            f"  states {', '.join(i['state_names'])}; controls {', '.join(i['control_names'])}; "
            f"domain low={i['domain']['low']} high={i['domain']['high']}\n"
            f"  trajectories: {', '.join(f'{k} {v}' for k, v in i['trajectories'].items()) or 'none'}\n"
            f"  jobs:         {', '.join(f'{k} {v}' for k, v in i['jobs'].items()) or 'none'}\n"
            f"  cost:            {_fmt_stats(i['cost'])}\n"
            f"  worst-case cost: {_fmt_stats(i['worst_case_cost'])}\n"
            f"  gap:             {_fmt_stats(i['gap'])}\n"
            f"  coverage: {cov['points']} points, {100 * cov['filled_cells']:.0f}% of {cov['cells_per_axis']}^{len(i['state_names'])} cells, "
            f"covering radius {cov['covering_radius']:.3g} (domain scaled to [-1, 1])"
        )
        for msg, n in i["failure_messages"].items():
            typer.echo(f"  failed ×{n}: {msg}")


def _listify(a):
    import numpy as np

    if a is None:
        return None
    if isinstance(a, list):
        return [_listify(v) for v in a]
    return np.where(np.isfinite(a), a, np.nan).tolist()


def _num(v: float):
    return v if math.isfinite(v) else None


def _jsonable(obj):
    """Standard JSON: NaN → null, ±inf → "inf"/"-inf" (the configs hold infinite bounds)."""
    if isinstance(obj, float):
        if math.isnan(obj):
            return None
        return obj if math.isfinite(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


def export(
    db: Annotated[str, typer.Argument(help="SQLite file or SQLAlchemy URL.")],
    name: Annotated[str, typer.Option(help="Library to export.")],
    out: Annotated[Path, typer.Option(help="Output file.")],
    format: Annotated[Optional[str], typer.Option(help="npz (stacked arrays), json (everything) or csv (one row per trajectory); default from --out's suffix.")] = None,
    include_failed: Annotated[bool, typer.Option("--include-failed", help="json/csv: also failed points.")] = False,
) -> None:
    """Export a library to npz, json or csv."""
    import numpy as np

    from library_db.engine import make_engine
    from library_db.migrate import init_db
    from library_db.read import NotFound, load_library
    from library_db.summary import iter_trajectories

    fmt = (format or out.suffix.lstrip(".")).lower()
    if fmt not in ("npz", "json", "csv"):
        typer.echo(f"error: format: {fmt!r} is not one of npz, json, csv", err=True)
        raise typer.Exit(code=2)
    if "://" not in db and not Path(db).exists():
        typer.echo(f"error: db: no such file {db!r}", err=True)
        raise typer.Exit(code=2)
    engine = init_db(make_engine(db))
    try:
        try:
            data = load_library(engine, name)
        except NotFound as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(code=2) from None
        meta = {
            "name": data.name, "system": data.system, "variant": data.variant, "solver": data.solver, "config": data.config,
            "config_hash": data.config_hash, "horizon": data.horizon, "state_names": list(data.state_names),
            "control_names": list(data.control_names), "domain": {"low": data.domain_low.tolist(), "high": data.domain_high.tolist()},
        }
        out.parent.mkdir(parents=True, exist_ok=True)
        if fmt == "npz":
            arrays = {k: getattr(data, k) for k in ("ids", "grid_index", "x0", "t", "u", "x", "w", "theta", "cost", "worst_case_cost", "gap", "defect")}
            if data.sensitivity is not None:
                arrays["sensitivity"] = data.sensitivity
            np.savez_compressed(out, metadata=np.array(json.dumps(meta)), status=data.status.astype(str), **arrays)
            count = data.n_trajectories
        elif fmt == "json":
            trajs = [
                {
                    "id": r.id, "grid_index": r.grid_index, "status": r.status, "x0": r.x0.tolist(), "cost": _num(r.cost),
                    "worst_case_cost": _num(r.worst_case_cost), "gap": _num(r.gap), "defect": _num(r.defect),
                    "iterations": r.iterations, "solve_time_s": r.solve_time_s, "message": r.message, "t": _listify(r.t),
                    "x": _listify(r.x), "u": _listify(r.u), "w": _listify(r.w), "theta": _listify(r.theta),
                    "sensitivity": _listify(r.sensitivity),
                }
                for r in iter_trajectories(engine, name, include_failed)
            ]
            out.write_text(json.dumps(_jsonable({**meta, "trajectories": trajs})))
            count = len(trajs)
        else:
            with out.open("w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(["id", "grid_index", "status", *data.state_names, "cost", "worst_case_cost", "gap", "defect", "iterations", "solve_time_s", "message"])
                count = 0
                for r in iter_trajectories(engine, name, include_failed):
                    w.writerow([r.id, r.grid_index, r.status, *r.x0.tolist(), r.cost, r.worst_case_cost, r.gap, r.defect, r.iterations, r.solve_time_s, r.message])
                    count += 1
    finally:
        engine.dispose()
    typer.echo(f"wrote {count} trajectories of {name!r} to {out} ({fmt})")

