"""Meshes, scenarios, datasets and API keys."""

from __future__ import annotations

import hashlib

import pytest
from sqlalchemy import Engine, select

from placeit.catalog import (
    AlreadyExists,
    ApiKeyNotFound,
    DatasetNotFound,
    InvalidApiKey,
    JobQueue,
    Repository,
    ScenarioNotFound,
    hash_api_key,
)
from placeit.catalog.tables import ApiKeyRow
from tests.catalog.catalog_testing import FakeClock, tiny_dataset

MESH = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
SHA = hashlib.sha256(MESH).hexdigest()


def test_scenarios(repo: Repository) -> None:
    spec = {
        "name": "apple-on-table",
        "object": {"mesh_id": SHA, "scale": 1.0},
        "support": {"builtin": "table"},
    }
    made = repo.add_scenario("apple-on-table", spec, owner="k1")
    assert repo.get_scenario(made.id, owner="k1") == made
    assert made.spec == spec
    with pytest.raises(ScenarioNotFound):
        repo.get_scenario(made.id, owner="k2")
    assert [s.id for s in repo.list_scenarios(owner="k1")] == [made.id]
    assert repo.list_scenarios(owner="k2") == []
    with pytest.raises(ValueError, match="name"):
        repo.add_scenario("  ", spec)


def test_datasets_listed_per_owner_with_files(repo: Repository, queue: JobQueue) -> None:
    for owner in ("k1", "k2"):
        queue.submit({"seed": 0}, budget=1, owner=owner)
        job = queue.claim("w", 30)
        assert job is not None
        queue.complete(job.id, job.attempts, dataset=tiny_dataset(job.id))
    mine = repo.list_datasets(owner="k1")
    assert len(mine) == 1
    assert mine[0].file_names() == ["placements.parquet"]
    assert mine[0].file("placements.parquet").rows == 1
    assert len(repo.list_datasets()) == 2
    with pytest.raises(DatasetNotFound):
        repo.get_dataset(mine[0].id, owner="k2")
    with pytest.raises(KeyError, match=r"placements\.parquet"):
        mine[0].file("grasp_place_pairs.parquet")


def test_api_keys_store_only_a_hash(repo: Repository, engine: Engine, clock: FakeClock) -> None:
    key_id, key = repo.create_api_key("alice")
    assert len(key) >= 43  # 32 random bytes, url-safe base64
    with engine.connect() as conn:
        stored = conn.execute(select(ApiKeyRow.key_hash).where(ApiKeyRow.id == key_id)).scalar_one()
        every_value = [str(v) for row in conn.execute(select(ApiKeyRow)) for v in row]
    assert stored == hash_api_key(key) == hashlib.sha256(key.encode()).hexdigest()
    assert all(key not in v for v in every_value)

    assert repo.verify_api_key(key) == key_id
    with pytest.raises(InvalidApiKey, match="unknown"):
        repo.verify_api_key(key + "x")
    with pytest.raises(InvalidApiKey):
        repo.verify_api_key("")
    with pytest.raises(AlreadyExists, match="alice"):
        repo.create_api_key("alice")

    clock.advance(1)
    other_id, other = repo.create_api_key("bob")
    revoked = repo.revoke_api_key(key_id)
    assert revoked.revoked and revoked.name == "alice"
    assert repo.revoke_api_key(key_id).revoked_at == revoked.revoked_at  # idempotent
    with pytest.raises(InvalidApiKey, match="revoked"):
        repo.verify_api_key(key)
    assert repo.verify_api_key(other) == other_id
    assert repo.get_api_key_by_name("bob").id == other_id
    assert [k.name for k in repo.list_api_keys()] == ["alice", "bob"]
    with pytest.raises(ApiKeyNotFound):
        repo.revoke_api_key("missing")
