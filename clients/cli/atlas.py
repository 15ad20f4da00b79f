"""``rtlib atlas-strategies``: the atlas15 push-recovery strategy sweep, pictures and table."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def _impulses(text: str, hint: str = "--impulses", unit: str = "N·s") -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated numbers like 10,25,40, got {text!r}",
                                 param_hint=hint) from None
    if not vals or any(v < 0 for v in vals):
        raise typer.BadParameter(f"values must be ≥ 0 {unit}, got {text!r}", param_hint=hint)
    return vals


def _joint_weights(text: str) -> tuple[tuple[str, float], ...]:
    from offline.systems.atlas15 import JOINTS

    if not text:
        return ()
    out = []
    for item in text.split(","):
        name, sep, val = item.partition("=")
        try:
            out.append((name.strip(), float(val)))
        except ValueError:
            raise typer.BadParameter(f"expected joint=weight pairs like back_bky=1,r_leg_hpy=1, got {text!r}",
                                     param_hint="--joint-weights") from None
        if not sep:
            raise typer.BadParameter(f"expected joint=weight pairs like back_bky=1, got {item!r}",
                                     param_hint="--joint-weights")
        if name.strip() not in JOINTS:
            raise typer.BadParameter(f"unknown joint {name.strip()!r}; atlas15's joints: {', '.join(JOINTS)}",
                                     param_hint="--joint-weights")
    return tuple(out)


def atlas_strategies(
    out: Annotated[Path, typer.Option(help="Output directory (pictures, solutions, summary.json); reruns resume.")],
    impulses: Annotated[str, typer.Option(help="Push sizes, N·s, forward on the torso at t = 0.")] = "10,25,40,55,70",
    horizon: Annotated[float, typer.Option(min=0.05, max=2.0, help="Horizon, s.")] = 0.5,
    nodes: Annotated[int, typer.Option(min=3, max=20, help="LGL nodes per mesh interval.")] = 6,
    intervals: Annotated[int, typer.Option(min=1, max=50, help="Mesh intervals.")] = 5,
    max_iter: Annotated[int, typer.Option(min=10, help="IPOPT iteration cap per solve.")] = 400,
    cold_check: Annotated[bool, typer.Option(help="Also solve each push cold (measures the warm start).")] = False,
    torque_weight: Annotated[float, typer.Option(min=0.0, help="R on every joint torque; 0: atlas15's default.")] = 0.0,
    joint_weights: Annotated[str, typer.Option(help="Q on single joint angles, e.g. back_bky=1,r_leg_hpy=1 "
                                               "(atlas15's default: 100 on every angle).")] = "",
    step_guess: Annotated[float, typer.Option(min=0.0, max=0.5, help="Step length, m: start pushes from a stepping "
                                              "guess (swing foot lifted and placed this far ahead); 0: none.")] = 0.0,
    hold_swing: Annotated[bool, typer.Option(help="With --step-guess: hold the swing foot's forces at 0 inside the "
                                             "guess's swing window (a fixed contact sequence).")] = False,
    robust_bounds: Annotated[str, typer.Option(help="Push bounds w̄, N (e.g. 25,50,100): the robust sweep instead, "
                                               "one exchange solve per bound from the quiet stand, the push forward "
                                               "over the whole horizon, the plan under the stand's LQR; labels from "
                                               "the worst-case motion. --impulses, --torque-weight, --joint-weights, "
                                               "--step-guess and --hold-swing do not apply.")] = "",
    gamma: Annotated[float, typer.Option(min=1e-6, help="With --robust-bounds: the game's γ (below the push gain "
                                         "under the LQR, so that the bound binds).")] = 0.005,
    rounds: Annotated[int, typer.Option(min=1, max=20, help="With --robust-bounds: exchange round cap.")] = 4,
) -> None:
    """Sweep the push size and write per push a keyframe PNG and a GIF, a CoM/torso plot
    and a table beside the thesis's numbers. By default on the nominal contact solver, the
    push an initial impulse; with --robust-bounds the robust sweep of the push bound."""
    from tqdm import tqdm

    from clients.sim.atlas_strategies import SweepSettings, sweep, table

    if robust_bounds:
        from clients.sim.atlas_robust_sweep import RobustSweepSettings, robust_sweep
        from clients.sim.atlas_robust_sweep import table as robust_table

        wbars = _impulses(robust_bounds, "--robust-bounds", "N")
        if min(wbars) <= 0:
            raise typer.BadParameter(f"push bounds must be > 0 N, got {robust_bounds!r}", param_hint="--robust-bounds")
        rs = RobustSweepSettings(bounds=wbars, gamma=gamma, horizon=horizon,
                                 nodes=nodes, intervals=intervals, max_rounds=rounds, max_iter=max_iter)
        import logging

        # the exchange's per-round line (τ, best response, gap) is the progress within a bound
        logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
        logging.getLogger("offline.solvers.exchange").setLevel(logging.INFO)
        typer.echo("one exchange solve per bound (tens of minutes each; reruns resume) …")
        rows = robust_sweep(out, rs, progress=lambda xs: tqdm(xs, desc="bounds", unit="bound"))
        text = robust_table(rows)
        (out / "table.md").write_text(text + "\n")
        typer.echo(text)
        return

    settings = SweepSettings(impulses=_impulses(impulses), horizon=horizon, nodes=nodes, intervals=intervals,
                             max_iter=max_iter, cold_check=cold_check, torque_weight=torque_weight,
                             joint_weights=_joint_weights(joint_weights), step_guess=step_guess,
                             hold_swing=hold_swing)
    typer.echo("building the atlas15 contact NLP (one to a few minutes) …")
    rows = sweep(out, settings, progress=lambda xs: tqdm(xs, desc="pushes", unit="push"))
    text = table(rows)
    (out / "table.md").write_text(text + "\n")
    typer.echo(text)
