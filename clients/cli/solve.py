"""``rtlib solve``: one robust solve from the command line, JSON out."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def _parse_x0(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated numbers like 1.0,1.0, got {text!r}", param_hint="--x0") from None


def _parse_options(items: list[str], flag: str) -> dict:
    """KEY=VALUE items of ``flag`` (--problem or --option) as numbers, booleans, JSON or text."""
    out = {}
    for item in items:
        if "=" not in item:
            raise typer.BadParameter(f"expected KEY=VALUE, got {item!r}", param_hint=flag)
        k, v = item.split("=", 1)
        if v.startswith(("[", "{")):  # a list or mapping, e.g. -p 'R=[1e-5, 1e-5]'
            try:
                out[k] = json.loads(v)
            except json.JSONDecodeError as exc:
                raise typer.BadParameter(f"{k}: not valid JSON ({exc.msg}): {v!r}", param_hint=flag) from None
            continue
        try:
            out[k] = int(v) if v.lstrip("-").isdigit() else float(v)
        except ValueError:
            out[k] = {"true": True, "false": False}.get(v.lower(), v)
    return out


def solve(
    system: Annotated[str, typer.Option(help="Registered system, e.g. toy2d, biped3, kr5.")] = "toy2d",
    solver: Annotated[str, typer.Option(help="nominal, mcp or exchange.")] = "exchange",
    x0: Annotated[str, typer.Option(help="Initial state of the nominal model, comma separated.")] = "1.0,1.0",
    variant: Annotated[str, typer.Option(help="Model set of the system (single, mm_theta, mm_filter, ...).")] = "single",
    nodes: Annotated[int | None, typer.Option(help="LGL nodes (default: the system's).")] = None,
    samples: Annotated[int, typer.Option(min=2, help="Uniform samples written under 'samples'.")] = 301,
    sensitivity: Annotated[bool, typer.Option(help="Also compute du/dx0 at the nodes.")] = False,
    option: Annotated[list[str], typer.Option("--option", "-o", help="Solver option KEY=VALUE (repeatable).")] = [],  # noqa: B006
    problem_opt: Annotated[list[str], typer.Option(
        "--problem", "-p", help="Problem setting KEY=VALUE (repeatable), e.g. -p intervals=10 -p theta_pieces=5.")] = [],  # noqa: B006
    out: Annotated[Path | None, typer.Option(help="Write the solution JSON here.")] = None,
) -> None:
    """Solve one robust trajectory and print a one-line summary."""
    from offline.problem import SpecError
    from offline.solvers import make_solver
    from offline.systems import get_system

    try:
        overrides = _parse_options(problem_opt, "--problem")
        if nodes is not None:
            overrides["nodes"] = nodes
        problem = get_system(system).problem(variant, **overrides)
        built = make_solver(solver, **_parse_options(option, "--option")).build(problem)
        sol = built.solve(_parse_x0(x0), sensitivity=sensitivity)
    except SpecError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(sol.summary())
    if out is not None:
        out.write_text(sol.to_json(samples))
        typer.echo(f"wrote {out}")
    if not sol.success:
        raise typer.Exit(1)
