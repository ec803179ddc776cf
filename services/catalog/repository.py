"""Catalogue records other than the queue: meshes, scenarios, datasets and API keys.

The CRUD the REST API and CLI need, each method one short transaction returning frozen
records (:mod:`placeit.catalog.records`). ``owner`` arguments follow one rule: a string
restricts the lookup to that owner (the REST API always passes the caller's key id;
another owner's rows look exactly like missing ones), ``None`` skips the check (CLI).

API keys: the plaintext key is ``secrets.token_urlsafe(32)`` (256 random bits), shown
once; only its sha256 is stored. A fast unsalted hash is sufficient for keys of this
entropy — brute force over 2^256 is infeasible and there are no dictionary keys to
precompute — which is why a slow password hash (argon2, bcrypt) is not used; it would
only add latency to every request. Lookup is by the hash, so comparing a presented key
never compares secrets character by character.
"""

from __future__ import annotations

import hashlib
import logging
import secrets
from collections.abc import Mapping
from datetime import datetime
from typing import Any

from sqlalchemy import ColumnElement, Engine, Row, select, true, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.exc import IntegrityError
from sqlalchemy.sql.dml import Insert

from placeit.catalog.clock import Clock, as_utc, utcnow
from placeit.catalog.errors import (
    AlreadyExists,
    ApiKeyNotFound,
    DatasetNotFound,
    InvalidApiKey,
    MeshNotFound,
    ScenarioNotFound,
)
from placeit.catalog.pages import newest_first
from placeit.catalog.records import (
    ApiKey,
    CreatedApiKey,
    Dataset,
    DatasetFileRecord,
    Mesh,
    Scenario,
    is_sha256_hex,
    json_object,
    new_id,
)
from placeit.catalog.rows import record_of
from placeit.catalog.tables import (
    NAME_LENGTH,
)
from placeit.catalog.tables import api_keys_table as _api_keys
from placeit.catalog.tables import dataset_files_table as _dataset_files
from placeit.catalog.tables import datasets_table as _datasets
from placeit.catalog.tables import mesh_owners_table as _mesh_owners
from placeit.catalog.tables import meshes_table as _meshes
from placeit.catalog.tables import scenarios_table as _scenarios
from placeit.catalog.transactions import Transactions

logger = logging.getLogger(__name__)


API_KEY_BYTES = 32
"""Random bytes in a new API key (``secrets.token_urlsafe``)."""


def hash_api_key(key: str) -> str:
    """Returns the stored form of an API key: the sha256 hex of its UTF-8 bytes."""
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def _check_name(name: str, what: str) -> str:
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"{what} must be a non-empty string")
    if len(name) > NAME_LENGTH:
        raise ValueError(f"{what} is longer than {NAME_LENGTH} characters")
    return name


def _mesh(row: Row[Any]) -> Mesh:
    m = row._mapping
    return record_of(
        Mesh, row, id=m["upload_id"], sha256=m["mesh_id"], report=dict(m["report"] or {})
    )


def _scenario(row: Row[Any]) -> Scenario:
    return record_of(Scenario, row, spec=dict(row._mapping["spec"]))


