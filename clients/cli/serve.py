"""``rtlib serve``: run the query server with uvicorn (imports stay inside the command)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Optional

import typer


def serve(
    db: Annotated[str, typer.Option("--db", help="Library database: SQLite file path or SQLAlchemy URL.", envvar="RTLIB_DB")] = "library.db",
    host: Annotated[str, typer.Option(help="Bind address (loopback by default).", envvar="RTLIB_HOST")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.", envvar="RTLIB_PORT")] = 8000,
    library: Annotated[Optional[list[str]], typer.Option("--library", help="Serve only this library (repeatable).")] = None,
    reload_interval: Annotated[
        Optional[float], typer.Option(help="Seconds between database polls for new trajectories; 0 disables. [default: 2]")
    ] = None,
    method: Annotated[Optional[str], typer.Option(help="Default interpolation method: nearest, idw or tangent.")] = None,
    algorithm: Annotated[Optional[str], typer.Option(help="Neighbour backend: kd_tree (scikit-learn), ckdtree (scipy) or brute.")] = None,
    max_batch: Annotated[Optional[int], typer.Option(help="Most states per batch query. [default: 1024]")] = None,
    log_level: Annotated[Optional[str], typer.Option(help="uvicorn log level. [default: info]")] = None,
    token: Annotated[
        Optional[str],
        typer.Option(
            "--token",
            help="API token, required off loopback (prefer the RTLIB_API_TOKEN variable: arguments show in `ps`).",
            envvar="RTLIB_API_TOKEN",
            show_envvar=True,
        ),
    ] = None,
    insecure: Annotated[bool, typer.Option("--insecure", help="Serve a non-loopback host without an API token.")] = False,
    serve_uncertified: Annotated[bool, typer.Option("--serve-uncertified", help="Also serve not_certified trajectories.")] = False,
    workers: Annotated[int, typer.Option(min=1, help="uvicorn worker processes; each loads its own index.")] = 1,
    http: Annotated[str, typer.Option(help="uvicorn HTTP parser: auto (httptools when installed), httptools or h11.")] = "auto",
    loop: Annotated[str, typer.Option(help="uvicorn event loop: auto (uvloop when installed), uvloop or asyncio.")] = "auto",
) -> None:
    """Serve trajectory libraries over HTTP (the routes are listed at /docs).

    Other settings are read from RTLIB_* environment variables (server/settings.py).
    """
    import uvicorn
    from pydantic import ValidationError

    from server.app import create_app
    from server.settings import Settings

    given = {
        "db": db,
        "host": host,
        "port": port,
        "libraries": library or None,
        "reload_interval_s": reload_interval,
        "default_method": method,
        "algorithm": algorithm,
        "max_batch": max_batch,
        "log_level": log_level,
        "api_token": token,
        "insecure": insecure or None,
        "serve_uncertified": serve_uncertified or None,
    }
    if "://" not in db and not Path(db).expanduser().exists():
        raise typer.BadParameter(f"db: no database file at {db!r} (build a library first with `rtlib precompute`)", param_hint="--db")
    try:
        settings = Settings(**{k: v for k, v in given.items() if v is not None})
    except ValidationError as exc:  # the message only: pydantic's str(exc) would echo the input, token included
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        raise typer.BadParameter(f"{loc}: {msg}" if loc else msg) from None
    if http not in ("auto", "httptools", "h11"):
        raise typer.BadParameter(f"http: unknown value {http!r}; possible values: auto, httptools, h11", param_hint="--http")
    if loop not in ("auto", "uvloop", "asyncio"):
        raise typer.BadParameter(f"loop: unknown value {loop!r}; possible values: auto, uvloop, asyncio", param_hint="--loop")
    run = dict(host=settings.host, port=settings.port, log_level=settings.log_level, http=http, loop=loop)
    if workers == 1:
        uvicorn.run(create_app(settings), **run)
        return
    # worker processes build their app from RTLIB_* variables (server.app.app_from_env)
    os.environ.update(settings_environment(settings))
    uvicorn.run("server.app:app_from_env", factory=True, workers=workers, **run)


def settings_environment(settings) -> dict[str, str]:
    """``RTLIB_<FIELD>`` variables that rebuild ``settings`` in another process."""
    out = {}
    for name, value in settings.model_dump(exclude_unset=True).items():
        if value is None:
            continue
        if hasattr(value, "get_secret_value"):
            value = value.get_secret_value()
        out[f"RTLIB_{name.upper()}"] = json.dumps(value) if isinstance(value, (list, dict, bool)) else str(value)
    return out
