"""episodes.duration: the `duration_s` metric of the last scoring (seconds the action stream's
clock ran, stray stamps left out), beside length and jerk. The length rule judges it: a
dataset whose driver doubled its rate partway through doubled its steps, not its episodes'
length, and the steps made every later episode a length outlier (service/scoring/relative.py).

Revision ID: 0026
Revises: 0025
Create Date: 2026-12-24 19:20:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0026'
down_revision = '0025'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column('episodes', sa.Column('duration', sa.Float(), nullable=True))
    # As 0022 copied length and jerk: not a column the /metrics triggers watch.
    op.execute(
        "UPDATE episodes SET duration = (SELECT m.value FROM episode_metrics m "
        "WHERE m.episode_id = episodes.id AND m.name = 'duration_s') "
        "WHERE EXISTS (SELECT 1 FROM episode_metrics m WHERE m.episode_id = episodes.id "
        "AND m.name = 'duration_s')"
    )


def downgrade() -> None:
    with op.batch_alter_table('episodes') as batch:
        batch.drop_column('duration')
