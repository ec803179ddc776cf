"""Each owner of a mesh has its own record; revision 0003 upgrades a catalogue in use.

Issue 32 §3: a tenant uploading bytes another tenant had uploaded was given the first
tenant's record (file name, upload time, report). On real SQLite and PostgreSQL.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from datetime import UTC, datetime

import pytest
import sqlalchemy as sa
from alembic import command
from sqlalchemy import Engine, inspect

from placeit.catalog import (
    MeshNotFound,
    Repository,
    current_revision,
    head_revision,
    make_engine,
    upgrade,
)
from placeit.catalog.database import alembic_config
from placeit.catalog.tables import UTCDateTime
from tests.catalog.catalog_testing import FakeClock, fresh_postgres_database

MESH = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
SHA = hashlib.sha256(MESH).hexdigest()
ORPHAN = hashlib.sha256(b"orphan").hexdigest()
FIRST = datetime(2026, 1, 1, 9, 0, tzinfo=UTC)
SECOND = datetime(2026, 3, 1, 17, 30, tzinfo=UTC)
MM_REPORT = {
    "sha256": SHA,
    "vertices": 3,
    "faces": 1,
    "watertight": False,
    "volume": 1.25e-4,
    "bounds": [[0.0, 0.0, 0.0], [0.05, 0.05, 0.05]],
    "extents": [0.05, 0.05, 0.05],
    "warnings": ["alice-only warning"],
    "scale": 0.001,
}

BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgres", id="postgres", marks=pytest.mark.postgres),
]

_old_meshes = sa.table(
    "meshes",
    sa.column("id", sa.String()),
    sa.column("owner", sa.String()),
    sa.column("filename", sa.String()),
    sa.column("stored_path", sa.String()),
    sa.column("format", sa.String()),
    sa.column("bytes", sa.BigInteger()),
    sa.column("report", sa.JSON()),
    sa.column("created_at", UTCDateTime()),
)
_old_owners = sa.table(
    "mesh_owners",
    sa.column("mesh_id", sa.String()),
    sa.column("owner", sa.String()),
    sa.column("created_at", UTCDateTime()),
)


@pytest.fixture(params=BACKENDS)
def blank_url(request: pytest.FixtureRequest, tmp_path: object) -> Iterator[str]:
    """An empty database of each backend (not migrated)."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path}/catalog.sqlite"  # type: ignore[operator]
        return
    with fresh_postgres_database() as url:
        yield url


@pytest.fixture
def old_catalogue(blank_url: str) -> Iterator[Engine]:
    """A catalogue at revision 0002 in use: alice and bob share a mesh, one orphan."""
    engine = make_engine(blank_url)
    upgrade(engine, "0002")
    with engine.begin() as conn:
        conn.execute(
            _old_meshes.insert(),
            [
                {
                    "id": SHA,
                    "owner": "alice",
                    "filename": "alice-secret.obj",
                    "stored_path": f"/data/meshes/{SHA}.obj",
                    "format": "obj",
                    "bytes": len(MESH),
                    "report": MM_REPORT,
                    "created_at": FIRST,
                },
                {
                    "id": ORPHAN,
                    "owner": None,
                    "filename": "cli.stl",
                    "stored_path": f"/data/meshes/{ORPHAN}.stl",
                    "format": "stl",
                    "bytes": 6,
                    "report": {},
                    "created_at": FIRST,
                },
            ],
        )
        conn.execute(
            _old_owners.insert(),
            [
                {"mesh_id": SHA, "owner": "alice", "created_at": FIRST},
                {"mesh_id": SHA, "owner": "bob", "created_at": SECOND},
            ],
        )
    yield engine
    engine.dispose()


