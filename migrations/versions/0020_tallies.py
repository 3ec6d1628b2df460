"""tallies: counts of jobs by state, episodes by status, stored bytes and the scoring-time
histogram, kept by triggers so a /metrics scrape reads a few rows instead of scanning jobs

Revision ID: 0020
Revises: 0019
Create Date: 2026-12-17 15:30:00

Every insert, update and delete of a job or an episode appends its change to `tally_deltas`
in the same transaction, so the figures are exact (they equal a GROUP BY over the tables at
every commit). Writers only append: no row is updated, so concurrent writers on PostgreSQL
neither wait on nor deadlock over shared counter rows. A reader sums `tallies` (the folded
totals) and the deltas since, and folds the deltas into `tallies` when they pile up
(service/observability/tallies.py). The histogram keeps one count per bucket (not cumulative):
a finished job appends one row, not eleven.
"""

from __future__ import annotations

from collections.abc import Callable

import sqlalchemy as sa
from alembic import op

revision = '0020'
down_revision = '0019'
branch_labels = None
depends_on = None

# service/observability/metrics.py SCORING_BUCKETS: the bucket a duration falls in.
BUCKETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0)


def _bucket(d: str) -> str:
    whens = ' '.join(f"WHEN {d} <= {b!r} THEN 'scoring:le:{b!r}'" for b in BUCKETS)
    return f"CASE WHEN {d} IS NULL THEN 'scoring:le:inf' {whens} ELSE 'scoring:le:inf' END"


def _job_rows(row: str, sign: str) -> list[tuple[str, str, str]]:
    """(name, delta, condition) of one job row's contributions."""
    done = f"{row}.state = 'done' AND {row}.kind = 'score'"
    return [
        (f"'jobs:' || {row}.state", sign, 'TRUE'),
        (_bucket(f'{row}.duration_s'), sign, done),
        ("'scoring:sum'", f'{sign} * COALESCE({row}.duration_s, 0)', done),
    ]


def _episode_rows(row: str, sign: str) -> list[tuple[str, str, str]]:
    return [
        (f"'episodes:' || {row}.status", sign, 'TRUE'),
        ("'stored_bytes'", f'{sign} * {row}.size_bytes', 'TRUE'),
    ]


Rows = Callable[[str, str], list[tuple[str, str, str]]]

JOB_CHANGED = (
    'OLD.state IS NOT NEW.state OR OLD.kind IS NOT NEW.kind '
    'OR OLD.duration_s IS NOT NEW.duration_s'
)
EPISODE_CHANGED = 'OLD.status IS NOT NEW.status OR OLD.size_bytes IS NOT NEW.size_bytes'


def _sqlite_adds(rows: list[tuple[str, str, str]]) -> str:
    return '\n'.join(
        f'INSERT INTO tally_deltas (name, value) SELECT {name}, {delta} WHERE {cond};'
        for name, delta, cond in rows
    )


def _sqlite(table: str, contrib: Rows, changed: str) -> None:
    old, new = _sqlite_adds(contrib('OLD', '-1')), _sqlite_adds(contrib('NEW', '1'))
    op.execute(f'CREATE TRIGGER tally_{table}_insert AFTER INSERT ON {table} BEGIN\n{new}\nEND')
    op.execute(
        f'CREATE TRIGGER tally_{table}_update AFTER UPDATE ON {table} WHEN {changed} BEGIN\n'
        f'{old}\n{new}\nEND'
    )
    op.execute(f'CREATE TRIGGER tally_{table}_delete AFTER DELETE ON {table} BEGIN\n{old}\nEND')


def _pg_adds(rows: list[tuple[str, str, str]]) -> str:
    return '\n'.join(
        f'  IF {cond} THEN INSERT INTO tally_deltas (name, value) VALUES ({name}, {delta}); '
        'END IF;'
        for name, delta, cond in rows
    )


def _postgresql(table: str, contrib: Rows, changed: str) -> None:
    changed = changed.replace(' IS NOT ', ' IS DISTINCT FROM ')
    old_rows, new_rows = _pg_adds(contrib('OLD', '-1')), _pg_adds(contrib('NEW', '1'))
    op.execute(
        f"""
CREATE FUNCTION tally_{table}() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
  IF TG_OP = 'UPDATE' AND NOT ({changed}) THEN RETURN NULL; END IF;
  IF TG_OP IN ('UPDATE', 'DELETE') THEN
{old_rows}
  END IF;
  IF TG_OP IN ('UPDATE', 'INSERT') THEN
{new_rows}
  END IF;
  RETURN NULL;
END $$"""
    )
    op.execute(
        f'CREATE TRIGGER tally_{table} AFTER INSERT OR UPDATE OR DELETE ON {table} '
        f'FOR EACH ROW EXECUTE FUNCTION tally_{table}()'
    )


def upgrade() -> None:
    op.create_table(
        'tallies',
        sa.Column('name', sa.String(length=64), primary_key=True),
        sa.Column('value', sa.Float(), nullable=False),
    )
    op.create_table(
        'tally_deltas',
        sa.Column(
            'id',
            sa.BigInteger().with_variant(sa.Integer(), 'sqlite'),
            primary_key=True,
            autoincrement=True,
        ),
        sa.Column('name', sa.String(length=64), nullable=False),
        sa.Column('value', sa.Float(), nullable=False),
    )
    if op.get_bind().dialect.name == 'postgresql':
        _postgresql('jobs', _job_rows, JOB_CHANGED)
        _postgresql('episodes', _episode_rows, EPISODE_CHANGED)
    else:
        _sqlite('jobs', _job_rows, JOB_CHANGED)
        _sqlite('episodes', _episode_rows, EPISODE_CHANGED)
    # What is already there, counted once; from now on the triggers keep it.
    for table, rows in (('jobs', _job_rows('t', '1')), ('episodes', _episode_rows('t', '1'))):
        for name, delta, cond in rows:
            op.execute(
                'INSERT INTO tally_deltas (name, value) '
                f'SELECT {name}, SUM({delta}) FROM {table} t WHERE {cond} GROUP BY 1'
            )


def downgrade() -> None:
    dialect = op.get_bind().dialect.name
    if dialect == 'postgresql':
        for table in ('jobs', 'episodes'):
            op.execute(f'DROP TRIGGER IF EXISTS tally_{table} ON {table}')
            op.execute(f'DROP FUNCTION IF EXISTS tally_{table}()')
    else:
        for table in ('jobs', 'episodes'):
            for event in ('insert', 'update', 'delete'):
                op.execute(f'DROP TRIGGER IF EXISTS tally_{table}_{event}')
    op.drop_table('tally_deltas')
    op.drop_table('tallies')
