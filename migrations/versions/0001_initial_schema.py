"""initial schema

Revision ID: 0001
Revises: (none)
Create Date: 2026-12-13 20:45:33.184843
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import service.db.types

revision = '0001'
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('api_keys',
    sa.Column('id', sa.String(length=16), nullable=False),
    sa.Column('name', sa.String(length=200), nullable=False),
    sa.Column('role', sa.String(length=16), nullable=False),
    sa.Column('secret_hash', sa.String(length=64), nullable=False),
    sa.Column('created_at', service.db.types.UTCDateTime(), nullable=False),
    sa.Column('revoked_at', service.db.types.UTCDateTime(), nullable=True),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_api_keys'))
    )
    op.create_table('dataset_configs',
    sa.Column('name', sa.String(length=200), nullable=False),
    sa.Column('action_topic', sa.String(length=500), nullable=False),
    sa.Column('action_field', sa.String(length=500), nullable=True),
    sa.Column('observation_topic', sa.String(length=500), nullable=False),
    sa.Column('observation_field', sa.String(length=500), nullable=True),
    sa.Column('updated_at', service.db.types.UTCDateTime(), nullable=False),
    sa.PrimaryKeyConstraint('name', name=op.f('pk_dataset_configs'))
    )
    op.create_table('episodes',
    sa.Column('id', sa.String(length=32), nullable=False),
    sa.Column('sha256', sa.String(length=64), nullable=False),
    sa.Column('size_bytes', sa.BigInteger(), nullable=False),
    sa.Column('dataset', sa.String(length=200), nullable=False),
    sa.Column('task', sa.Text(), nullable=False),
    sa.Column('embodiment', sa.String(length=200), nullable=False),
    sa.Column('success', sa.Boolean(), nullable=True),
    sa.Column('robot_id', sa.String(length=200), nullable=False),
    sa.Column('operator', sa.String(length=200), nullable=True),
    sa.Column('extra', sa.JSON(), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('error', sa.Text(), nullable=True),
    sa.Column('uploaded_by', sa.String(length=16), nullable=True),
    sa.Column('created_at', service.db.types.UTCDateTime(), nullable=False),
    sa.Column('scored_at', service.db.types.UTCDateTime(), nullable=True),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_episodes')),
    sa.UniqueConstraint('sha256', name=op.f('uq_episodes_sha256'))
    )
    with op.batch_alter_table('episodes', schema=None) as batch_op:
        batch_op.create_index('ix_episodes_dataset_id', ['dataset', 'id'], unique=False)
        batch_op.create_index('ix_episodes_status_id', ['status', 'id'], unique=False)

    op.create_table('episode_metrics',
    sa.Column('episode_id', sa.String(length=32), nullable=False),
    sa.Column('name', sa.String(length=100), nullable=False),
    sa.Column('value', sa.Float(), nullable=True),
    sa.Column('scorer', sa.String(length=100), nullable=False),
    sa.Column('scorer_version', sa.String(length=32), nullable=False),
    sa.ForeignKeyConstraint(['episode_id'], ['episodes.id'], name=op.f('fk_episode_metrics_episode_id_episodes'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('episode_id', 'name', name=op.f('pk_episode_metrics'))
    )
    op.create_table('idempotency_keys',
    sa.Column('api_key_id', sa.String(length=16), nullable=False),
    sa.Column('key', sa.String(length=200), nullable=False),
    sa.Column('sha256', sa.String(length=64), nullable=False),
    sa.Column('episode_id', sa.String(length=32), nullable=False),
    sa.Column('created_at', service.db.types.UTCDateTime(), nullable=False),
    sa.ForeignKeyConstraint(['episode_id'], ['episodes.id'], name=op.f('fk_idempotency_keys_episode_id_episodes'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('api_key_id', 'key', name=op.f('pk_idempotency_keys'))
    )
    op.create_table('jobs',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('episode_id', sa.String(length=32), nullable=False),
    sa.Column('kind', sa.String(length=32), nullable=False),
    sa.Column('state', sa.String(length=16), nullable=False),
    sa.Column('attempts', sa.Integer(), nullable=False),
    sa.Column('max_attempts', sa.Integer(), nullable=False),
    sa.Column('run_after', service.db.types.UTCDateTime(), nullable=False),
    sa.Column('lease_expires_at', service.db.types.UTCDateTime(), nullable=True),
    sa.Column('worker', sa.String(length=100), nullable=True),
    sa.Column('last_error', sa.Text(), nullable=True),
    sa.Column('created_at', service.db.types.UTCDateTime(), nullable=False),
    sa.Column('started_at', service.db.types.UTCDateTime(), nullable=True),
    sa.Column('finished_at', service.db.types.UTCDateTime(), nullable=True),
    sa.Column('duration_s', sa.Float(), nullable=True),
    sa.ForeignKeyConstraint(['episode_id'], ['episodes.id'], name=op.f('fk_jobs_episode_id_episodes'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_jobs'))
    )
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.create_index('ix_jobs_episode_id', ['episode_id'], unique=False)
        batch_op.create_index('ix_jobs_state_run_after', ['state', 'run_after'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.drop_index('ix_jobs_state_run_after')
        batch_op.drop_index('ix_jobs_episode_id')

    op.drop_table('jobs')
    op.drop_table('idempotency_keys')
    op.drop_table('episode_metrics')
    with op.batch_alter_table('episodes', schema=None) as batch_op:
        batch_op.drop_index('ix_episodes_status_id')
        batch_op.drop_index('ix_episodes_dataset_id')

    op.drop_table('episodes')
    op.drop_table('dataset_configs')
    op.drop_table('api_keys')
