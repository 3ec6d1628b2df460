"""curator reviews

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-13 22:07:32.549914
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import service.db.types

revision = '0005'
down_revision = '0004'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('reviews',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('episode_id', sa.String(length=32), nullable=False),
    sa.Column('dataset', sa.String(length=200), nullable=False),
    sa.Column('verdict', sa.String(length=8), nullable=False),
    sa.Column('previous', sa.String(length=8), nullable=True),
    sa.Column('note', sa.Text(), nullable=False),
    sa.Column('reviewer', sa.String(length=16), nullable=False),
    sa.Column('created_at', service.db.types.UTCDateTime(), nullable=False),
    sa.ForeignKeyConstraint(['episode_id'], ['episodes.id'], name=op.f('fk_reviews_episode_id_episodes'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_reviews'))
    )
    with op.batch_alter_table('reviews', schema=None) as batch_op:
        batch_op.create_index('ix_reviews_dataset_id', ['dataset', 'id'], unique=False)
        batch_op.create_index('ix_reviews_episode_id_id', ['episode_id', 'id'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('reviews', schema=None) as batch_op:
        batch_op.drop_index('ix_reviews_episode_id_id')
        batch_op.drop_index('ix_reviews_dataset_id')

    op.drop_table('reviews')
