"""Request and response models of the HTTP API of the library server.

Numbers in requests are strict: JSON numbers only (no numeric strings, no booleans),
finite (``NaN``/``Infinity``, which Python's JSON parser accepts, are rejected), and
unknown keys are an error, so a typo in a field name is a 422 naming it rather than a
silently ignored option.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

FiniteFloat = Annotated[float, Field(strict=True, allow_inf_nan=False)]
MethodName = Literal["nearest", "idw", "tangent"]
MAX_ID = 2**31 - 1  # trajectory ids are 32-bit integer columns; PostgreSQL refuses larger parameters


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


class QueryRequest(_Request):
    """One query: which control to apply now from ``state``."""

    state: list[FiniteFloat] = Field(description="Query state, one value per state of the library's nominal model.")
    k: Annotated[int, Field(strict=True, ge=1)] | None = Field(
        None, description="Neighbours to blend (1 … library size); default 1 for 'nearest', the server's idw_k / tangent_k otherwise."
    )
    t: Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)] | None = Field(
        None, description="Time into the plan (0 … horizon) at which `u` is evaluated; default 0."
    )
    method: MethodName | None = Field(None, description="Interpolation method; default the server's default_method.")


class BatchQueryRequest(_Request):
    """Several states answered with the same k, t and method."""

    states: list[list[FiniteFloat]] = Field(description="Query states (at most the server's max_batch).")
    k: Annotated[int, Field(strict=True, ge=1)] | None = Field(None, description="As in a single query.")
    t: Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)] | None = Field(None, description="As in a single query.")
    method: MethodName | None = Field(None, description="As in a single query.")


class Plan(BaseModel):
    t: list[float] = Field(description="Plan times from 0 to the horizon.")
    u: list[list[float]] = Field(description="Controls at the plan times, one row per time.")
    x: list[list[float]] = Field(description="Nominal-model states at the plan times.")


class Neighbor(BaseModel):
    id: int = Field(description="Trajectory id.")
    distance: float = Field(description="Distance from the query state in domain-scaled units.")
    weight: float = Field(description="Blend weight (weights sum to 1).")


class QueryResponse(BaseModel):
    u: list[float] = Field(description="Control to apply now.")
    plan: Plan
    neighbors: list[Neighbor]
    in_domain: bool = Field(description="False outside the domain box or farther than the coverage radius from every stored state.")


class BatchQueryResponse(BaseModel):
    results: list[QueryResponse]


class LibrarySummary(BaseModel):
    name: str
    system: str
    solver: str
    state_dim: int
    control_dim: int
    n_trajectories: int = Field(description="Usable (indexed) trajectories; failed solves are not counted.")
    horizon: float


class Domain(BaseModel):
    low: list[float]
    high: list[float]


class LibraryDetail(LibrarySummary):
    state_names: list[str]
    control_names: list[str]
    domain: Domain
    config: dict
    variant: str = ""
    config_hash: str = ""
    revision: int = 0
    n_failed: int = 0
    has_sensitivity: bool = False
    default_method: str = ""
    coverage_radius: float | None = Field(None, description="Scaled distance behind in_domain (null when not indexed).")


class TrajectoryResponse(BaseModel):
    id: int
    x0: list[float]
    status: str
    cost: float | None
    worst_case_cost: float | None
    gap: float | None
    t: list[float] | None
    u: list[list[float]] | None
    w: list[list[float]] | None
    theta: list[list[float]] | None
    x: list[list[float]] | None = Field(description="Nominal-model states.")


class Health(BaseModel):
    status: Literal["ok"]
    libraries: int


class ErrorResponse(BaseModel):
    detail: str
