"""The library's distance scale per state (``state_scale``).

Nearest-neighbour distances between initial states are taken in ``(x − centre) / scale``;
the scale is part of what the library was built for, not a guess at query time. Existing
libraries get their domain's half-widths, which is what their index used until now.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-18
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def _half_widths(low, high) -> list[float]:
    if not (isinstance(low, list) and isinstance(high, list) and len(low) == len(high)):
        return []
    return [(float(h) - float(lo)) / 2 if float(h) > float(lo) else 1.0 for lo, h in zip(low, high)]


def upgrade() -> None:
    with op.batch_alter_table("libraries", schema=None) as batch_op:
        batch_op.add_column(sa.Column("state_scale", sa.JSON(), nullable=False, server_default="[]"))
    conn = op.get_bind()
    libs = sa.table("libraries", sa.column("id", sa.Integer), sa.column("domain_low", sa.JSON),
                    sa.column("domain_high", sa.JSON), sa.column("state_scale", sa.JSON))
    for lib_id, low, high in conn.execute(sa.select(libs.c.id, libs.c.domain_low, libs.c.domain_high)).all():
        low = json.loads(low) if isinstance(low, str) else low
        high = json.loads(high) if isinstance(high, str) else high
        conn.execute(sa.update(libs).where(libs.c.id == lib_id).values(state_scale=_half_widths(low, high)))


def downgrade() -> None:
    # plain DROP COLUMN, not batch mode (a rebuilt table would cascade-delete the trajectories)
    op.drop_column("libraries", "state_scale")
