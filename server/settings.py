"""Server configuration (pydantic-settings; every field also reads ``RTLIB_<FIELD>``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from server.auth import is_loopback
from server.index import IndexOptions


class Settings(BaseSettings):
    """Everything the server can be told; environment variables use the prefix ``RTLIB_``."""

    model_config = SettingsConfigDict(env_prefix="RTLIB_", extra="forbid", frozen=True)

    db: str = Field("library.db", description="Database URL or SQLite file path.")
    host: str = Field("127.0.0.1", description="Bind address; loopback unless told otherwise.")
    port: int = Field(8000, ge=0, le=65535, description="TCP port (0: any free port).")
    libraries: list[str] | None = Field(None, description="Serve only these library names (default: all).")
    max_batch: int = Field(1024, ge=1, description="Most states in one batch query.")
    max_body_bytes: int = Field(4 * 1024 * 1024, ge=1024, description="Largest request body; larger ones get 413.")
    max_samples: int = Field(100_000, ge=2, description="Largest `samples` of the trajectory route.")
    reload_interval_s: float = Field(2.0, ge=0, description="Seconds between database polls for hot reload; 0 disables.")
    algorithm: Literal["kd_tree", "ckdtree", "brute"] = Field(
        "ckdtree",
        description="Neighbour backend (see server.neighbors): scipy cKDTree by default, since scikit-learn "
        "validates the input of every query; kd_tree (scikit-learn) and brute give the same answers.",
    )
    metric: Literal["euclidean", "manhattan", "chebyshev"] = Field("euclidean", description="Distance in domain-scaled units.")
    leaf_size: int = Field(40, ge=1, description="Tree leaf size.")
    default_method: Literal["nearest", "idw", "tangent"] = Field("tangent", description="Method when a request names none.")
    idw_k: int = Field(4, ge=1, description="Neighbours blended by idw when a request gives no k.")
    tangent_k: int = Field(2, ge=1, description="Neighbours blended by tangent when a request gives no k.")
    idw_power: float = Field(2.0, gt=0, description="Exponent of the inverse-distance weights.")
    coverage_factor: float = Field(1.0, gt=0, description="Multiplier of the coverage radius behind in_domain.")
    serve_uncertified: bool = Field(False, description="Also serve trajectories whose certificate did not close "
                                    "(status not_certified); by default they are stored but not served.")
    plan_samples: int | None = Field(None, ge=2, description="Uniform plan samples; None: the LGL node times.")
    log_level: Literal["critical", "error", "warning", "info", "debug"] = Field("info", description="uvicorn log level.")
    api_token: SecretStr | None = Field(
        None,
        min_length=16,
        description="API token (RTLIB_API_TOKEN): every route but /health then needs `Authorization: Bearer <token>` "
        "(the /ui pages also a session cookie from their login form). Required for a non-loopback host.",
    )
    insecure: bool = Field(False, description="Serve a non-loopback host without an API token (anyone who can reach it may query).")

    @model_validator(mode="after")
    def _token_off_loopback(self) -> "Settings":
        if self.api_token is None and not self.insecure and not is_loopback(self.host):
            raise ValueError(
                f"api_token: host {self.host!r} is not a loopback address, so an API token is required "
                "(RTLIB_API_TOKEN or --token, at least 16 characters); pass --insecure (RTLIB_INSECURE=1) to serve without one"
            )
        return self

    def index_options(self) -> IndexOptions:
        return IndexOptions(
            algorithm=self.algorithm,
            metric=self.metric,
            leaf_size=self.leaf_size,
            default_method=self.default_method,
            idw_k=self.idw_k,
            tangent_k=self.tangent_k,
            idw_power=self.idw_power,
            coverage_factor=self.coverage_factor,
            plan_samples=self.plan_samples,
        )
