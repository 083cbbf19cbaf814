"""Migrations complete the data an older schema holds: a database at 0007 with bridges and blocks
upgraded to the newest keeps every row and fills what the new columns need."""

from __future__ import annotations

from datetime import UTC, datetime

import sqlalchemy as sa

from app.store.db import get_engine
from app.store.migrate import upgrade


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


def test_an_upgrade_keeps_every_row_and_drops_only_the_histories_of_earlier_builds(empty_db_url):
    """On SQLite a batch migration copies a table and drops the old one; with foreign keys on, the
    drop deleted every row that refers to it (an upgrade to 0006 emptied road_profiles).  And
    earlier builds made histories from block files checked only against a CRC the file carried
    (an attacker's forged block stored that way was served after the fix): none is kept."""
    upgrade(empty_db_url, "0005")
    now = datetime.now(UTC)
    rows = {
        "bridges": "INSERT INTO bridges (id, name, span_m, mass_per_length_kg_m, damping_ratio, n_modes, "
        "created_at) VALUES ('br_1', 'b', 10.0, 17125.0, 0.015, 6, :now)",
        "vehicles": "INSERT INTO vehicles (id, name, preset, parameters, builtin, created_at) "
        "VALUES ('v', 'v', 'quarter-car', '{}', false, :now)",
        "response_sets": "INSERT INTO response_sets (id, bridge_id, vehicle_id, grid, header, "
        "model_fingerprint, n_blocks, complete, created_at) "
        "VALUES ('rs_1', 'br_1', 'v', '{}', '{}', 'f', 1, true, :now)",
        "response_blocks": "INSERT INTO response_blocks (set_id, speed_index, data, sha256, created_at) "
        "VALUES ('rs_1', 0, :blob, 'x', :now)",
        "jobs": "INSERT INTO jobs (id, request_key, set_id, state, progress, attempts, created_at) "
        "VALUES ('job_1', 'k', 'rs_1', 'done', 1.0, 1, :now)",
        "road_profiles": "INSERT INTO road_profiles (id, bridge_id, version, x0_m, dx_m, n_samples, "
        "elevation, source, created_at) VALUES ('pr_1', 'br_1', 1, 0, 0.1, 1, :blob, 'json', :now)",
        "profile_histories": "INSERT INTO profile_histories (set_id, profile_id, speed_index, block_sha256, "
        "data, sha256, created_at) VALUES ('rs_1', 'pr_1', 0, 'x', :blob, 'y', :now)",
    }
    with get_engine(empty_db_url).begin() as connection:
        for statement in rows.values():
            connection.execute(sa.text(statement), {"now": now, "blob": b"\0" * 8})
    upgrade(empty_db_url)
    with get_engine(empty_db_url).connect() as connection:
        counts = {t: connection.execute(sa.text(f"SELECT count(*) FROM {t}")).scalar_one() for t in rows}
    assert counts == {**dict.fromkeys(rows, 1), "profile_histories": 0}
    if empty_db_url.startswith("sqlite"):  # the service's connections have foreign keys on again
        with get_engine(empty_db_url).connect() as connection:
            assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar_one() == 1
