"""Migrations complete the data an older schema holds: a database at 0007 with bridges and blocks
upgraded to the newest keeps every row and fills what the new columns need."""

from __future__ import annotations

from datetime import UTC, datetime

import sqlalchemy as sa

from app.db import get_engine
from app.migrate import upgrade


def test_bridges_stored_before_get_their_folded_name_indexed(empty_db_url):
    upgrade(empty_db_url, "0007")
    names = ["Brücke Straße", "PONT ÉTÉ", "plain", "ǅemal ǈ"]
    now = datetime.now(UTC)
    with get_engine(empty_db_url).begin() as connection:
        for k, name in enumerate(names):
            connection.execute(
                sa.text(
                    "INSERT INTO bridges (id, name, span_m, mass_per_length_kg_m, damping_ratio, n_modes, "
                    "created_at) VALUES (:id, :name, 10.0, 17125.0, 0.015, 6, :now)"
                ),
                {"id": f"br_{k:04d}", "name": name, "now": now},
            )
    upgrade(empty_db_url)
    with get_engine(empty_db_url).connect() as connection:
        folded = dict(connection.execute(sa.text("SELECT name, name_folded FROM bridges")).all())
        assert folded == {name: name.casefold() for name in names}  # "straße" -> "strasse": casefold
        columns = {c["name"]: c for c in sa.inspect(connection).get_columns("bridges")}
        assert columns["name_folded"]["nullable"] is False
        indexes = {i["name"] for i in sa.inspect(connection).get_indexes("bridges")}
        assert "ix_bridges_name_folded" in indexes
        if connection.dialect.name == "postgresql":  # the trigram index, where pg_trgm can be made
            using = connection.execute(
                sa.text("SELECT indexdef FROM pg_indexes WHERE indexname = 'ix_bridges_name_folded'")
            ).scalar_one()
            assert "gin" in using and "gin_trgm_ops" in using
