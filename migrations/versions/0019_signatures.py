"""episode_signatures: the near-duplicate index (one row per episode, four indexed bands)

Revision ID: 0019
Revises: 0018
Create Date: 2026-12-15 22:40:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0019'
down_revision = '0018'
branch_labels = None
depends_on = None

BANDS = ('t0', 't1', 't2', 't3')


def upgrade() -> None:
    op.create_table(
        'episode_signatures',
        sa.Column(
            'episode_id', sa.String(length=32),
            sa.ForeignKey('episodes.id', ondelete='CASCADE'), primary_key=True,
        ),
        sa.Column('steps', sa.Integer(), nullable=False),
        *[sa.Column(b, sa.Integer(), nullable=False) for b in BANDS],
        *[sa.Column(f'f{i}', sa.Integer(), nullable=True) for i in range(4)],
    )
    for b in BANDS:
        op.create_index(f'ix_episode_signatures_{b}', 'episode_signatures', [b])


def downgrade() -> None:
    for b in BANDS:
        op.drop_index(f'ix_episode_signatures_{b}', table_name='episode_signatures')
    op.drop_table('episode_signatures')
