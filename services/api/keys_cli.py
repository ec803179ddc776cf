"""API key management for the command line (``placeit keys create|list|revoke``).

These functions hold the logic; ``placeit.cli`` wraps them in typer commands. A key is
printed once and only its sha256 is stored (``placeit keys create NAME --json`` prints
``{"key": …}``, docs/design.md §6c).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from placeit.catalog import AlreadyExists, ApiKeyNotFound, CatalogUnavailable, Repository
from placeit.config import CatalogueOpenError, open_data_catalogue


class KeyCommandError(Exception):
    """A key command failed; the message says why and what to do."""


@contextmanager
def _repository(data_dir: Path | str | None, database_url: str | None) -> Iterator[Repository]:
    try:
        catalogue, _ = open_data_catalogue(data_dir, database_url)
    except CatalogueOpenError as exc:
        raise KeyCommandError(str(exc)) from exc
    with catalogue:
        try:
            yield catalogue.repository
        except CatalogUnavailable as exc:
            raise KeyCommandError(f"cannot reach the catalogue: {exc}") from exc


def create_key(
    name: str, *, data_dir: Path | str | None = None, database_url: str | None = None
) -> dict[str, Any]:
    """Creates an API key.

    Args:
        name: A unique name for the key.
        data_dir: The data folder (default ``PLACEIT_DATA_DIR`` or ``./placeit-data``).
        database_url: The catalogue (default ``PLACEIT_DATABASE_URL`` or SQLite).

    Returns:
        ``{"key", "id", "name"}``; ``key`` is the plaintext key, shown only now.

    Raises:
        KeyCommandError: The name is taken or invalid, or the catalogue is unreachable.
    """
    with _repository(data_dir, database_url) as repo:
        try:
            created = repo.create_api_key(name)
        except AlreadyExists as exc:
            raise KeyCommandError(str(exc)) from exc
        except ValueError as exc:
            raise KeyCommandError(f"invalid key name: {exc}") from exc
    return {"key": created.key, "id": created.key_id, "name": name}


def list_keys(
    *, data_dir: Path | str | None = None, database_url: str | None = None
) -> list[dict[str, Any]]:
    """Lists keys (ids, names, dates; never the keys).

    Raises:
        KeyCommandError: The catalogue is unreachable.
    """
    with _repository(data_dir, database_url) as repo:
        return [
            {
                "id": k.id,
                "name": k.name,
                "created_at": k.created_at.isoformat(),
                "revoked_at": k.revoked_at.isoformat() if k.revoked_at else None,
            }
            for k in repo.list_api_keys()
        ]


def revoke_key(
    name_or_id: str, *, data_dir: Path | str | None = None, database_url: str | None = None
) -> dict[str, Any]:
    """Revokes a key by name or id (idempotent).

    Returns:
        ``{"id", "name", "revoked_at"}``.

    Raises:
        KeyCommandError: No such key, or the catalogue is unreachable.
    """
    with _repository(data_dir, database_url) as repo:
        try:
            key_id = repo.get_api_key_by_name(name_or_id).id
        except ApiKeyNotFound:
            key_id = name_or_id
        try:
            key = repo.revoke_api_key(key_id)
        except ApiKeyNotFound as exc:
            raise KeyCommandError(
                f"no API key named or with id {name_or_id!r} (see `placeit keys list`)"
            ) from exc
    return {
        "id": key.id,
        "name": key.name,
        "revoked_at": key.revoked_at.isoformat() if key.revoked_at else None,
    }
