"""episodes.length and episodes.jerk: the two metrics the mixing index's relative rules read,
kept on the episode's row (copied from episode_metrics here, then written with the scoring's
status), so loading the index is one scan of one table instead of two joins per episode

Revision ID: 0022
Revises: 0021
Create Date: 2026-12-17 18:40:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0022'
down_revision = '0021'
branch_labels = None
depends_on = None

# service/scoring/relative.py JERK_METRIC: the time-normalised jerk the relative rule judges.
JERK_METRIC = 'jerk_per_s3'


def upgrade() -> None:
    op.add_column('episodes', sa.Column('length', sa.Float(), nullable=True))
    op.add_column('episodes', sa.Column('jerk', sa.Float(), nullable=True))
    # Neither column is one the /metrics triggers watch, so the copy appends no tally deltas.
    for column, metric in (('length', 'length'), ('jerk', JERK_METRIC)):
        op.execute(
            f"UPDATE episodes SET {column} = (SELECT m.value FROM episode_metrics m "
            f"WHERE m.episode_id = episodes.id AND m.name = '{metric}') "
            f"WHERE EXISTS (SELECT 1 FROM episode_metrics m WHERE m.episode_id = episodes.id "
            f"AND m.name = '{metric}')"
        )


def downgrade() -> None:
    with op.batch_alter_table('episodes') as batch:
        batch.drop_column('jerk')
        batch.drop_column('length')
