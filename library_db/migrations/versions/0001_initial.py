"""Initial schema: libraries, trajectories, jobs (see library_db.models).

Revision ID: 0001
Revises: 
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op


revision = '0001'
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('libraries',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=200), nullable=False),
    sa.Column('system', sa.String(length=100), nullable=False),
    sa.Column('variant', sa.String(length=100), nullable=False),
    sa.Column('solver', sa.String(length=50), nullable=False),
    sa.Column('config_json', sa.Text(), nullable=False),
    sa.Column('config_hash', sa.String(length=64), nullable=False),
    sa.Column('horizon', sa.Float(), nullable=False),
    sa.Column('n_models', sa.Integer(), nullable=False),
    sa.Column('state_names', sa.JSON(), nullable=False),
    sa.Column('control_names', sa.JSON(), nullable=False),
    sa.Column('disturbance_names', sa.JSON(), nullable=False),
    sa.Column('theta_names', sa.JSON(), nullable=False),
    sa.Column('domain_low', sa.JSON(), nullable=False),
    sa.Column('domain_high', sa.JSON(), nullable=False),
    sa.Column('grid_spec', sa.String(length=500), nullable=True),
    sa.Column('revision', sa.Integer(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('updated_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('code_version', sa.String(length=100), nullable=False),
    sa.PrimaryKeyConstraint('id'),
    sa.UniqueConstraint('name')
    )
    with op.batch_alter_table('libraries', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_libraries_config_hash'), ['config_hash'], unique=False)

    op.create_table('trajectories',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('library_id', sa.Integer(), nullable=False),
    sa.Column('grid_index', sa.Integer(), nullable=False),
    sa.Column('status', sa.String(length=20), nullable=False),
    sa.Column('cost', sa.Float(), nullable=True),
    sa.Column('worst_case_cost', sa.Float(), nullable=True),
    sa.Column('gap', sa.Float(), nullable=True),
    sa.Column('defect', sa.Float(), nullable=True),
    sa.Column('solve_time_s', sa.Float(), nullable=False),
    sa.Column('iterations', sa.Integer(), nullable=False),
    sa.Column('attempts', sa.Integer(), nullable=False),
    sa.Column('message', sa.Text(), nullable=False),
    sa.Column('n_models', sa.Integer(), nullable=False),
    sa.Column('x0', sa.LargeBinary(), nullable=False),
    sa.Column('x0_shape', sa.JSON(), nullable=False),
    sa.Column('t', sa.LargeBinary(), nullable=True),
    sa.Column('t_shape', sa.JSON(), nullable=True),
    sa.Column('x', sa.LargeBinary(), nullable=True),
    sa.Column('x_shapes', sa.JSON(), nullable=True),
    sa.Column('u', sa.LargeBinary(), nullable=True),
    sa.Column('u_shape', sa.JSON(), nullable=True),
    sa.Column('w', sa.LargeBinary(), nullable=True),
    sa.Column('w_shape', sa.JSON(), nullable=True),
    sa.Column('theta', sa.LargeBinary(), nullable=True),
    sa.Column('theta_shape', sa.JSON(), nullable=True),
    sa.Column('sensitivity', sa.LargeBinary(), nullable=True),
    sa.Column('sensitivity_shape', sa.JSON(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['library_id'], ['libraries.id'], ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id'),
    sa.UniqueConstraint('library_id', 'grid_index', name='uq_trajectories_library_grid')
    )
    with op.batch_alter_table('trajectories', schema=None) as batch_op:
        batch_op.create_index('ix_trajectories_library_status', ['library_id', 'status'], unique=False)

    op.create_table('jobs',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('library_id', sa.Integer(), nullable=False),
    sa.Column('grid_index', sa.Integer(), nullable=False),
    sa.Column('x0', sa.LargeBinary(), nullable=False),
    sa.Column('x0_shape', sa.JSON(), nullable=False),
    sa.Column('state', sa.String(length=20), nullable=False),
    sa.Column('attempts', sa.Integer(), nullable=False),
    sa.Column('last_error', sa.Text(), nullable=True),
    sa.Column('trajectory_id', sa.Integer(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
    sa.ForeignKeyConstraint(['library_id'], ['libraries.id'], ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['trajectory_id'], ['trajectories.id'], ondelete='SET NULL'),
    sa.PrimaryKeyConstraint('id'),
    sa.UniqueConstraint('library_id', 'grid_index', name='uq_jobs_library_grid')
    )
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.create_index('ix_jobs_library_state', ['library_id', 'state'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.drop_index('ix_jobs_library_state')

    op.drop_table('jobs')
    with op.batch_alter_table('trajectories', schema=None) as batch_op:
        batch_op.drop_index('ix_trajectories_library_status')

    op.drop_table('trajectories')
    with op.batch_alter_table('libraries', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_libraries_config_hash'))

    op.drop_table('libraries')
