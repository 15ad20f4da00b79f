"""``rtlib cache``: show and prune the on-disk build cache (:mod:`offline.buildcache`)."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Show or prune the build cache of CasADi solvers (RTLIB_CACHE_DIR).")


def _mb(n: float) -> str:
    return f"{n / 1e6:.1f} MB"


def _root():
    from offline.buildcache import cache_dir

    root = cache_dir()
    if root is None:
        typer.echo("the build cache is off (RTLIB_CACHE_DIR=off)")
        raise typer.Exit(code=0)
    return root


@app.command("info")
def info() -> None:
    """Print the cache directory, its files and size, and how much of it is stale."""
    from offline.buildcache import entries, limit_bytes

    root = _root()
    listed = entries(root)
    stale = [e for e in listed if e.stale]
    total = sum(e.bytes for e in listed)
    typer.echo(f"directory  {root}")
    typer.echo(f"files      {len(listed)}  ({_mb(total)}; limit {_mb(limit_bytes())}, RTLIB_CACHE_LIMIT_MB)")
    typer.echo(f"stale      {len(stale)}  ({_mb(sum(e.bytes for e in stale))}; built by another rtlib, CasADi "
               "or source version, never loaded again)")


@app.command("prune")
def prune(
    limit_mb: Annotated[Optional[float], typer.Option("--limit-mb", min=0,
                                                      help="Also remove least recently used files down to this size.")] = None,
    everything: Annotated[bool, typer.Option("--all", help="Remove every stored build.")] = False,
) -> None:
    """Remove stale builds (and with --limit-mb the least recently used ones, with --all every one)."""
    from offline.buildcache import prune as prune_cache

    root = _root()
    result = prune_cache(root, limit_bytes=None if limit_mb is None else limit_mb * 1e6, everything=everything)
    typer.echo(f"removed {result.removed} files ({_mb(result.freed_bytes)}); kept {result.kept} ({_mb(result.kept_bytes)}) in {root}")
