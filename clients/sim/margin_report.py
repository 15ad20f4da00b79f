"""Summaries of a margins sweep (:mod:`clients.sim.margins`): survival per level, each
controller's margin (the largest level survived in a given fraction of runs, at it and at
every milder level), the Table 6.2 comparison (thesis §6.2) and the survival plot."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from clients.sim.margins import AXES, TABLE_AXES, THESIS_TABLE_6_2

def survival(rows: Iterable[dict]) -> dict[tuple[str, str, float], dict]:
    """(axis, controller, level) -> survived, finished and unfinished run counts and the fraction."""
    out: dict[tuple[str, str, float], dict] = {}
    for r in rows:
        if r.get("error"):
            continue  # a crashed run is retried by the next sweep, not counted
        d = out.setdefault((r["axis"], r["controller"], float(r["level"])),
                           {"survived": 0, "finished": 0, "unfinished": 0})
        if r["survived"] is None:
            d["unfinished"] += 1
        else:
            d["finished"] += 1
            d["survived"] += int(r["survived"])
    for d in out.values():
        d["fraction"] = d["survived"] / d["finished"] if d["finished"] else float("nan")
    return out


def _ordered_levels(axis: str, levels: Iterable[float]) -> list[float]:
    """Mildest first: ascending, except the cutoff (a lower cutoff is more severe)."""
    return sorted(set(levels), reverse=axis == "cutoff")


def margins(rows: list[dict], survive_fraction: float = 0.9) -> dict[tuple[str, str], dict]:
    """(axis, controller) -> the margin: the most severe level such that it and every milder
    level run were survived in ≥ ``survive_fraction`` of their finished runs (None if the
    mildest fails), and whether the controller fell within the levels run."""
    surv = survival(rows)
    result = {}
    for axis, c in dict.fromkeys((a, c) for a, c, _ in surv):
        levels = _ordered_levels(axis, (lv for a, cc, lv in surv if a == axis and cc == c))
        margin, fell = None, False
        for lv in levels:
            d = surv[(axis, c, lv)]
            if d["finished"] and d["fraction"] >= survive_fraction:
                margin = lv
            else:
                fell = d["finished"] > 0
                break
        result[(axis, c)] = {"margin": margin, "fell": fell, "levels_run": len(levels)}
    return result


def format_survival_table(rows: list[dict]) -> str:
    """Markdown: one table per axis, survival fraction (survived/finished) per controller and level."""
    surv = survival(rows)
    lines = []
    for axis in [a for a in AXES if any(k[0] == a for k in surv)]:
        ctrls = list(dict.fromkeys(c for a, c, _ in surv if a == axis))
        levels = _ordered_levels(axis, (lv for a, _, lv in surv if a == axis))
        lines += [f"**{axis}** — {AXES[axis].label} (base {AXES[axis].base})", "",
                  "| controller | " + " | ".join(f"{lv:g}" for lv in levels) + " |",
                  "|---|" + "---|" * len(levels)]
        for c in ctrls:
            cells = []
            for lv in levels:
                d = surv.get((axis, c, lv))
                if d is None:
                    cells.append("·")
                    continue
                cell = f"{d['fraction']:.2f} ({d['survived']}/{d['finished']})" if d["finished"] else "n/a"
                cells.append(cell + (f", {d['unfinished']} unfinished" if d["unfinished"] else ""))
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def format_margins(rows: list[dict], survive_fraction: float = 0.9) -> str:
    """Markdown: each controller's margin per axis (≥ survive_fraction survival at every level up to it)."""
    mg = margins(rows, survive_fraction)
    axes = [a for a in AXES if any(k[0] == a for k in mg)]
    ctrls = list(dict.fromkeys(c for _, c in mg))
    lines = ["| controller | " + " | ".join(f"{a} [{AXES[a].label.rsplit('[', 1)[-1]}" for a in axes) + " |",
             "|---|" + "---|" * len(axes)]
    for c in ctrls:
        cells = []
        for a in axes:
            m = mg.get((a, c))
            if m is None:
                cells.append("·")
            elif m["margin"] is None:
                cells.append("< mildest")
            else:
                cells.append(f"{m['margin']:g}" + ("" if m["fell"] else " (did not fall)"))
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_level(rows: list[dict], axis: str, survive_fraction: float = 0.9) -> float | None:
    """The mildest level of ``axis`` where the controllers' verdicts (stable/fails) differ;
    else the mildest where any fails; else the most severe level run."""
    surv = survival(rows)
    levels = _ordered_levels(axis, (lv for a, _, lv in surv if a == axis))
    verdicts = {lv: [d["fraction"] >= survive_fraction for (a, _, l2), d in surv.items()
                     if a == axis and l2 == lv and d["finished"]] for lv in levels}
    for lv in levels:
        if len(set(verdicts[lv])) > 1:
            return lv
    for lv in levels:
        if verdicts[lv] and not all(verdicts[lv]):
            return lv
    return levels[-1] if levels else None


