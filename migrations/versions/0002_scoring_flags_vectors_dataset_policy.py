"""scoring: flags, vectors, dataset policy

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13 21:35:59.142788
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import service.db.types

revision = '0002'
down_revision = '0001'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('episode_flags',
    sa.Column('episode_id', sa.String(length=32), nullable=False),
    sa.Column('reason', sa.String(length=64), nullable=False),
    sa.Column('value', sa.Float(), nullable=True),
    sa.Column('threshold', sa.Float(), nullable=True),
    sa.Column('detail', sa.Text(), nullable=False),
    sa.Column('scorer', sa.String(length=100), nullable=False),
    sa.Column('scorer_version', sa.String(length=32), nullable=False),
    sa.ForeignKeyConstraint(['episode_id'], ['episodes.id'], name=op.f('fk_episode_flags_episode_id_episodes'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('episode_id', 'reason', name=op.f('pk_episode_flags'))
    )
    with op.batch_alter_table('episode_flags', schema=None) as batch_op:
        batch_op.create_index('ix_episode_flags_reason', ['reason'], unique=False)

    op.create_table('episode_vectors',
    sa.Column('episode_id', sa.String(length=32), nullable=False),
    sa.Column('name', sa.String(length=100), nullable=False),
    sa.Column('data', sa.LargeBinary(), nullable=False),
    sa.Column('scorer', sa.String(length=100), nullable=False),
    sa.Column('dataset', sa.String(length=200), nullable=False),
    sa.ForeignKeyConstraint(['episode_id'], ['episodes.id'], name=op.f('fk_episode_vectors_episode_id_episodes'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('episode_id', 'name', name=op.f('pk_episode_vectors'))
    )
    with op.batch_alter_table('episode_vectors', schema=None) as batch_op:
        batch_op.create_index(
            'ix_episode_vectors_dataset_name', ['dataset', 'name', 'episode_id'], unique=False
        )

    with op.batch_alter_table('dataset_configs', schema=None) as batch_op:
        # Existing rows get defaults; server defaults make the NOT NULL adds legal.
        batch_op.add_column(sa.Column('policy', sa.JSON(), nullable=False, server_default='{}'))
        batch_op.add_column(
            sa.Column('policy_version', sa.Integer(), nullable=False, server_default='1')
        )

    with op.batch_alter_table('episode_metrics', schema=None) as batch_op:
        batch_op.add_column(
            sa.Column('dataset', sa.String(length=200), nullable=False, server_default='')
        )
        batch_op.create_index(
            'ix_episode_metrics_dataset_name',
            ['dataset', 'name', 'value', 'episode_id'],
            unique=False,
        )
    # Metrics written before this revision learn their episode's dataset.
    op.execute(
        "UPDATE episode_metrics SET dataset = "
        "(SELECT dataset FROM episodes WHERE episodes.id = episode_metrics.episode_id)"
    )



def downgrade() -> None:
    with op.batch_alter_table('episode_metrics', schema=None) as batch_op:
        batch_op.drop_index('ix_episode_metrics_dataset_name')
        batch_op.drop_column('dataset')

    with op.batch_alter_table('dataset_configs', schema=None) as batch_op:
        batch_op.drop_column('policy_version')
        batch_op.drop_column('policy')

    with op.batch_alter_table('episode_vectors', schema=None) as batch_op:
        batch_op.drop_index('ix_episode_vectors_dataset_name')

    op.drop_table('episode_vectors')
    with op.batch_alter_table('episode_flags', schema=None) as batch_op:
        batch_op.drop_index('ix_episode_flags_reason')

    op.drop_table('episode_flags')
