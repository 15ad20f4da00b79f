"""Typed mesh and bound columns on the library table.

``nodes`` (LGL nodes per interval, NULL: unknown), ``intervals`` and the control bounds
``u_lb``/``u_ub`` (JSON lists, empty: unknown). Existing rows are filled from their
stored config, whose ``problem`` part holds these fields; ``nodes`` is taken from the
node times of a stored trajectory when there is one. Stored configs and hashes are
left as they are.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-16
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def _int(value) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) and value >= 1 else None


def _bounds(values, missing: float) -> list[float]:
    """A list of numbers, None (a bound JSON could not hold) read as ``missing``; else []."""
    if not isinstance(values, list) or not all(v is None or isinstance(v, (int, float)) for v in values):
        return []
    return [missing if v is None else float(v) for v in values]


def _fill(conn) -> None:
    libs = sa.table(
        "libraries",
        sa.column("id", sa.Integer),
        sa.column("config_json", sa.Text),
        sa.column("nodes", sa.Integer),
        sa.column("intervals", sa.Integer),
        sa.column("u_lb", sa.JSON),
        sa.column("u_ub", sa.JSON),
    )
    trajs = sa.table("trajectories", sa.column("library_id", sa.Integer), sa.column("t_shape", sa.JSON), sa.column("id", sa.Integer))
    for lib_id, text in conn.execute(sa.select(libs.c.id, libs.c.config_json)).all():
        try:
            config = json.loads(text)
        except ValueError:
            config = {}
        problem = config.get("problem") if isinstance(config, dict) else None
        problem = problem if isinstance(problem, dict) else {}
        intervals = _int(problem.get("intervals")) or 1
        nodes = _int(problem.get("nodes"))
        # the stored node times are what readers interpolate: their count wins
        shape = conn.execute(
            sa.select(trajs.c.t_shape).where(trajs.c.library_id == lib_id, trajs.c.t_shape.is_not(None)).order_by(trajs.c.id).limit(1)
        ).scalar()
        n = shape[0] if isinstance(shape, list) and len(shape) == 1 and isinstance(shape[0], int) else None
        if n is not None and n > 1 and (n - 1) % intervals == 0:
            nodes = (n - 1) // intervals + 1
        lb, ub = _bounds(problem.get("u_lb"), -float("inf")), _bounds(problem.get("u_ub"), float("inf"))
        if len(lb) != len(ub):
            lb, ub = [], []
        if conn.dialect.name != "sqlite":  # only SQLite's JSON holds infinities; null reads back as unbounded
            lb = [None if v == -float("inf") else v for v in lb]
            ub = [None if v == float("inf") else v for v in ub]
        conn.execute(sa.update(libs).where(libs.c.id == lib_id).values(nodes=nodes, intervals=intervals, u_lb=lb, u_ub=ub))


def upgrade() -> None:
    with op.batch_alter_table("libraries", schema=None) as batch_op:
        batch_op.add_column(sa.Column("nodes", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("intervals", sa.Integer(), nullable=False, server_default="1"))
        batch_op.add_column(sa.Column("u_lb", sa.JSON(), nullable=False, server_default="[]"))
        batch_op.add_column(sa.Column("u_ub", sa.JSON(), nullable=False, server_default="[]"))
    _fill(op.get_bind())


def downgrade() -> None:
    # plain ALTER TABLE DROP COLUMN (SQLite ≥ 3.35), not batch mode: batch mode rebuilds the
    # table, and dropping the old one would cascade-delete every trajectory
    for column in ("u_ub", "u_lb", "intervals", "nodes"):
        op.drop_column("libraries", column)
