"""The per-app context: settings, catalogue, data folder and helpers of one API instance.

:func:`placeit.api.main.create_app` builds one :class:`ApiContext` and keeps it on
``app.state``; routes reach it through the dependencies of :mod:`placeit.api.deps`.
There is no module-level state: two apps in one process (tests) share nothing.
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import anyio

from placeit.api.integrity import FileVerifier
from placeit.api.mesh_sandbox import MeshChecker
from placeit.api.settings import Settings
from placeit.catalog import Catalogue, JobQueue, Repository, hash_api_key, open_catalogue
from placeit.config import DataLayout

MAX_CACHED_KEYS = 10_000

T = TypeVar("T")


class KeyCache:
    """Remembers verified API keys for a few seconds (by hash, never the key).

    Args:
        ttl_seconds: How long a verification is trusted; 0 disables the cache.
    """

    def __init__(self, ttl_seconds: float) -> None:
        self._ttl = float(ttl_seconds)
        self._lock = threading.Lock()
        self._entries: dict[str, tuple[str, float]] = {}

    def get(self, key: str) -> str | None:
        """The owner id of a recently verified key, else ``None``."""
        if self._ttl <= 0:
            return None
        digest = hash_api_key(key)
        with self._lock:
            entry = self._entries.get(digest)
            if entry is None:
                return None
            owner, expires = entry
            if expires < time.monotonic():
                del self._entries[digest]
                return None
            return owner

    def put(self, key: str, owner: str) -> None:
        """Remembers that ``key`` verified as ``owner``."""
        if self._ttl <= 0:
            return
        digest = hash_api_key(key)
        with self._lock:
            if len(self._entries) >= MAX_CACHED_KEYS:
                self._entries.clear()
            self._entries[digest] = (owner, time.monotonic() + self._ttl)

    def forget(self, key: str) -> None:
        """Drops ``key``'s verification (it was found revoked)."""
        digest = hash_api_key(key)
        with self._lock:
            self._entries.pop(digest, None)

    def clear(self) -> None:
        """Forgets every key (e.g. after a revocation in tests)."""
        with self._lock:
            self._entries.clear()


@dataclass
class ApiContext:
    """Everything the routes of one app use.

    Attributes:
        settings: The app's settings.
        catalogue: The open catalogue (the app closes it at shutdown).
        queue: The job queue.
        repo: Meshes, scenarios, datasets and API keys.
        layout: The data folder.
        meshes: The sandboxed mesh parser.
        keys: The verified-key cache.
        verifier: Checks dataset files against the catalogue before they are served.
        db_limiter: Bounds the threads running catalogue calls (set by the lifespan).
        stopping: Set when the server begins to shut down (by the lifespan, or by
            ``placeit serve`` at the first signal through :meth:`begin_shutdown`):
            open event streams end with a ``shutdown`` event.
    """

    settings: Settings
    catalogue: Catalogue
    queue: JobQueue
    repo: Repository
    layout: DataLayout
    meshes: MeshChecker
    keys: KeyCache
    verifier: FileVerifier
    db_limiter: anyio.CapacityLimiter | None = None
    stopping: anyio.Event | None = None

    def begin_shutdown(self) -> None:
        """Tells open event streams to end (call it on the event loop's thread)."""
        if self.stopping is not None:
            self.stopping.set()

    @property
    def shutting_down(self) -> bool:
        """Whether :meth:`begin_shutdown` was called."""
        return self.stopping is not None and self.stopping.is_set()

    async def db(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> T:
        """Runs a short blocking catalogue call in a worker thread.

        At most ``settings.db_threads`` run at once (the engine's pool has as many
        connections), so a burst of requests neither opens and closes overflow
        connections nor piles dozens of threads onto the GIL.
        """
        call = functools.partial(fn, *args, **kwargs)
        return await anyio.to_thread.run_sync(call, limiter=self.db_limiter)

    @classmethod
    def build(cls, settings: Settings) -> ApiContext:
        """Opens the catalogue, unmigrated, and the helpers (no connection is opened yet)."""
        catalogue = open_catalogue(
            settings.catalogue_url(),
            migrate=False,
            pool_size=settings.db_threads,
            max_overflow=settings.db_threads,
        )
        return cls(
            settings=settings,
            catalogue=catalogue,
            queue=catalogue.queue,
            repo=catalogue.repository,
            layout=DataLayout(settings.resolved_data_dir),
            meshes=MeshChecker(
                timeout_s=settings.mesh_parse_timeout_s,
                memory_mb=settings.mesh_parse_memory_mb,
                concurrency=settings.mesh_parse_concurrency,
            ),
            keys=KeyCache(settings.auth_cache_seconds),
            verifier=FileVerifier(background=settings.verify_files_in_background),
        )

    @property
    def staging_dir(self) -> Path:
        """Where uploads are written while they stream in (never the mesh store)."""
        return self.layout.root / "tmp" / "uploads"

    @property
    def scratch_dir(self) -> Path:
        """Where filtered files and bundles are built before they are streamed."""
        return self.layout.root / "tmp" / "downloads"

    def close(self) -> None:
        """Stops the mesh parser and the file verifier, and closes the catalogue."""
        self.meshes.close()
        self.verifier.close()
        self.catalogue.close()
