"""dataset_configs.action_names / observation_names: each role's dimension order, set in the
config or pinned from the first scored episode (winnow_client.layout); action_join /
observation_join: topics joined onto a role's main topic (winnow_client.join); action_drop /
observation_drop: dimensions left out of every episode; action_clock / observation_clock: the
steps' clock (log time, publish time, or a time field such as header.stamp)

Revision ID: 0024
Revises: 0023
Create Date: 2026-12-24 10:30:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0024'
down_revision = '0023'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column('dataset_configs', sa.Column('action_names', sa.JSON(), nullable=True))
    op.add_column('dataset_configs', sa.Column('observation_names', sa.JSON(), nullable=True))
    op.add_column('dataset_configs', sa.Column('action_join', sa.JSON(), nullable=True))
    op.add_column('dataset_configs', sa.Column('observation_join', sa.JSON(), nullable=True))
    op.add_column('dataset_configs', sa.Column('action_drop', sa.JSON(), nullable=True))
    op.add_column('dataset_configs', sa.Column('observation_drop', sa.JSON(), nullable=True))
    op.add_column('dataset_configs', sa.Column('action_clock', sa.String(200), nullable=True))
    op.add_column('dataset_configs', sa.Column('observation_clock', sa.String(200), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('dataset_configs') as batch:
        batch.drop_column('observation_clock')
        batch.drop_column('action_clock')
        batch.drop_column('observation_drop')
        batch.drop_column('action_drop')
        batch.drop_column('observation_join')
        batch.drop_column('action_join')
        batch.drop_column('observation_names')
        batch.drop_column('action_names')