def format_table_6_2(rows: list[dict], chosen: dict[str, float] | None = None, survive_fraction: float = 0.9) -> str:
    """Markdown: Table 6.2's stable/fails per controller and scenario next to ours at one level per axis."""
    surv = survival(rows)
    chosen = dict(chosen or {})
    cols = []
    for s_name, axis in TABLE_AXES.items():
        lv = chosen.get(axis, table_level(rows, axis, survive_fraction))
        if lv is not None:
            cols.append((s_name, axis, lv))
    ctrls = list(dict.fromkeys([c for _, c, _ in surv] + [c for c in THESIS_TABLE_6_2]))
    head = "| controller | " + " | ".join(f"{s} thesis | {s} ours: {a} = {lv:g}" for s, a, lv in cols) + " |"
    lines = [head, "|---|" + "---|---|" * len(cols)]
    for c in ctrls:
        cells = []
        for s_name, axis, lv in cols:
            th = THESIS_TABLE_6_2.get(c, {}).get(s_name)
            cells.append("—" if th is None else ("stable" if th else "FAILS"))
            d = surv.get((axis, c, float(lv)))
            if d is None or not d["finished"]:
                cells.append("not run")
            else:
                ok = d["fraction"] >= survive_fraction
                cells.append(f"{'stable' if ok else 'FAILS'} ({d['survived']}/{d['finished']})")
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_survival(rows: list[dict], path: Path, survive_fraction: float = 0.9) -> Path:
    """Survival fraction against level, one panel per axis, one line per controller (the
    same colour in every panel)."""
    from clients.sim.plots import pyplot

    plt = pyplot()
    surv = survival(rows)
    axes = [a for a in AXES if any(k[0] == a for k in surv)]
    ncol = min(3, len(axes))
    nrow = int(np.ceil(len(axes) / ncol))
    # one colour per controller across the panels, in order of first appearance
    colour = {c: f"C{i % 10}" for i, c in enumerate(dict.fromkeys(c for _, c, _ in surv))}
    fig, grid = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 2.8 * nrow), squeeze=False)
    for ax, name in zip(grid.ravel(), axes):
        for c in dict.fromkeys(cc for a, cc, _ in surv if a == name):
            pts = sorted((lv, d["fraction"]) for (a, cc, lv), d in surv.items() if a == name and cc == c and d["finished"])
            if pts:
                ax.plot(*zip(*pts), marker="o", ms=3, label=c, color=colour[c])
        ax.axhline(survive_fraction, color="0.6", lw=0.8, ls="--")
        if name == "cutoff":
            ax.invert_xaxis()
        ax.set_xlabel(AXES[name].label, fontsize=8)
        ax.set_ylabel("survival", fontsize=8)
        ax.set_ylim(-0.05, 1.05)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if ax.get_lines()[:-1]:  # the 90 % line is not a controller
            ax.legend(fontsize=6)
    for ax in grid.ravel()[len(axes):]:
        ax.set_visible(False)
    fig.suptitle("biped3: fraction of randomised runs that did not fall", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=72)
    plt.close(fig)
    return path


