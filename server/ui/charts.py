"""Geometry of the pages' SVG charts: scatter map, line charts, histograms.

Functions here return plain dicts of pixel coordinates, tick labels and colours; the
Jinja templates turn them into SVG (and escape every label on the way). The charts are
drawn on the server so the pages need no chart library and the numbers shown are the
numbers stored.
"""

from __future__ import annotations

import math

import numpy as np

WIDTH, HEIGHT = 520, 300
MARGIN = {"left": 62, "right": 14, "top": 14, "bottom": 40}

STATUS_COLOURS = {"certified": "#1a9850", "optimal": "#4575b4", "not_certified": "#fdae61", "failed": "#d73027"}
OTHER_COLOUR = "#7f7f7f"  # unknown status, or no gap to colour by
SERIES_COLOURS = ("#4575b4", "#d73027", "#1a9850", "#984ea3", "#ff7f00", "#a65628", "#f781bf", "#999999")
# viridis at five stops: perceptually even, readable in grey
_RAMP = ((0.267, 0.005, 0.329), (0.230, 0.322, 0.546), (0.128, 0.567, 0.551), (0.369, 0.789, 0.383), (0.993, 0.906, 0.144))


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """About ``n`` round tick values covering [lo, hi] (steps of 1, 2 or 5 × 10^k)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    if hi <= lo:
        return [lo]
    raw = (hi - lo) / max(n, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(s * mag for s in (1, 2, 5, 10) if s * mag >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    ticks = []
    v = first
    while v <= hi + 1e-9 * step:
        ticks.append(0.0 if abs(v) < 1e-12 * step else round(v, 12))
        v += step
    return ticks


def fmt(v: float) -> str:
    """Short label of a number (``g`` format, 4 significant digits)."""
    if v is None or not math.isfinite(v):
        return "—"
    return f"{v:.4g}"


def _span(lo: float, hi: float) -> tuple[float, float]:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return 0.0, 1.0
    if hi - lo <= 1e-12 * max(1.0, abs(lo), abs(hi)):
        pad = max(abs(lo), 1.0) * 0.5
        return lo - pad, hi + pad
    return lo, hi


def _padded(lo: float, hi: float, pad: float) -> tuple[float, float]:
    """[lo, hi] widened by ``pad`` of its width on each side (marks on the edge stay visible)."""
    return lo - pad * (hi - lo), hi + pad * (hi - lo)


class _Frame:
    """Linear map from data (x, y) to the pixel box of one chart."""

    def __init__(self, x_range, y_range, width=WIDTH, height=HEIGHT, *, pad_x: float = 0.0, pad_y: float = 0.0) -> None:
        self.width, self.height = width, height
        self.x0, self.x1 = MARGIN["left"], width - MARGIN["right"]
        self.y0, self.y1 = height - MARGIN["bottom"], MARGIN["top"]
        self.xlo, self.xhi = _padded(*_span(*x_range), pad_x)
        self.ylo, self.yhi = _padded(*_span(*y_range), pad_y)

    def px(self, x: float) -> float:
        return round(self.x0 + (x - self.xlo) / (self.xhi - self.xlo) * (self.x1 - self.x0), 2)

    def py(self, y: float) -> float:
        return round(self.y0 + (y - self.ylo) / (self.yhi - self.ylo) * (self.y1 - self.y0), 2)

    def axes(self, x_label: str, y_label: str) -> dict:
        return {
            "width": self.width,
            "height": self.height,
            "box": {"x": self.x0, "y": self.y1, "w": self.x1 - self.x0, "h": self.y0 - self.y1},
            "x_ticks": [{"p": self.px(v), "label": fmt(v)} for v in nice_ticks(self.xlo, self.xhi)],
            "y_ticks": [{"p": self.py(v), "label": fmt(v)} for v in nice_ticks(self.ylo, self.yhi)],
            "x_label": x_label,
            "y_label": y_label,
            # data ↔ pixel map, for the page script that turns a click into a state
            "map": {"px0": self.x0, "px1": self.x1, "py0": self.y0, "py1": self.y1, "xlo": self.xlo, "xhi": self.xhi, "ylo": self.ylo, "yhi": self.yhi},
        }


def ramp(f: float) -> str:
    """Colour of ``f`` in [0, 1] on the viridis ramp, as ``#rrggbb``."""
    f = min(max(f, 0.0), 1.0) * (len(_RAMP) - 1)
    i = min(int(f), len(_RAMP) - 2)
    a, b = _RAMP[i], _RAMP[i + 1]
    r = f - i
    return "#" + "".join(f"{round(255 * (ca + r * (cb - ca))):02x}" for ca, cb in zip(a, b))