def test_migration_0003_gives_each_owner_its_own_record(old_catalogue: Engine) -> None:
    upgrade(old_catalogue)
    assert current_revision(old_catalogue) == head_revision()
    repo = Repository(old_catalogue)
    alice = repo.get_mesh(SHA, "alice")
    bob = repo.get_mesh(SHA, "bob")
    # Both keep the id their scenarios and jobs name the mesh by, and the file.
    assert alice.id == bob.id == SHA
    assert alice.stored_path == bob.stored_path == f"/data/meshes/{SHA}.obj"
    assert (alice.filename, alice.created_at, alice.report) == (
        "alice-secret.obj",
        FIRST,
        MM_REPORT,
    )
    # Bob sees nothing of alice's: not her name, time, scale or warnings.
    assert (bob.filename, bob.created_at, bob.owner) == ("mesh.obj", SECOND, "bob")
    assert bob.report["scale"] == 1.0 and bob.report["warnings"] == []
    assert bob.report["extents"] == pytest.approx([50.0] * 3)
    assert bob.report["bounds"][1] == pytest.approx([50.0] * 3)
    assert bob.report["volume"] == pytest.approx(1.25e5)
    assert bob.report["sha256"] == SHA and (bob.format, bob.bytes) == ("obj", len(MESH))
    assert "alice" not in repr(bob)
    columns = {c["name"] for c in inspect(old_catalogue).get_columns("meshes")}
    assert columns == {"id", "stored_path", "format", "bytes", "created_at"}
    with pytest.raises(MeshNotFound):
        repo.get_mesh(ORPHAN, "alice")
    # After the upgrade, a new tenant's upload of the same bytes is its own record.
    carol = repo.add_mesh(
        SHA,
        mesh_id=repo.new_mesh_id(),
        filename="carol.obj",
        stored_path="/data/meshes/carol.obj",
        format="obj",
        bytes=len(MESH),
        owner="carol",
    )
    assert carol.id != SHA and repo.get_mesh(carol.id, "carol") == carol
    assert repo.stored_mesh_copy(SHA) == f"/data/meshes/{SHA}.obj"


def test_migration_0003_downgrades_to_the_shared_record(old_catalogue: Engine) -> None:
    upgrade(old_catalogue)
    with old_catalogue.begin() as conn:
        command.downgrade(alembic_config(conn), "0002")
    with old_catalogue.connect() as conn:
        rows = {r.id: r for r in conn.execute(sa.select(_old_meshes))}
        owners = conn.execute(sa.select(sa.func.count()).select_from(_old_owners)).scalar_one()
    assert (rows[SHA].owner, rows[SHA].filename, rows[SHA].report) == (
        "alice",
        "alice-secret.obj",
        MM_REPORT,
    )
    assert (rows[ORPHAN].filename, rows[ORPHAN].report) == ("mesh", {})
    assert owners == 2
    upgrade(old_catalogue)  # and up again
    assert Repository(old_catalogue).get_mesh(SHA, "bob").filename == "mesh.obj"


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def repo(blank_url: str, clock: FakeClock) -> Iterator[Repository]:
    engine = make_engine(blank_url)
    upgrade(engine)
    yield Repository(engine, clock=clock)
    engine.dispose()


def _add(repo: Repository, owner: str, name: str, path: str, scale: float = 1.0) -> object:
    return repo.add_mesh(
        SHA,
        mesh_id=repo.new_mesh_id(),
        filename=name,
        stored_path=path,
        format="obj",
        bytes=len(MESH),
        report={"scale": scale},
        owner=owner,
    )


def test_records_are_per_owner_and_idempotent_per_owner(repo: Repository, clock: FakeClock) -> None:
    alice = _add(repo, "alice", "a.obj", "/m/a.obj")
    clock.advance(60.0)
    again = _add(repo, "alice", "renamed.obj", "/m/other.obj")
    assert again == alice  # the same owner's same bytes: the same record
    bob = _add(repo, "bob", "b.obj", "/m/b.obj", scale=0.5)
    assert bob.id != alice.id and len(bob.id) == 64 and SHA not in (alice.id, bob.id)
    assert (bob.filename, bob.stored_path, bob.report) == ("b.obj", "/m/b.obj", {"scale": 0.5})
    assert bob.created_at == clock.now != alice.created_at  # his own time
    assert repo.find_mesh(SHA, "bob") == bob == repo.get_mesh(bob.id, "bob")
    assert repo.stored_mesh_copy(SHA) == "/m/a.obj"  # the bytes once: the first copy
    for mesh_id, owner in ((alice.id, "bob"), (bob.id, "alice"), (SHA, "alice")):
        with pytest.raises(MeshNotFound):
            repo.get_mesh(mesh_id, owner)
    with pytest.raises(MeshNotFound):
        repo.find_mesh(SHA, "carol")
    with pytest.raises(MeshNotFound):
        repo.stored_mesh_copy(ORPHAN)
    assert repo.get_mesh(bob.id) == bob  # owner None (CLI): any owner's
    with pytest.raises(ValueError, match="64 lowercase hex"):
        repo.add_mesh(
            SHA, mesh_id="x", filename="x", stored_path="/x", format="obj", bytes=1, owner="a"
        )
