"""Settings and metadata objects of the library index (plain frozen dataclasses)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from server.neighbors import ALGORITHMS, METRICS

Method = Literal["nearest", "idw", "tangent"]
METHODS: tuple[str, ...] = ("nearest", "idw", "tangent")


@dataclass(frozen=True)
class IndexOptions:
    """How a library is indexed and queried (filled from :class:`server.settings.Settings`).

    Attributes
    ----------
    algorithm:
        Neighbour backend: ``kd_tree`` (scikit-learn), ``ckdtree`` (scipy) or ``brute``.
    metric:
        Distance in domain-scaled coordinates: ``euclidean``, ``manhattan``, ``chebyshev``.
    leaf_size:
        Tree leaf size.
    default_method:
        Method used when a request names none. ``tangent`` falls back to ``idw`` for a
        library stored without sensitivities.
    idw_k, tangent_k:
        Neighbours blended by ``idw`` / ``tangent`` when a request gives no ``k`` (capped
        at the library size); ``nearest`` uses 1. The defaults come from
        ``benchmarks/bench_interpolation.py`` on toy2d.
    idw_power:
        Exponent p of the inverse-distance weights.
    coverage_factor:
        Multiplier of the coverage radius behind ``in_domain`` (see module docstring).
    plan_samples:
        ``None``: plans are returned at the library's LGL node times (exact). An
        integer ≥ 2: at that many uniform times on [0, T] (interpolated once per
        library through a precomputed matrix).
    """

    algorithm: Literal["kd_tree", "ckdtree", "brute"] = "kd_tree"
    metric: Literal["euclidean", "manhattan", "chebyshev"] = "euclidean"
    leaf_size: int = 40
    default_method: Method = "tangent"
    idw_k: int = 4
    tangent_k: int = 2
    idw_power: float = 2.0
    coverage_factor: float = 1.0
    plan_samples: int | None = None

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm: unknown value {self.algorithm!r}; possible values: {', '.join(ALGORITHMS)}")
        if self.metric not in METRICS:
            raise ValueError(f"metric: unknown value {self.metric!r}; possible values: {', '.join(METRICS)}")
        if self.default_method not in METHODS:
            raise ValueError(f"default_method: unknown value {self.default_method!r}; possible values: {', '.join(METHODS)}")
        for name in ("idw_k", "tangent_k"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: must be an integer ≥ 1, got {v!r}")
        if not (math.isfinite(self.idw_power) and self.idw_power > 0):
            raise ValueError(f"idw_power: must be finite and > 0, got {self.idw_power!r}")
        if not (math.isfinite(self.coverage_factor) and self.coverage_factor > 0):
            raise ValueError(f"coverage_factor: must be finite and > 0, got {self.coverage_factor!r}")
        if self.plan_samples is not None and (isinstance(self.plan_samples, bool) or not isinstance(self.plan_samples, int) or self.plan_samples < 2):
            raise ValueError(f"plan_samples: must be None or an integer ≥ 2, got {self.plan_samples!r}")


@dataclass(frozen=True)
class LibraryInfo:
    """Metadata of an indexed library (what the HTTP routes describe).

    ``nodes`` per interval (None: not recorded) and ``intervals`` give the LGL mesh of
    the stored node times.
    """

    name: str
    system: str = ""
    variant: str = ""
    solver: str = ""
    state_names: tuple[str, ...] = ()
    control_names: tuple[str, ...] = ()
    horizon: float = 0.0
    nodes: int | None = None
    intervals: int = 1
    domain_low: tuple[float, ...] = ()
    domain_high: tuple[float, ...] = ()
    state_scale: tuple[float, ...] = ()  # distance scale per state; empty: the domain's half-widths
    config: dict = field(default_factory=dict)
    config_hash: str = ""
    revision: int = 0
    n_failed: int = 0

    @property
    def feedback(self) -> dict | None:
        """The feedback of a feedback min–max library (its config's ``problem.feedback``:
        gain, ``r_scale`` and the gain matrix ``K``), else None."""
        fb = (self.config.get("problem") or {}).get("feedback") if isinstance(self.config, dict) else None
        return fb or None

    @classmethod
    def from_library(cls, data) -> "LibraryInfo":
        """Metadata of a :class:`library_db.read.LibraryData` (duck-typed)."""
        counts = dict(getattr(data, "status_counts", {}) or {})
        return cls(
            name=data.name,
            system=data.system,
            variant=getattr(data, "variant", ""),
            solver=data.solver,
            state_names=tuple(data.state_names),
            control_names=tuple(data.control_names),
            horizon=float(data.horizon),
            nodes=getattr(data, "nodes", None),
            intervals=int(getattr(data, "intervals", 1)),
            domain_low=tuple(float(v) for v in data.domain_low),
            domain_high=tuple(float(v) for v in data.domain_high),
            state_scale=tuple(float(v) for v in getattr(data, "state_scale", ())),
            config=dict(data.config or {}),
            config_hash=getattr(data, "config_hash", ""),
            revision=int(getattr(data, "revision", 0)),
            n_failed=int(counts.get("failed", 0)),
        )