def scatter(xs, ys, *, x_range, y_range, x_label: str, y_label: str, marks: list[dict], radius: float = 5.0) -> dict:
    """A 2-D map: ``marks[i]`` (``colour``, ``title``, ``href``, ``id``, ...) drawn at (xs[i], ys[i])."""
    frame = _Frame(x_range, y_range, pad_x=0.04, pad_y=0.04)
    chart = frame.axes(x_label, y_label)
    chart["points"] = [{**m, "cx": frame.px(float(x)), "cy": frame.py(float(y)), "r": radius} for x, y, m in zip(xs, ys, marks)]
    chart["frame"] = frame
    return chart


def line_chart(t, series: list[tuple[str, np.ndarray]], *, y_label: str, x_label: str = "t [s]", height: int = 220) -> dict | None:
    """Several curves against ``t``: ``series`` = [(label, values (N,)), ...]; None if empty."""
    t = np.asarray(t, dtype=float)
    if not series or t.size == 0:
        return None
    values = np.concatenate([np.asarray(v, dtype=float).ravel() for _, v in series])
    finite = values[np.isfinite(values)]
    y_range = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    frame = _Frame((float(t[0]), float(t[-1])), y_range, height=height, pad_y=0.05)
    chart = frame.axes(x_label, y_label)
    chart["lines"] = [
        {
            "label": label,
            "colour": SERIES_COLOURS[i % len(SERIES_COLOURS)],
            "points": " ".join(f"{frame.px(a)},{frame.py(b)}" for a, b in zip(t, np.asarray(v, dtype=float)) if math.isfinite(b)),
            "nodes": [{"x": frame.px(a), "y": frame.py(b)} for a, b in zip(t, np.asarray(v, dtype=float)) if math.isfinite(b)],
        }
        for i, (label, v) in enumerate(series)
    ]
    return chart


def histogram(values, *, x_label: str, bins: int = 12, height: int = 200) -> dict | None:
    """Counts of the finite ``values`` in ``bins`` equal bins; None when none is finite."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    lo, hi = _span(float(v.min()), float(v.max()))
    counts, edges = np.histogram(v, bins=bins, range=(lo, hi))
    frame = _Frame((lo, hi), (0.0, float(counts.max())), height=height, pad_y=0.0)
    chart = frame.axes(x_label, "count")
    chart["y_ticks"] = [tk for tk, val in zip(chart["y_ticks"], nice_ticks(frame.ylo, frame.yhi)) if float(val).is_integer()]
    chart["bars"] = [
        {
            "x": frame.px(a),
            "y": frame.py(c),
            "w": max(frame.px(b) - frame.px(a) - 1, 1),
            "h": round(frame.py(0) - frame.py(c), 2),
            "title": f"{fmt(a)} … {fmt(b)}: {int(c)}",
        }
        for a, b, c in zip(edges[:-1], edges[1:], counts)
        if c > 0
    ]
    chart["n"] = int(v.size)
    return chart


__all__ = ["STATUS_COLOURS", "OTHER_COLOUR", "nice_ticks", "fmt", "ramp", "scatter", "line_chart", "histogram"]
