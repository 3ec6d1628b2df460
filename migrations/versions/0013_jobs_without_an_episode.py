"""jobs about no one episode: a payload in, a result out

`jobs.episode_id` may be null (kind `learn_weights`: learning a weight set), `jobs.payload`
holds such a job's input and `jobs.result` what it produced.

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-15 20:30:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0013'
down_revision = '0012'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('jobs') as batch:
        batch.alter_column('episode_id', existing_type=sa.String(length=32), nullable=True)
        batch.add_column(sa.Column('payload', sa.JSON(), nullable=True))
        batch.add_column(sa.Column('result', sa.JSON(), nullable=True))


def downgrade() -> None:
    op.execute("DELETE FROM jobs WHERE episode_id IS NULL")
    with op.batch_alter_table('jobs') as batch:
        batch.drop_column('result')
        batch.drop_column('payload')
        batch.alter_column('episode_id', existing_type=sa.String(length=32), nullable=False)
