"""geometry: each session's reconstruction and geometric changes (issue 4)

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-14 10:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

import app.db.types

revision: str = '0005'
down_revision: str | None = '0004'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('session_geometry',
    sa.Column('session_id', sa.String(length=32), nullable=False),
    sa.Column('reconstructed_at', app.db.types.UTCDateTime(timezone=True), nullable=False),
    sa.Column('reconstruction_sha256', sa.String(length=64), nullable=True),
    sa.Column('summary', sa.JSON(), nullable=False),
    sa.Column('reference_id', sa.String(length=32), nullable=True),
    sa.Column('previous_id', sa.String(length=32), nullable=True),
    sa.Column('changes_sha256', sa.String(length=64), nullable=True),
    sa.Column('changes', sa.JSON(), nullable=True),
    sa.ForeignKeyConstraint(['session_id'], ['sessions.id'], name=op.f('fk_session_geometry_session_id_sessions'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('session_id', name=op.f('pk_session_geometry'))
    )


def downgrade() -> None:
    op.drop_table('session_geometry')
