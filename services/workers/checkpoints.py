"""Checkpoints of a local search job: what identifies a request, and atomic files.

A checkpoint is written between search batches (the whole :class:`Search` state,
pickled, with the request's fingerprint); a job that finds one of its own request
resumes from it and writes the same dataset as one run in one go. Only load
checkpoints from the job's own data folder (pickle).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pickle
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

from placeit.engine.search import Search

if TYPE_CHECKING:
    from placeit.workers.local import JobRequest

logger = logging.getLogger(__name__)

DEFAULT_CHECKPOINT_EVERY = 2000
"""Evaluations between two checkpoints of a local job."""

CHECKPOINT_FORMAT = "placeit.local-search/1"


def request_fingerprint(request: JobRequest) -> str:
    """A sha256 over everything that determines a job's result (not where it runs)."""
    payload = {
        "scenario": request.scenario.model_dump(mode="json"),
        "method": str(request.method),
        "budget": request.budget,
        "seed": request.seed,
        "search": request.search.model_dump(mode="json"),
        "dr": request.dr,
        "all_successes": bool(getattr(request, "all_successes", False)),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Writes ``data`` to ``path``: temporary name, fsync, rename (no partial file).

    Raises:
        OSError: The folder is not writable or the disk is full; nothing is left behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with tmp.open("wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def save_search_checkpoint(path: Path, search: Search, fingerprint: str) -> None:
    """Writes a local-executor checkpoint of ``search`` (between batches)."""
    blob = pickle.dumps(
        {
            "format": CHECKPOINT_FORMAT,
            "fingerprint": fingerprint,
            "evaluations": search.evaluations,
            "search": search.state(),
        },
        protocol=pickle.HIGHEST_PROTOCOL,
    )
    write_bytes_atomic(path, blob)


def load_search_checkpoint(path: Path, fingerprint: str) -> Search | None:
    """The search saved at ``path`` if it is a checkpoint of the same request.

    A missing file gives ``None``; an unreadable one, another format (e.g. the Ray
    runtime's) or another request's checkpoint is logged and ignored (``None``): the
    job then starts over, which is slower but correct. Only load checkpoints from the
    job's own data folder (pickle).
    """
    path = Path(path)
    if not path.is_file():
        return None
    try:
        data = pickle.loads(path.read_bytes())
        if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
            raise ValueError("not a local-executor checkpoint")
        if data.get("fingerprint") != fingerprint:
            raise ValueError("the checkpoint belongs to a different job request")
        return Search.from_state(data["search"])
    except Exception as exc:  # a bad checkpoint must never fail the job
        logger.warning(
            "checkpoint ignored",
            extra={"action": "checkpoint_ignored", "path": str(path), "reason": str(exc)},
        )
        return None