class Repository:
    """Meshes, scenarios, datasets and API keys in the catalogue.

    Args:
        engine: An engine from :func:`placeit.catalog.database.make_engine`, migrated.
        clock: Returns the current time (aware).

    Every method raises :class:`~placeit.catalog.errors.CatalogUnavailable` when the
    database cannot be reached.
    """

    def __init__(self, engine: Engine, *, clock: Clock = utcnow) -> None:
        self._tx = Transactions(engine)
        self._engine = engine
        self._clock = clock
        self._write = self._tx.write
        self._read = self._tx.read

    def _now(self) -> datetime:
        return as_utc(self._clock(), what="clock()")

    def _insert_ignore(self, table: Any) -> Insert:
        """``INSERT … ON CONFLICT DO NOTHING`` for the engine's dialect."""
        dialect_insert = (
            postgresql.insert if self._engine.dialect.name == "postgresql" else sqlite.insert
        )
        return dialect_insert(table).on_conflict_do_nothing()

    # ------------------------------------------------------------------ meshes

    @staticmethod
    def new_mesh_id() -> str:
        """A new owner's mesh id: 256 random bits as 64 hex characters.

        The form of a sha256 (what the API schemas accept), but not derived from the
        bytes: an id tells nothing about the file, and no tenant can learn from one that
        another holds the same bytes.
        """
        return secrets.token_hex(32)

    @staticmethod
    def _mesh_select() -> Any:
        """An owner's record joined with the stored bytes' row."""
        return select(
            _mesh_owners.c.upload_id,
            _mesh_owners.c.owner,
            _mesh_owners.c.mesh_id,
            _mesh_owners.c.filename,
            _mesh_owners.c.stored_path,
            _mesh_owners.c.report,
            _mesh_owners.c.created_at,
            _meshes.c.format,
            _meshes.c.bytes,
        ).join(_meshes, _meshes.c.id == _mesh_owners.c.mesh_id)

    def add_mesh(
        self,
        sha256: str,
        *,
        mesh_id: str,
        filename: str,
        stored_path: str,
        format: str,
        bytes: int,
        owner: str,
        report: Mapping[str, Any] | None = None,
    ) -> Mesh:
        """Records an owner's upload of a mesh; idempotent per owner and bytes.

        The bytes are recorded once (the first ``stored_path`` of a sha256 is the copy
        later uploads link to); each owner gets a record of its own — its id, name,
        file, report and time — and sees nothing of anyone else's. If ``owner`` already
        has a record of these bytes (e.g. a concurrent upload won), that record is
        returned unchanged: when its ``stored_path`` is not ``stored_path``, the caller
        should discard its own file.

        Args:
            sha256: Hex sha256 of the file's bytes.
            mesh_id: The owner's new id for it (:meth:`new_mesh_id`).
            filename: The name it was uploaded with (display only).
            stored_path: The owner's file, named by ``mesh_id``.
            format: File format, e.g. ``"obj"``.
            bytes: Size in bytes.
            owner: Uploader's key id.
            report: The mesh report of this upload.

        Returns:
            The owner's record.

        Raises:
            ValueError: If ``sha256`` or ``mesh_id`` is not 64 lowercase hex characters.
        """
        if not is_sha256_hex(sha256):
            raise ValueError(
                f"mesh sha256 {sha256!r} must be the lowercase hex sha256 of the file's bytes"
            )
        if not is_sha256_hex(mesh_id):
            raise ValueError(f"mesh id {mesh_id!r} must be 64 lowercase hex characters")
        if bytes < 0:
            raise ValueError(f"bytes must be >= 0, got {bytes}")
        now = self._now()
        with self._write() as conn:
            conn.execute(
                self._insert_ignore(_meshes).values(
                    id=sha256, stored_path=stored_path, format=format, bytes=bytes, created_at=now
                )
            )
            conn.execute(
                self._insert_ignore(_mesh_owners).values(
                    mesh_id=sha256,
                    owner=owner,
                    upload_id=mesh_id,
                    filename=_check_name(filename, "mesh file name"),
                    stored_path=stored_path,
                    report=json_object(report, what="mesh report"),
                    created_at=now,
                )
            )
            row = conn.execute(
                self._mesh_select().where(
                    _mesh_owners.c.mesh_id == sha256, _mesh_owners.c.owner == owner
                )
            ).one()
        logger.info(
            "mesh added", extra={"action": "add_mesh", "mesh_id": row.upload_id, "owner": owner}
        )
        return _mesh(row)

    def find_mesh(self, sha256: str, owner: str) -> Mesh:
        """Returns ``owner``'s record of the bytes with this sha256.

        Raises:
            MeshNotFound: If ``owner`` never uploaded these bytes (whoever else did).
        """
        with self._read() as conn:
            row = conn.execute(
                self._mesh_select().where(
                    _mesh_owners.c.mesh_id == sha256, _mesh_owners.c.owner == owner
                )
            ).one_or_none()
        if row is None:
            raise MeshNotFound(sha256)
        return _mesh(row)

    def stored_mesh_copy(self, sha256: str) -> str:
        """Where the bytes with this sha256 are stored, to link a new upload to (server use).

        Raises:
            MeshNotFound: If no one uploaded these bytes.
        """
        with self._read() as conn:
            path = conn.execute(
                select(_meshes.c.stored_path).where(_meshes.c.id == sha256)
            ).scalar_one_or_none()
        if path is None:
            raise MeshNotFound(sha256)
        return str(path)

    def get_mesh(self, mesh_id: str, owner: str | None = None) -> Mesh:
        """Returns ``owner``'s mesh with this id (any owner's when ``owner`` is ``None``).

        Raises:
            MeshNotFound: If ``owner`` has no mesh with this id.
        """
        stmt = self._mesh_select().where(_mesh_owners.c.upload_id == mesh_id)
        if owner is not None:
            stmt = stmt.where(_mesh_owners.c.owner == owner)
        with self._read() as conn:
            row = conn.execute(
                stmt.order_by(_mesh_owners.c.created_at, _mesh_owners.c.owner).limit(1)
            ).one_or_none()
        if row is None:
            raise MeshNotFound(mesh_id)
        return _mesh(row)

    # --------------------------------------------------------------- scenarios

    def add_scenario(
        self, name: str, spec: Mapping[str, Any], *, owner: str | None = None
    ) -> Scenario:
        """Stores a scenario and returns it with its new id.

        Args:
            name: Display name (need not be unique).
            spec: The scenario as a JSON object.
            owner: Owner key id, or ``None`` for CLI use.
        """
        values = {
            "id": new_id(),
            "owner": owner,
            "name": _check_name(name, "scenario name"),
            "spec": json_object(spec, what="scenario spec"),
            "created_at": self._now(),
        }
        with self._write() as conn:
            row = conn.execute(_scenarios.insert().values(values).returning(*_scenarios.c)).one()
        logger.info("scenario added", extra={"action": "add_scenario", "scenario_id": values["id"]})
        return _scenario(row)

    def get_scenario(self, scenario_id: str, owner: str | None = None) -> Scenario:
        """Returns a scenario.

        Raises:
            ScenarioNotFound: If there is no such scenario visible to ``owner``.
        """
        owner_clause = true() if owner is None else _scenarios.c.owner == owner
        with self._read() as conn:
            row = conn.execute(
                select(_scenarios).where(_scenarios.c.id == scenario_id, owner_clause)
            ).one_or_none()
        if row is None:
            raise ScenarioNotFound(scenario_id)
        return _scenario(row)

    def list_scenarios(
        self, owner: str | None = None, *, limit: int = 100, offset: int = 0
    ) -> list[Scenario]:
        """Lists scenarios, newest first (``owner=None``: everyone's)."""
        stmt = newest_first(_scenarios, owner, limit=limit, offset=offset)
        with self._read() as conn:
            return [_scenario(r) for r in conn.execute(stmt)]

    # ---------------------------------------------------------------- datasets

    def list_datasets(
        self, owner: str | None = None, *, limit: int = 100, offset: int = 0
    ) -> list[Dataset]:
        """Lists datasets with their files, newest first (``owner=None``: everyone's)."""
        stmt = newest_first(_datasets, owner, limit=limit, offset=offset)
        with self._read() as conn:
            rows = conn.execute(stmt).all()
            ids = [r._mapping["id"] for r in rows]
            files: dict[str, list[DatasetFileRecord]] = {i: [] for i in ids}
            if ids:
                for f in conn.execute(
                    select(_dataset_files)
                    .where(_dataset_files.c.dataset_id.in_(ids))
                    .order_by(_dataset_files.c.dataset_id, _dataset_files.c.name)
                ):
                    files[f._mapping["dataset_id"]].append(record_of(DatasetFileRecord, f))
        return [self._dataset(r, files[r._mapping["id"]]) for r in rows]

    def dataset_folders(self) -> frozenset[str]:
        """Every dataset folder the catalogue records (``datasets.path``, all owners).

        For reconciling the data folder: a ``datasets/<id>/`` folder not in this set is
        owned by no catalogue row (an attempt published it but could not tell whether
        its commit landed, or crashed in between). Paths are as recorded (absolute).
        """
        with self._read() as conn:
            return frozenset(conn.execute(select(_datasets.c.path)).scalars())

    def get_dataset(self, dataset_id: str, owner: str | None = None) -> Dataset:
        """Returns a dataset with its files.

        Raises:
            DatasetNotFound: If there is no such dataset visible to ``owner``.
        """
        return self._get_dataset(_datasets.c.id == dataset_id, dataset_id, owner)

    def get_dataset_for_job(self, job_id: str, owner: str | None = None) -> Dataset:
        """Returns the dataset a job produced.

        Raises:
            DatasetNotFound: If the job has no dataset visible to ``owner``.
        """
        return self._get_dataset(_datasets.c.job_id == job_id, job_id, owner)

    def _get_dataset(self, where: Any, ident: str, owner: str | None) -> Dataset:
        owner_clause = true() if owner is None else _datasets.c.owner == owner
        with self._read() as conn:
            row = conn.execute(select(_datasets).where(where, owner_clause)).one_or_none()
            if row is None:
                raise DatasetNotFound(ident)
            files = [
                record_of(DatasetFileRecord, f)
                for f in conn.execute(
                    select(_dataset_files)
                    .where(_dataset_files.c.dataset_id == row._mapping["id"])
                    .order_by(_dataset_files.c.name)
                )
            ]
        return self._dataset(row, files)

    @staticmethod
    def _dataset(row: Row[Any], files: list[DatasetFileRecord]) -> Dataset:
        return record_of(Dataset, row, meta=dict(row._mapping["meta"] or {}), files=tuple(files))

    # ---------------------------------------------------------------- API keys

    def create_api_key(self, name: str) -> CreatedApiKey:
        """Creates an API key.

        Args:
            name: A unique name for the key.

        Returns:
            ``(key_id, key)``: the plaintext ``key`` is returned only here; the
            catalogue stores its sha256.

        Raises:
            AlreadyExists: If a key with this name exists (revoked or not).
        """
        _check_name(name, "API key name")
        key = secrets.token_urlsafe(API_KEY_BYTES)
        key_id = new_id()
        try:
            with self._write() as conn:
                conn.execute(
                    _api_keys.insert().values(
                        id=key_id, name=name, key_hash=hash_api_key(key), created_at=self._now()
                    )
                )
        except IntegrityError as exc:
            raise AlreadyExists(
                f"an API key named {name!r} already exists; pick another name"
            ) from exc
        logger.info("api key created", extra={"action": "create_api_key", "key_id": key_id})
        return CreatedApiKey(key_id=key_id, key=key)

    def verify_api_key(self, key: str) -> str:
        """Returns the id of a valid (known, not revoked) API key.

        Raises:
            InvalidApiKey: If the key is unknown or revoked.
        """
        if not key:
            raise InvalidApiKey("no API key given")
        with self._read() as conn:
            row = conn.execute(
                select(_api_keys.c.id, _api_keys.c.revoked_at).where(
                    _api_keys.c.key_hash == hash_api_key(key)
                )
            ).one_or_none()
        if row is None:
            raise InvalidApiKey("unknown API key")
        if row.revoked_at is not None:
            raise InvalidApiKey("this API key was revoked; create a new one")
        return str(row.id)

    def revoke_api_key(self, key_id: str) -> ApiKey:
        """Revokes a key (idempotent: the first revocation time is kept).

        Raises:
            ApiKeyNotFound: If there is no such key.
        """
        with self._write() as conn:
            conn.execute(
                update(_api_keys)
                .where(_api_keys.c.id == key_id, _api_keys.c.revoked_at.is_(None))
                .values(revoked_at=self._now())
            )
            row = conn.execute(select(_api_keys).where(_api_keys.c.id == key_id)).one_or_none()
        if row is None:
            raise ApiKeyNotFound(key_id)
        logger.info("api key revoked", extra={"action": "revoke_api_key", "key_id": key_id})
        return record_of(ApiKey, row)

    def get_api_key(self, key_id: str) -> ApiKey:
        """Returns a key's public record.

        Raises:
            ApiKeyNotFound: If there is no such key.
        """
        return self._one_api_key(_api_keys.c.id == key_id, key_id)

    def get_api_key_by_name(self, name: str) -> ApiKey:
        """Returns the key called ``name``.

        Raises:
            ApiKeyNotFound: If there is no such key.
        """
        return self._one_api_key(_api_keys.c.name == name, name)

    def _one_api_key(self, where: ColumnElement[bool], named: str) -> ApiKey:
        with self._read() as conn:
            row = conn.execute(select(_api_keys).where(where)).one_or_none()
        if row is None:
            raise ApiKeyNotFound(named)
        return record_of(ApiKey, row)

    def list_api_keys(self) -> list[ApiKey]:
        """Lists all keys (public records), oldest first."""
        with self._read() as conn:
            rows = conn.execute(
                select(_api_keys).order_by(_api_keys.c.created_at, _api_keys.c.id)
            ).all()
        return [record_of(ApiKey, r) for r in rows]
